"""Photometric alignment of one camera to posed views with depth (direct image alignment).

The reference views' pixels, lifted to 3D by their z-depth, are projected into the unposed image; its pose is
refined so that they land on the colours they carry: coarse to fine over Gaussian-blurred images,
damped Gauss-Newton steps (a fixed Levenberg-Marquardt factor and a bounded step) with Cauchy weights on the
RGB residuals, which discount occlusions, unseen parts and wrong depth.

The problem is posed in the frame of the initial camera (reference points are mapped there, and the pose
update composes on the right), so the result moves exactly with the world frame: aligning ``g`` applied to
every pose gives ``g`` applied to the aligned pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d, spatial_gradient
from kornia.geometry.camera.perspective import unproject_points
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, vector_to_skew_symmetric_matrix

from equiperceiver.geometry.cameras import pixel_grid
from equiperceiver.geometry.se3 import invert_se3, make_se3

# trust region of one Gauss-Newton step: the turn (radians) and the move of the centre (a fraction of the
# reference points' median distance)
MAX_TURN = math.radians(5.0)
MAX_MOVE = 0.1


@dataclass
class AlignmentOptions:
    """``sigmas``: the pyramid's Gaussian blurs in pixels of the unposed image, coarse to fine;
    ``iterations``: Gauss-Newton steps per level; ``robust_scale``: Cauchy scale of the RGB residual
    (colours in [0, 1]); ``damping``: the Levenberg-Marquardt factor on the normal equations' diagonal;
    ``min_depth``: points nearer the camera than this (in the poses' units) are ignored."""

    sigmas: tuple[float, ...] = (4.0, 2.0, 1.0)
    iterations: int = 15
    robust_scale: float = 0.1
    damping: float = 1e-3
    min_depth: float = 0.05

    def __post_init__(self) -> None:
        self.sigmas = tuple(float(s) for s in self.sigmas)
        if not self.sigmas or any(s < 0 for s in self.sigmas):
            raise ValueError(f"sigmas: expected one or more blurs >= 0, got {self.sigmas!r}")
        if self.iterations < 1:
            raise ValueError(f"iterations: expected >= 1, got {self.iterations!r}")
        if self.robust_scale <= 0 or self.damping < 0 or self.min_depth <= 0:
            raise ValueError(
                "robust_scale and min_depth must be > 0 and damping >= 0, got "
                f"{self.robust_scale!r}, {self.min_depth!r}, {self.damping!r}"
            )


@dataclass
class Alignment:
    """``world_from_cam (B, 4, 4)`` the aligned pose; of the reference points with depth, ``visible (B,)``
    the fraction that project into the image and ``consistent (B,)`` the fraction that land within the robust
    scale of their colour (at the finest level)."""

    world_from_cam: torch.Tensor
    visible: torch.Tensor
    consistent: torch.Tensor


def blur(images: torch.Tensor, sigma: float) -> torch.Tensor:
    """``(N, C, H, W)`` blurred with a Gaussian of ``sigma`` pixels (unchanged for 0)."""
    if sigma <= 0:
        return images
    size = 2 * int(3 * sigma) + 1
    return gaussian_blur2d(images, (size, size), (sigma, sigma), border_type="replicate")


def masked_blur(images: torch.Tensor, known: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``images (N, C, H, W)`` blurred over their ``known (N, H, W)`` pixels only (a normalised convolution),
    0 where no known pixel is in reach, and where the result is known ``(N, H, W)``."""
    if bool(known.all()):
        return blur(images, sigma), known
    filled = torch.where(known[:, None], images, torch.zeros_like(images))
    if sigma <= 0:
        return filled, known
    weight = blur(known[:, None].to(images.dtype), sigma)
    reached = weight > 0
    return torch.where(reached, blur(filled, sigma) / weight.clamp(min=1e-30), 0.0), reached[:, 0]


def _reference_points(
    world_from_cam: torch.Tensor,
    reference_cam_from_world: torch.Tensor,
    intrinsics: torch.Tensor,
    depth: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points of every reference pixel in the frame of the camera ``world_from_cam (B, 4, 4)``,
    ``(B, V, H W, 3)``, and whether its depth is known ``(B, V, H W)``; ``depth (B, V, H, W)``."""
    b, v, h, w = depth.shape
    grid = pixel_grid(h, w, dtype=depth.dtype, device=depth.device).reshape(1, 1, h * w, 2)
    z = depth.reshape(b, v, h * w, 1)
    k = intrinsics[:, :, None].expand(b, v, h * w, 3, 3)
    cam_points = unproject_points(grid.expand(b, v, h * w, 2), z, k)
    # one composed transform per view: the initial camera from each reference camera
    initial_from_reference = invert_se3(world_from_cam)[:, None] @ invert_se3(reference_cam_from_world)
    points = (
        torch.einsum("bvij,bvnj->bvni", initial_from_reference[..., :3, :3], cam_points)
        + initial_from_reference[..., None, :3, 3]
    )
    known = torch.isfinite(z[..., 0]) & (z[..., 0] > 0)
    return torch.where(known[..., None], points, torch.zeros_like(points)), known


def _clamp(step: torch.Tensor, limit: float | torch.Tensor) -> torch.Tensor:
    """``step (B, 3)`` shortened to at most ``limit`` (a number or ``(B, 1)``) in length."""
    length = step.norm(dim=-1, keepdim=True)
    return step * torch.clamp(limit / length.clamp(min=1e-12), max=1.0)


@dataclass
class _Linearised:
    """The robust problem at one pose: the Gauss-Newton normal equations ``hessian (B, 6, 6)``,
    ``gradient (B, 6)`` of the Cauchy-weighted RGB residuals of the points the camera sees, and per point
    ``inside (B, N)`` (seen on known pixels) and ``consistent (B, N)`` (seen with a residual below the robust
    scale)."""

    hessian: torch.Tensor
    gradient: torch.Tensor
    inside: torch.Tensor
    consistent: torch.Tensor


def _linearise(points, known, colours, maps, intrinsics, rotation, translation, opts) -> _Linearised:
    """Residuals and Gauss-Newton normal equations of the camera ``(rotation, translation)`` (in the initial
    camera's frame) for ``points (B, N, 3)`` with ``colours (B, N, 3)`` against ``maps (B, 10, H, W)``
    (the blurred image, its u/v derivatives per channel, and 1 where they are unknown, else 0)."""
    b, _, h, w = maps.shape
    cam = torch.einsum("bji,bnj->bni", rotation, points - translation[:, None])  # R^T (P - t)
    z = cam[..., 2]
    front = known & (z > opts.min_depth)
    zs = torch.where(front, z, torch.ones_like(z))
    pix = torch.einsum("bij,bnj->bni", intrinsics, cam)[..., :2] / zs[..., None]
    norm = torch.stack([pix[..., 0] / w, pix[..., 1] / h], -1) * 2 - 1
    sampled = F.grid_sample(maps, norm[:, None], align_corners=False)
    sampled = sampled[:, :, 0].transpose(1, 2)
    # seen: in front, in the image, and interpolated from known pixels only
    inside = front & (norm.abs() < 1).all(-1) & (sampled[..., 9] == 0)
    residual = sampled[..., :3] - colours  # (B, N, 3)
    squared = residual.square().sum(-1) / opts.robust_scale**2
    d_pix = sampled[..., 3:9].reshape(b, -1, 3, 2)  # dI/du, dI/dv per channel
    x, y = cam[..., 0], cam[..., 1]
    fx, fy = intrinsics[:, 0, 0, None], intrinsics[:, 1, 1, None]
    zero = torch.zeros_like(z)
    d_proj = torch.stack(
        [
            torch.stack([fx / zs, zero, -fx * x / zs**2], -1),
            torch.stack([zero, fy / zs, -fy * y / zs**2], -1),
        ],
        -2,
    )  # (B, N, 2, 3)
    # camera-frame update (R exp(omega), t + R v): p -> p + p x omega - v
    skew = vector_to_skew_symmetric_matrix(cam.reshape(-1, 3)).view(*cam.shape, 3)  # skew(p) w = p x w
    d_cam = torch.cat([skew, -torch.eye(3, dtype=cam.dtype, device=cam.device).expand_as(skew)], -1)
    jac = d_pix @ d_proj @ d_cam  # (B, N, 3, 6)
    weight = inside.to(cam.dtype) / (1 + squared)
    jac_w = jac * weight[..., None, None]
    hessian = torch.einsum("bnci,bncj->bij", jac_w, jac)
    gradient = torch.einsum("bnci,bnc->bi", jac_w, residual)
    return _Linearised(hessian, gradient, inside, inside & (squared < 1))


def align_camera(
    world_from_cam: torch.Tensor,
    image: torch.Tensor,
    intrinsics: torch.Tensor,
    reference_images: torch.Tensor,
    reference_intrinsics: torch.Tensor,
    reference_cam_from_world: torch.Tensor,
    reference_depth: torch.Tensor,
    options: AlignmentOptions | None = None,
    *,
    image_mask: torch.Tensor | None = None,
) -> Alignment:
    """Refine ``world_from_cam (B, 4, 4)``, the initial pose of ``image (B, 3, H, W)`` with pinhole
    ``intrinsics (B, 3, 3)``, against reference views ``reference_images (B, V, 3, H', W')``,
    ``reference_intrinsics (B, V, 3, 3)``, ``reference_cam_from_world (B, V, 4, 4)`` and z-depth
    ``reference_depth (B, V, H', W')`` (0 or non-finite where unknown). Pixels of ``image`` that are
    non-finite or False in ``image_mask (B, H, W)`` are unknown: the blur fills them from their known
    neighbours and no point is compared where none is in reach; reference pixels with a non-finite colour
    are unused. Runs without autograd; the inputs' dtype is the working precision."""
    opts = options or AlignmentOptions()
    b, _, h, w = image.shape
    v = reference_images.shape[1]
    if reference_depth.shape != reference_images.shape[:2] + reference_images.shape[3:]:
        raise ValueError(
            f"reference_depth: expected {tuple(reference_images.shape[:2] + reference_images.shape[3:])} "
            f"(one map per reference image), got {tuple(reference_depth.shape)}"
        )
    if image_mask is not None and image_mask.shape != (b, h, w):
        raise ValueError(
            f"image_mask: expected {(b, h, w)} (one per image pixel), got {tuple(image_mask.shape)}"
        )
    image_known = torch.isfinite(image).all(1)
    if image_mask is not None:
        image_known = image_known & image_mask.to(torch.bool)
    empty = (~image_known.flatten(1).any(-1)).nonzero().flatten().tolist()
    if empty:
        masked = " and not masked out by image_mask" if image_mask is not None else ""
        raise ValueError(f"image: no finite pixel{masked} to align (image {empty[0]} of the batch)")
    reference_known = torch.isfinite(reference_images).all(2)  # (B, V, H', W')
    with torch.no_grad():
        points, known = _reference_points(
            world_from_cam, reference_cam_from_world, reference_intrinsics, reference_depth
        )
        points, known = points.reshape(b, -1, 3), (known & reference_known.flatten(2)).reshape(b, -1)
        # the median distance of the reference points bounds the step of the centre
        scene_depth = torch.stack(
            [p[k].norm(dim=-1).median() if k.any() else p.new_ones(()) for p, k in zip(points, known)]
        )[:, None]
        rotation = torch.eye(3, dtype=image.dtype, device=image.device).expand(b, 3, 3).contiguous()
        translation = torch.zeros(b, 3, dtype=image.dtype, device=image.device)
        ref_scale = reference_images.shape[-1] / w  # blur the references in their own pixels
        for sigma in opts.sigmas:
            target, reached = masked_blur(image, image_known, sigma)
            gradient = spatial_gradient(target, mode="diff", normalized=True)  # (B, 3, 2, H, W) d/du, d/dv
            # the derivatives at a pixel take its 3x3 neighbours: unknown if any of them is
            unknown = F.max_pool2d((~reached)[:, None].to(image.dtype), 3, stride=1, padding=1)
            maps = torch.cat([target, gradient.flatten(1, 2), unknown], dim=1)  # (B, 10, H, W)
            colours, _ = masked_blur(
                reference_images.flatten(0, 1), reference_known.flatten(0, 1), sigma * ref_scale
            )
            colours = colours.view(b, v, 3, -1).permute(0, 1, 3, 2).reshape(b, -1, 3)
            for _ in range(opts.iterations):
                state = _linearise(points, known, colours, maps, intrinsics, rotation, translation, opts)
                diag = torch.diagonal(state.hessian, dim1=-2, dim2=-1)
                damped = state.hessian + torch.diag_embed(opts.damping * diag + 1e-9)
                step = -torch.linalg.solve(damped, state.gradient[..., None])[..., 0]
                omega, move = _clamp(step[:, :3], MAX_TURN), _clamp(step[:, 3:], MAX_MOVE * scene_depth)
                translation = translation + torch.einsum("bij,bj->bi", rotation, move)
                rotation = rotation @ axis_angle_to_rotation_matrix(omega)
        final = _linearise(points, known, colours, maps, intrinsics, rotation, translation, opts)
        count = known.sum(-1).clamp(min=1)
        refined = world_from_cam @ make_se3(rotation, translation)
    return Alignment(
        world_from_cam=refined,
        visible=(final.inside.sum(-1) / count).to(image.dtype),
        consistent=(final.consistent.sum(-1) / count).to(image.dtype),
    )

"""Depth maps and rays: pixel sampling, unprojection, z-buffered reprojection, range <-> z-depth."""

from __future__ import annotations

import math

import torch
from kornia.geometry.camera.perspective import unproject_points
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from equiperceiver.geometry.cameras import pixel_grid
from equiperceiver.geometry.se3 import invert_se3, make_se3


def z_per_range(pixels: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """``z / range`` of the ray through each pixel: ``1 / |K^-1 [u, v, 1]|``. ``(..., N, 2)``, ``(..., 3, 3)``
    -> ``(..., N)``."""
    k = intrinsics.unsqueeze(-3).expand(pixels.shape[:-1] + (3, 3))
    ones = torch.ones(pixels.shape[:-1] + (1,), dtype=pixels.dtype, device=pixels.device)
    return 1.0 / unproject_points(pixels, ones, k).norm(dim=-1)


def lookup(depth: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Values of ``depth (..., H, W)`` at pixel coordinates ``(..., N, 2)`` (nearest pixel) ->
    ``(..., N)``."""
    h, w = depth.shape[-2:]
    u = pixels[..., 0].floor().long().clamp(0, w - 1)
    v = pixels[..., 1].floor().long().clamp(0, h - 1)
    return depth.flatten(-2).gather(-1, v * w + u)


def lookup_channels(maps: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Values of ``maps (..., C, H, W)`` at pixel coordinates ``(..., N, 2)`` (nearest pixel) ->
    ``(..., N, C)``."""
    return torch.stack([lookup(maps[..., c, :, :], pixels) for c in range(maps.shape[-3])], dim=-1)


def sample_pixels(valid: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """``count`` random pixel centres ``(count, 2)`` among the True pixels of ``valid (H, W)`` (with
    replacement).

    Falls back to all pixels when none is valid (the caller's GT mask then zeroes the loss).
    """
    h, w = valid.shape
    weights = valid.reshape(-1).float()
    if weights.sum() == 0:
        weights = torch.ones_like(weights)
    flat = torch.multinomial(weights.cpu(), count, replacement=True, generator=generator).to(valid.device)
    return torch.stack([(flat % w).float() + 0.5, (flat // w).float() + 0.5], dim=-1)


def unproject_depth(
    depth: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """World points ``(N, 3)`` of the valid pixels of one view: ``depth (H, W)``, ``K (3, 3)``, ``(4, 4)``,
    ``valid (H, W)``."""
    h, w = depth.shape
    grid = pixel_grid(h, w, dtype=depth.dtype, device=depth.device).reshape(-1, 2)
    keep = valid.reshape(-1)
    pts_cam = unproject_points(
        grid[keep], depth.reshape(-1, 1)[keep], intrinsics.expand(int(keep.sum()), 3, 3)
    )
    world_from_cam = invert_se3(cam_from_world)
    return pts_cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def zbuffer_depth(
    points: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    height: int,
    width: int,
    *,
    min_depth: float = 1e-3,
) -> torch.Tensor:
    """Z-buffered depth ``(H, W)`` of world ``points (N, 3)`` seen by a camera; 0 where no point lands."""
    cam = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = cam[:, 2]
    front = z > min_depth
    cam, z = cam[front], z[front]
    uvw = cam @ intrinsics.T
    u = (uvw[:, 0] / z).floor().long()
    v = (uvw[:, 1] / z).floor().long()
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    flat = v[inside] * width + u[inside]
    out = torch.full((height * width,), float("inf"), dtype=points.dtype, device=points.device)
    out = out.scatter_reduce(0, flat, z[inside], reduce="amin")
    out[torch.isinf(out)] = 0.0
    return out.view(height, width)


def perturb_pose(
    cam_from_world: torch.Tensor, *, rotation_deg: float, translation: float, generator: torch.Generator
) -> torch.Tensor:
    """A camera near ``cam_from_world (4, 4)``: rotated by up to ``rotation_deg`` about a random axis and
    moved by up to ``translation`` metres (uniform in a ball), both in its own frame."""
    dtype = cam_from_world.dtype
    axis = torch.randn(3, generator=generator, dtype=dtype)
    axis = axis / axis.norm()
    angle = math.radians(rotation_deg) * torch.rand((), generator=generator, dtype=dtype)
    rot = axis_angle_to_rotation_matrix((axis * angle)[None])[0]
    step = torch.randn(3, generator=generator, dtype=dtype)
    step = step / step.norm() * translation * torch.rand((), generator=generator, dtype=dtype) ** (1 / 3)
    cam_from_new = make_se3(rot, step).to(cam_from_world.device)  # new camera's pose in the old camera frame
    return invert_se3(invert_se3(cam_from_world) @ cam_from_new)

"""Training rays of depth tasks: rays through random pixels of posed GT depth maps, with their z-depth,
z-per-range factor and loss weight (:class:`DepthRays`), per camera, per view of a sample or batched.

The model predicts depth along each ray (range, invariant); tasks convert it to z-depth with the
ray's ``z / range`` factor (:func:`~equiperceiver.geometry.depth_maps.z_per_range`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from equiperceiver.containers import RayQueries, Views
from equiperceiver.geometry.cameras import camera_centers, rays_from_pixels
from equiperceiver.geometry.depth_maps import lookup, sample_pixels, z_per_range


@dataclass
class DepthRays:
    """Rays of one camera with their GT: ``origins, directions (N, 3)`` world frame; ``gt (N,)`` z-depth
    (0 where unknown); ``zfac (N,)`` z-depth per unit range; ``weight (N,)`` loss weight; ``pixels (N, 2)``
    the pixel centres they pass through (to look up other per-pixel GT)."""

    origins: torch.Tensor
    directions: torch.Tensor
    gt: torch.Tensor
    zfac: torch.Tensor
    weight: torch.Tensor
    pixels: torch.Tensor


def valid_depth(
    depth: torch.Tensor, mask: torch.Tensor | None, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Pixels with usable GT: ``mask & min_depth < depth < max_depth`` (any shape)."""
    valid = (depth > min_depth) & (depth < max_depth)
    return valid if mask is None else valid & mask


def sample_depth_rays(
    depth: torch.Tensor,
    valid: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    *,
    count: int,
    generator: torch.Generator,
    weight: float = 1.0,
) -> DepthRays:
    """``count`` rays through random valid pixels of one camera: ``depth, valid (H, W)``, ``K (3, 3)``,
    ``(4, 4)``."""
    px = sample_pixels(valid, count, generator).to(intrinsics)
    k, pose = intrinsics[None], cam_from_world[None]
    return DepthRays(
        origins=camera_centers(cam_from_world)[None].expand(len(px), 3),
        directions=rays_from_pixels(px[None], k, pose)[0],
        gt=lookup(depth * valid, px),
        zfac=z_per_range(px[None], k)[0],
        weight=torch.full((len(px),), weight, dtype=px.dtype, device=px.device),
        pixels=px,
    )


def stack_depth_rays(per_sample: list[list[DepthRays]]) -> tuple[RayQueries, DepthRays]:
    """Per sample a list of ray sets (same total count per sample) -> batched ``RayQueries (B, Q)`` and
    a ``DepthRays`` of ``(B, Q)`` fields."""
    cat = [
        {
            f: torch.cat([getattr(r, f) for r in rays])
            for f in ("origins", "directions", "gt", "zfac", "weight", "pixels")
        }
        for rays in per_sample
    ]
    batched = DepthRays(**{f: torch.stack([c[f] for c in cat]) for f in cat[0]})
    return RayQueries(batched.origins, batched.directions), batched


def sample_rays_per_view(
    views: Views,
    b: int,
    valid: torch.Tensor,
    *,
    count: int,
    generator: torch.Generator,
    weight: float = 1.0,
) -> list[DepthRays]:
    """``count`` rays through random ``valid (V, H, W)`` pixels of each view of sample ``b`` of ``views``
    (``depth``, ``intrinsics``, ``cam_from_world`` read at ``[b, v]``), views in order, one generator."""
    return [
        sample_depth_rays(
            views.depth[b, v],
            valid[v],
            views.intrinsics[b, v],
            views.cam_from_world[b, v],
            count=count,
            generator=generator,
            weight=weight,
        )
        for v in range(views.num_views)
    ]


def sample_view_rays(
    views: Views,
    valid: torch.Tensor,
    *,
    count: int,
    generators: list[torch.Generator],
    weight: float = 1.0,
) -> tuple[RayQueries, DepthRays]:
    """``count`` rays through random ``valid (B, V, H, W)`` pixels of every view of every sample (one
    generator per sample) -> ``RayQueries (B, V * count)`` (view-major) and their :class:`DepthRays`."""
    per_sample = [
        sample_rays_per_view(views, b, valid[b], count=count, generator=gen, weight=weight)
        for b, gen in enumerate(generators)
    ]
    return stack_depth_rays(per_sample)

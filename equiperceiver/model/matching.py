"""Plane-sweep matching costs at the query rays: invariant evidence of depth from the input views.

For a query ray ``(o, r)`` and depths ``t_k`` (inverse-uniform), every point ``X_k = o + t_k r`` is
projected into every input view; unit matching features are sampled there (bilinear) and the cost
``c_k`` is their mean pairwise cosine similarity over the views that see ``X_k`` (in front of the
camera, inside the image). For a ray of an input view this is the classic plane-sweep correlation
of its pixel with the other views along the epipolar line. A view sees a point by the weight its
bilinear sample puts on the feature map (1 from the outermost pixel centres inwards, 1/2 on the image
border, 0 half a feature pixel beyond), so the costs are continuous where a sample leaves the image: a
rounding-sized change of the poses moves them by a rounding-sized amount there too. Only relative
poses and intrinsics enter: under a world change ``g`` both ``X_k`` and the cameras move by ``g``, so
the costs are invariant (exactly, up to rounding).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from equiperceiver.nn import kernels


@dataclass
class MatchingContext:
    """What the costs read: ``features (B, V, C, h, w)`` unit-norm per pixel; ``intrinsics (B, V, 3, 3)``
    and ``cam_from_world (B, V, 4, 4)`` of the input views; ``image_size (H, W)`` in pixels of
    ``intrinsics``; ``appearance (B, V, C, h, w)`` learned projections of the backbone's maps, for the cost
    aggregation (None without it)."""

    features: torch.Tensor
    intrinsics: torch.Tensor
    cam_from_world: torch.Tensor
    image_size: tuple[int, int]
    appearance: torch.Tensor | None = None


class MatchingFeatures(nn.Module):
    """Learned 1x1 projection of backbone maps to unit matching features:
    ``(N, C_in, h, w) -> (N, C, h, w)``."""

    def __init__(self, in_channels: int, channels: int):
        super().__init__()
        self.proj = nn.Conv2d(in_channels, channels, 1)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.proj(maps), dim=1, eps=1e-6)


class PlaneSweepCost(nn.Module):
    """``(B, Q, 3)`` world-frame ray origins and unit directions -> ``(B, Q, 2K)``: K costs in [-1, 1]
    and K fractions of the views that see each hypothesis.

    The cost is ``sum_{v < w} <s_v, s_w> / max(sum_{v < w} a_v a_w, 1)`` (``s_v`` the sampled features,
    ``a_v`` in [0, 1] how much view ``v`` sees the point: the bilinear weight on its map, zero behind it),
    the mean pairwise cosine over the views that see the point fully, fading to 0 as one leaves the image;
    the visibility channel is ``sum_v a_v / V``. Pairwise dot products for up to ``PAIRWISE_VIEWS`` views,
    ``(|sum_v s_v|^2 - sum_v |s_v|^2) / 2`` beyond. Without a gradient, float32 CPU tensors take the fused op
    ``torch.ops.equiperceiver.plane_sweep_features`` (``nn/kernels/matching.cpp``: one pass over the rays,
    no samples stored; tests/model compares it with this code), anything else runs the queries in chunks of
    ``inference_chunk`` (the samples of 8192 queries would be hundreds of MB).
    """

    PAIRWISE_VIEWS = 3

    def __init__(self, *, hypotheses: int, min_depth: float, max_depth: float, inference_chunk: int = 2048):
        super().__init__()
        inverse = torch.linspace(1.0 / max_depth, 1.0 / min_depth, hypotheses)
        self.register_buffer("depths", 1.0 / inverse.flip(0), persistent=False)  # ascending metres
        self.out_dim = 2 * hypotheses
        self.inference_chunk = inference_chunk

    def forward(
        self, context: MatchingContext, origins: torch.Tensor, directions: torch.Tensor
    ) -> torch.Tensor:
        needs_grad = torch.is_grad_enabled() and (
            context.features.requires_grad or origins.requires_grad or directions.requires_grad
        )
        if not needs_grad and kernels.fused_float32(context.features, origins, directions):
            return kernels.ops.plane_sweep_features(
                context.features.permute(0, 1, 3, 4, 2).contiguous(),
                context.intrinsics.float().contiguous(),
                context.cam_from_world.float().contiguous(),
                origins.contiguous(),
                directions.contiguous(),
                self.depths.float().contiguous(),
                context.image_size,
            )
        return self.reference(context, origins, directions, chunked=not needs_grad)

    def reference(
        self,
        context: MatchingContext,
        origins: torch.Tensor,
        directions: torch.Tensor,
        *,
        chunked: bool = True,
    ) -> torch.Tensor:
        """The PyTorch costs (what the fused op computes; the path with a gradient), the queries in chunks
        of ``inference_chunk`` when ``chunked``."""
        q = origins.shape[1]
        if not chunked or q <= self.inference_chunk:
            return self._costs(context, origins, directions)
        step = self.inference_chunk
        return torch.cat(
            [
                self._costs(context, origins[:, i : i + step], directions[:, i : i + step])
                for i in range(0, q, step)
            ],
            dim=1,
        )

    def _costs(
        self, context: MatchingContext, origins: torch.Tensor, directions: torch.Tensor
    ) -> torch.Tensor:
        b, q, _ = origins.shape
        feats = context.features.to(origins)  # (B, V, C, h, w)
        v, c, h, w = feats.shape[1:]
        height, width = context.image_size
        k = self.depths.to(origins)
        points = origins[:, :, None, :] + k[None, None, :, None] * directions[:, :, None, :]  # (B, Q, K, 3)
        rot = context.cam_from_world[..., :3, :3].to(origins)  # (B, V, 3, 3)
        trans = context.cam_from_world[..., :3, 3].to(origins)
        # all views at once: (B, V, Q*K, 3) camera coordinates, then pixels
        cam = points.view(b, 1, -1, 3) @ rot.transpose(-1, -2) + trans[:, :, None, :]
        pix = cam @ context.intrinsics.to(origins).transpose(-1, -2)
        z = cam[..., 2]
        front = z > 1e-6
        zsafe = torch.where(front, z, torch.ones_like(z))
        scale = torch.tensor([2.0 / width, 2.0 / height], dtype=origins.dtype, device=origins.device)
        grid = pix[..., :2] / zsafe[..., None] * scale - 1.0  # (B, V, Q*K, 2) in grid_sample's [-1, 1]
        seen = visibility(grid, (h, w)) * front  # (B, V, Q*K)
        grid = torch.where(seen[..., None] > 0, grid, torch.full_like(grid, 3.0))  # unseen: zero padding
        sampled = F.grid_sample(
            feats.flatten(0, 1),
            grid.view(b * v, q, -1, 2),
            mode="bilinear",
            padding_mode="zeros",
            align_corners=False,
        ).view(b, v, c, q, -1)  # (B, V, C, Q, K)
        seen = seen.view(b, v, q, -1)
        if v <= self.PAIRWISE_VIEWS:  # fewer passes over the samples than the sum-of-squares identity
            dots, weight = torch.zeros_like(seen[:, 0]), torch.zeros_like(seen[:, 0])
            for i in range(v):
                for j in range(i + 1, v):
                    dots = dots + (sampled[:, i] * sampled[:, j]).sum(1)
                    weight = weight + seen[:, i] * seen[:, j]
        else:
            total, count = sampled.sum(1), seen.sum(1)
            dots = 0.5 * ((total * total).sum(1) - (sampled * sampled).sum((1, 2)))
            weight = 0.5 * (count * count - (seen * seen).sum(1))
        cost = dots / weight.clamp_min(1.0)
        return torch.cat([cost, seen.sum(1) / v], dim=-1)


def visibility(grid: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``grid (..., 2)`` positions in grid_sample's [-1, 1] (align_corners=False) on an ``(h, w)`` map ->
    ``(...)`` the total weight of their bilinear samples on the map's pixels: 1 from the outermost pixel
    centres inwards, falling linearly to 0 half a pixel beyond the border (1/2 on it)."""
    h, w = size
    extent = torch.tensor([w, h], dtype=grid.dtype, device=grid.device)
    x = ((grid + 1.0) * extent - 1.0) * 0.5  # pixel-index units, centres at 0 .. size - 1
    return torch.minimum(x + 1.0, extent - x).clamp(0.0, 1.0).prod(-1)


class ImageCorrespondence(nn.Module):
    """Soft correspondences of an unposed query image in the posed input views: invariant evidence of its
    pose.

    The query's unit matching features are pooled to a ``cells x cells`` grid; each cell's cosine similarity
    to every pixel of every input view, softmax-ed with a learned temperature, gives the expected viewing
    direction of that cell's content from that view. Directions and the view's centre offset ``c_v - t̄``
    are in the decoder's frame (``R^T x``; ``R = I`` without one), so under a world change (``R -> g R``)
    they do not change. Per (cell, view): ``[direction (3), |direction| (sharpness), peak similarity,
    R^T (c_v - t̄) (3)]`` -> MLP, averaged over the views (any number of views), flattened over the cells;
    plus each cell's point triangulated from those rays (least squares over the views, weighted by the peak
    similarity, regularised towards ``t̄``), 3 values per cell.

    ``context`` (input views), ``maps (B, Q, C, h, w)`` unit query features, ``frame (B, 3, 3)`` or None,
    ``centre (B, 3)`` -> ``(B, Q, cells^2 * (width + 3))``. With a dict ``extras``, also stores what a
    correspondence loss reads: ``correspondence_logits (B, Q, cells², V, h*w)`` (the softmax's logits over
    the input views' feature pixels, row-major) and ``correspondence_points (B, Q, cells², 3)`` (the
    triangulated points, decoder frame about ``t̄``), and ``correspondence_grid = (h, w)``.
    """

    def __init__(self, cells: int, *, width: int = 32, temperature: float = 20.0):
        super().__init__()
        self.cells = cells
        self.log_temperature = nn.Parameter(torch.tensor(float(temperature)).log())
        self.embed = nn.Sequential(nn.Linear(8, width), nn.GELU(), nn.Linear(width, width))
        self.out_dim = cells * cells * (width + 3)

    def forward(
        self,
        context: MatchingContext,
        maps: torch.Tensor,
        frame: torch.Tensor | None,
        centre: torch.Tensor,
        extras: dict | None = None,
    ) -> torch.Tensor:
        from equiperceiver.geometry.cameras import pixel_rays

        b, q = maps.shape[:2]
        cells = F.adaptive_avg_pool2d(maps.flatten(0, 1), self.cells)  # (B*Q, C, P, P)
        cells = F.normalize(cells.flatten(2), dim=1, eps=1e-6).view(b, q, maps.shape[2], -1)  # (B, Q, C, P²)
        feats = context.features.to(maps)  # (B, V, C, h, w)
        v, h = feats.shape[1], feats.shape[3]
        sim = torch.einsum("bqcn,bvcm->bqnvm", cells, feats.flatten(3))  # (B, Q, P², V, h*w)
        logits = sim * self.log_temperature.exp()
        weights = torch.softmax(logits, dim=-1)
        height, width = context.image_size
        rays, centres = pixel_rays(
            context.intrinsics.to(maps), context.cam_from_world.to(maps), height, width, stride=height // h
        )  # (B, V, h, w, 3) world directions, (B, V, 3)
        rays, offsets = rays.flatten(2, 3), centres - centre[:, None, :].to(maps)
        if frame is not None:  # row vectors: x^T R = (R^T x)^T
            rays, offsets = rays @ frame[:, None].to(maps), offsets @ frame.to(maps)
        directions = torch.einsum("bqnvm,bvmd->bqnvd", weights, rays)  # (B, Q, P², V, 3)
        n = directions.shape[2]
        x = torch.cat(
            [
                directions,
                directions.norm(dim=-1, keepdim=True),
                sim.amax(dim=-1, keepdim=True),
                offsets[:, None, None].expand(b, q, n, v, 3),
            ],
            dim=-1,
        )
        # least-squares intersection of the rays (o_v, d_v): sum_v w_v (I - d d^T) (X - o_v) = 0
        unit = F.normalize(directions, dim=-1, eps=1e-6)
        weight = torch.relu(sim.amax(dim=-1))[..., None, None]  # (B, Q, P², V, 1, 1)
        eye = torch.eye(3, dtype=maps.dtype, device=maps.device)
        normal = weight * (eye - unit[..., :, None] * unit[..., None, :])  # (B, Q, P², V, 3, 3)
        lhs = normal.sum(dim=3) + 1e-2 * (weight.sum(dim=3) + 1e-3) * eye
        rhs = (normal @ offsets[:, None, None, :, :, None].expand(b, q, n, v, 3, 1)).sum(dim=3)
        points = torch.linalg.solve(lhs, rhs)[..., 0]  # (B, Q, P², 3), in the decoder frame about t̄
        if extras is not None:
            extras.setdefault("correspondence_logits", []).append(logits)
            extras.setdefault("correspondence_points", []).append(points)
            extras["correspondence_grid"] = (h, feats.shape[4])
        return torch.cat([self.embed(x).mean(dim=3), points], dim=-1).flatten(2)

"""Local geometry at point queries: each query's ``k`` nearest input points, described invariantly."""

from __future__ import annotations

import torch
from torch import nn


class PointNeighbourFeatures(nn.Module):
    """``k`` nearest cloud points of every query point, nearest first: their distances ``|q - p_k|`` and, with
    normals, the signed offsets along their normals ``(q - p_k) . n_k`` (negative inside an oriented surface),
    both in units of the cloud's RMS radius about ``centre`` (scale-free). Only distances and dot products
    enter, so the features are invariant to rigid motions of cloud and queries together (EPIO stays exact);
    DeFiNe gets the same features.

    ``points (B, N, 3)``, ``normals (B, N, 3)`` or None, ``queries (B, Q, 3)``, ``centre (B, 3)`` (both are
    centred on it in float64 first, so far-away clouds keep their precision) -> ``(B, Q, out_dim)``.
    """

    def __init__(self, k: int, *, normals: bool):
        super().__init__()
        if k < 1:
            raise ValueError(f"points.query_neighbours: expected >= 1, got {k}")
        self.k, self.normals = k, normals
        self.out_dim = k * (1 + int(normals))

    def forward(
        self, points: torch.Tensor, normals: torch.Tensor | None, queries: torch.Tensor, centre: torch.Tensor
    ) -> torch.Tensor:
        if self.normals != (normals is not None):
            raise ValueError(
                f"neighbour features: built with normals={self.normals}, called "
                f"with{'out' if normals is None else ''} normals"
            )
        if self.k > points.shape[1]:
            raise ValueError(
                f"points.query_neighbours: {self.k} neighbours asked of a {points.shape[1]}-point cloud"
            )
        c = centre.double()[:, None, :]
        p64 = points.double() - c
        rms = p64.square().sum(-1).mean(-1).sqrt().clamp_min(1e-9)[:, None, None]  # (B, 1, 1)
        p, q = (p64 / rms).to(queries.dtype), ((queries.double() - c) / rms).to(queries.dtype)
        dist = torch.cdist(q, p, compute_mode="donot_use_mm_for_euclid_dist")  # (B, Q, N)
        index = dist.topk(self.k, dim=-1, largest=False).indices  # (B, Q, k), nearest first
        b = torch.arange(points.shape[0], device=points.device)[:, None, None]
        offsets = q[:, :, None, :] - p[b, index]  # (B, Q, k, 3)
        parts = [offsets.norm(dim=-1)]
        if normals is not None:
            parts.append((offsets * normals.to(q)[b, index]).sum(-1))
        return torch.cat(parts, dim=-1)

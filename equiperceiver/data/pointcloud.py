"""Point clouds as model inputs: the point-cloud counterpart of :class:`~equiperceiver.data.Views`."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class PointCloud:
    """Oriented (or plain) point clouds in the world frame; leading dims ``(*batch, N)``.

    Fields:
        points: ``(*batch, N, 3)`` positions (metres).
        normals: optional ``(*batch, N, 3)`` unit surface normals (rotate with the world, do not translate).
    """

    points: torch.Tensor
    normals: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.points.dim() < 2 or self.points.shape[-1] != 3:
            raise ValueError(f"PointCloud.points: expected (..., N, 3), got {tuple(self.points.shape)}")
        if not torch.isfinite(self.points).all():
            raise ValueError("PointCloud.points: expected finite values, got non-finite entries")
        if self.normals is not None and self.normals.shape != self.points.shape:
            raise ValueError(f"PointCloud.normals: expected {tuple(self.points.shape)} like the points, got {tuple(self.normals.shape)}")

    @property
    def num_points(self) -> int:
        return self.points.shape[-2]

    def to(self, *args, **kwargs) -> "PointCloud":
        return PointCloud(self.points.to(*args, **kwargs), None if self.normals is None else self.normals.to(*args, **kwargs))

    def with_world_change(self, new_from_old: torch.Tensor) -> "PointCloud":
        """The same cloud in another world frame ``g`` (``(*batch, 4, 4)`` or ``(4, 4)``): ``p -> R_g p + t_g``, ``n -> R_g n``."""
        g = new_from_old.to(self.points)
        rot, trans = g[..., :3, :3], g[..., :3, 3]
        rot_t = rot.transpose(-1, -2)
        points = self.points @ rot_t + trans.unsqueeze(-2)
        normals = None if self.normals is None else self.normals @ rot_t
        return PointCloud(points, normals)

    def subset(self, index: torch.Tensor) -> "PointCloud":
        """Points ``index`` (a 1-D index over ``N``) of every cloud of the batch."""
        return PointCloud(self.points[..., index, :], None if self.normals is None else self.normals[..., index, :])

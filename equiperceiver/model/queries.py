"""Model inputs besides the views: the queries a decoder answers (rays, 3D points, invariant features).

Every query type has ``num_queries``, ``chunk(start, stop)``, ``with_world_change(g)`` and
``canonical(centre, frame)``: the query in EPIO's canonical frame (``R^T (x - t̄)`` for positions,
``R^T r`` for directions, unchanged for invariant features).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from equiperceiver.geometry.cameras import camera_centers, pixel_grid, rays_from_pixels


@dataclass
class RayQueries:
    """Rays to decode, in the world frame.

    Fields:
        origins: ``(B, Q, 3)`` the centre of the camera each ray leaves from.
        directions: ``(B, Q, 3)`` unit directions.
    """

    origins: torch.Tensor
    directions: torch.Tensor

    def __post_init__(self) -> None:
        if self.origins.shape != self.directions.shape or self.origins.dim() != 3 or self.origins.shape[-1] != 3:
            raise ValueError(
                f"RayQueries: expected origins and directions of one shape (B, Q, 3), got "
                f"{tuple(self.origins.shape)} and {tuple(self.directions.shape)}"
            )
        if not (torch.isfinite(self.origins).all() and torch.isfinite(self.directions).all()):
            raise ValueError("RayQueries: expected finite origins and directions, got non-finite values")

    @property
    def batch_size(self) -> int:
        return self.origins.shape[0]

    @property
    def num_queries(self) -> int:
        return self.origins.shape[1]

    def chunk(self, start: int, stop: int) -> "RayQueries":
        return RayQueries(self.origins[:, start:stop], self.directions[:, start:stop])

    def with_world_change(self, new_from_old: torch.Tensor) -> "RayQueries":
        """``new_from_old (B, 4, 4)`` or ``(4, 4)``: rotate directions, move origins."""
        g = new_from_old.to(self.origins)
        if g.dim() == 2:
            g = g.expand(self.origins.shape[0], 4, 4)
        rot, trans = g[:, :3, :3], g[:, :3, 3]
        return RayQueries(self.origins @ rot.transpose(1, 2) + trans[:, None], self.directions @ rot.transpose(1, 2))

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "RayQueries":
        """``centre (B, 3)``, ``frame R (B, 3, 3)`` -> origins ``R^T (o - t̄)``, directions ``R^T r``."""
        return RayQueries((self.origins - centre[:, None, :]) @ frame, self.directions @ frame)  # rows: x^T R = (R^T x)^T


def _as_batch_transform(new_from_old: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    g = new_from_old.to(like)
    return g.expand(like.shape[0], 4, 4) if g.dim() == 2 else g


@dataclass
class PointQueries:
    """3D points to decode (occupancy, signed distance), in the world frame: ``points (B, Q, 3)``."""

    points: torch.Tensor

    def __post_init__(self) -> None:
        if self.points.dim() != 3 or self.points.shape[-1] != 3:
            raise ValueError(f"PointQueries: expected points (B, Q, 3), got {tuple(self.points.shape)}")
        if not torch.isfinite(self.points).all():
            raise ValueError("PointQueries: expected finite points, got non-finite values")

    @property
    def batch_size(self) -> int:
        return self.points.shape[0]

    @property
    def num_queries(self) -> int:
        return self.points.shape[1]

    def chunk(self, start: int, stop: int) -> "PointQueries":
        return PointQueries(self.points[:, start:stop])

    def with_world_change(self, new_from_old: torch.Tensor) -> "PointQueries":
        """``new_from_old (B, 4, 4)`` or ``(4, 4)``: ``x -> R_g x + t_g``."""
        g = _as_batch_transform(new_from_old, self.points)
        return PointQueries(self.points @ g[:, :3, :3].transpose(1, 2) + g[:, None, :3, 3])

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "PointQueries":
        """``R^T (x - t̄)`` (the difference in float64: far from the origin it loses only the inputs' rounding)."""
        offsets = (self.points.double() - centre.double()[:, None, :]).to(self.points.dtype)
        return PointQueries(offsets @ frame)


@dataclass
class FeatureQueries:
    """Invariant queries: ``features (B, Q, C)`` that a world-frame change leaves as they are (e.g. the
    pooled backbone features of an image whose pose is unknown). ``canonical`` returns them unchanged."""

    features: torch.Tensor

    def __post_init__(self) -> None:
        if self.features.dim() != 3:
            raise ValueError(f"FeatureQueries: expected features (B, Q, C), got {tuple(self.features.shape)}")

    @property
    def batch_size(self) -> int:
        return self.features.shape[0]

    @property
    def num_queries(self) -> int:
        return self.features.shape[1]

    def chunk(self, start: int, stop: int) -> "FeatureQueries":
        return FeatureQueries(self.features[:, start:stop])

    def with_world_change(self, new_from_old: torch.Tensor) -> "FeatureQueries":
        return self

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "FeatureQueries":
        return self


@dataclass
class ImageQueries:
    """Images as queries: ``images (B, Q, 3, H, W)``, one query per image. :class:`PerceiverIO` turns them
    into :class:`FeatureQueries` with the encoder's own backbone (average-pooled to a small grid), so
    they carry image content only: no ray or pose. Needs ``decoder.query: image``."""

    images: torch.Tensor

    def __post_init__(self) -> None:
        if self.images.dim() != 5 or self.images.shape[2] != 3:
            raise ValueError(f"ImageQueries: expected images (B, Q, 3, H, W), got {tuple(self.images.shape)}")

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    @property
    def num_queries(self) -> int:
        return self.images.shape[1]

    def with_world_change(self, new_from_old: torch.Tensor) -> "ImageQueries":
        return self


Queries = RayQueries | PointQueries | FeatureQueries | ImageQueries


def queries_for_cameras(
    intrinsics: torch.Tensor, cam_from_world: torch.Tensor, height: int, width: int, *, stride: int = 1, pixels: torch.Tensor | None = None
) -> tuple[RayQueries, torch.Tensor]:
    """Rays of cameras ``(B, V, 3, 3)``, ``(B, V, 4, 4)`` for all (strided) pixels or given ``pixels (B, V, P, 2)``.

    Returns ``RayQueries`` with ``Q = V * P`` (view-major) and the pixel coordinates ``(B, V, P, 2)`` used.
    """
    b, v = intrinsics.shape[:2]
    if pixels is None:
        grid = pixel_grid(height, width, stride=stride, dtype=intrinsics.dtype, device=intrinsics.device)
        pixels = grid.reshape(1, 1, -1, 2).expand(b, v, -1, 2)
    directions = rays_from_pixels(pixels, intrinsics, cam_from_world)  # (B, V, P, 3)
    origins = camera_centers(cam_from_world)[:, :, None, :].expand_as(directions)
    return RayQueries(origins.reshape(b, -1, 3), directions.reshape(b, -1, 3)), pixels

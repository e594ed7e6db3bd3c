"""Model inputs besides the views: the query rays a decoder answers."""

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

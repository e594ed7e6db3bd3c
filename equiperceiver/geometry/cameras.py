"""Per-pixel rays and camera centres from intrinsics and ``cam_from_world`` poses."""

from __future__ import annotations

import torch
from kornia.geometry import create_meshgrid
from kornia.geometry.camera.perspective import unproject_points

from equiperceiver.geometry.se3 import check_rotation, invert_se3


def check_intrinsics(intrinsics: torch.Tensor, *, name: str = "intrinsics") -> None:
    """Raise ``ValueError`` unless ``intrinsics (..., 3, 3)`` are finite pinhole matrices with positive focal
    lengths."""
    if intrinsics.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {tuple(intrinsics.shape)}")
    if not torch.isfinite(intrinsics).all():
        raise ValueError(f"{name}: expected finite entries, got non-finite values")
    fx, fy = intrinsics[..., 0, 0], intrinsics[..., 1, 1]
    if (fx <= 0).any() or (fy <= 0).any():
        raise ValueError(
            f"{name}: expected focal lengths fx, fy > 0, got min fx={float(fx.min()):.4g}, min "
            f"fy={float(fy.min()):.4g}"
        )


def camera_centers(cam_from_world: torch.Tensor) -> torch.Tensor:
    """Camera centres in the world frame: ``(..., 4, 4) -> (..., 3)`` (``-R^T t``)."""
    return invert_se3(cam_from_world)[..., :3, 3]


def pixel_grid(height: int, width: int, *, stride: int = 1, dtype=None, device=None) -> torch.Tensor:
    """Pixel-centre coordinates ``(h, w, 2)`` as ``(u, v)`` for a ``height x width`` image sampled every
    ``stride`` pixels.

    The sample of cell ``(i, j)`` is the centre of the ``stride x stride`` block it covers, so a
    feature map at 1/stride resolution lines up with the image it came from.
    """
    h, w = height // stride, width // stride
    grid = create_meshgrid(
        h, w, normalized_coordinates=False, device=device, dtype=dtype or torch.get_default_dtype()
    )
    return (grid[0] + 0.5) * stride


def full_precision(device: torch.device):
    """Geometry runs outside autocast: rays and poses stay in their own dtype under bf16 training."""
    return torch.autocast(device_type=device.type, enabled=False)


def rays_from_pixels(
    pixels: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor
) -> torch.Tensor:
    """World-frame unit ray directions through given pixels.

    Args:
        pixels: ``(..., N, 2)`` pixel coordinates ``(u, v)``.
        intrinsics: ``(..., 3, 3)``.
        cam_from_world: ``(..., 4, 4)``.

    Returns:
        ``(..., N, 3)`` unit directions in the world frame.
    """
    check_intrinsics(intrinsics)
    if not torch.isfinite(pixels).all():
        raise ValueError("pixels: expected finite pixel coordinates, got non-finite values")
    with full_precision(pixels.device):
        k = intrinsics.unsqueeze(-3).expand(pixels.shape[:-1] + (3, 3))
        depth = torch.ones(pixels.shape[:-1] + (1,), dtype=pixels.dtype, device=pixels.device)
        dirs_cam = unproject_points(pixels, depth, k)  # (..., N, 3), z = 1
        world_from_cam = invert_se3(cam_from_world)
        rot = world_from_cam[..., :3, :3]
        dirs = torch.einsum("...ij,...nj->...ni", rot, dirs_cam)
        return dirs / dirs.norm(dim=-1, keepdim=True)


def pixel_rays(
    intrinsics: torch.Tensor, cam_from_world: torch.Tensor, height: int, width: int, *, stride: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays of every (strided) pixel of a batch of cameras.

    Args:
        intrinsics: ``(B, V, 3, 3)`` pinhole intrinsics of the full-resolution image.
        cam_from_world: ``(B, V, 4, 4)``.
        height, width: full image size; ``stride`` subsamples to ``(height//stride, width//stride)``.

    Returns:
        rays: ``(B, V, h, w, 3)`` world-frame unit directions; centres: ``(B, V, 3)`` camera centres.
    """
    if intrinsics.shape[:-2] != cam_from_world.shape[:-2]:
        raise ValueError(
            f"intrinsics {tuple(intrinsics.shape)} and cam_from_world {tuple(cam_from_world.shape)} "
            "must share their leading (batch, view) dimensions"
        )
    if cam_from_world.shape[-2:] != (4, 4):
        raise ValueError(f"cam_from_world: expected shape (..., 4, 4), got {tuple(cam_from_world.shape)}")
    check_rotation(cam_from_world[..., :3, :3], name="cam_from_world rotation")
    grid = pixel_grid(height, width, stride=stride, dtype=intrinsics.dtype, device=intrinsics.device)
    h, w = grid.shape[:2]
    pixels = grid.reshape(1, h * w, 2).expand(intrinsics.shape[:-2] + (h * w, 2))
    rays = rays_from_pixels(pixels, intrinsics, cam_from_world)
    return rays.reshape(intrinsics.shape[:-2] + (h, w, 3)), camera_centers(cam_from_world)

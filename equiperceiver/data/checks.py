"""Checks of camera parameters read from files; each failure is a :class:`DataError` naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.errors import DataError

# Poses in text files carry ~6 significant digits: allow that much deviation from orthonormality.
ROTATION_ATOL = 1e-3


def check_pose(cam_from_world: np.ndarray, *, source: str | Path, what: str = "pose") -> np.ndarray:
    """Return ``cam_from_world (4, 4)`` as float64 after checking it is a finite rigid transform.

    Raises :class:`DataError` (naming ``source``) for non-finite entries, a bottom row other than
    ``[0, 0, 0, 1]``, or a rotation block that is not orthonormal with det +1.
    """
    matrix = np.asarray(cam_from_world, dtype=np.float64)
    if matrix.shape != (4, 4):
        raise DataError(source, f"{what}: expected a 4x4 matrix, got shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise DataError(source, f"{what} is not finite (contains inf or nan)")
    if np.abs(matrix[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        raise DataError(source, f"{what}: bottom row must be [0 0 0 1], got {matrix[3].tolist()}")
    rotation = matrix[:3, :3]
    deviation = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if deviation > ROTATION_ATOL:
        raise DataError(
            source, f"{what} is not a rotation (R^T R deviates from I by {deviation:.3g} > {ROTATION_ATOL:g})"
        )
    if np.linalg.det(rotation) <= 0:
        raise DataError(
            source, f"{what} is not a rotation (det R = {np.linalg.det(rotation):.3g}, a reflection)"
        )
    # Re-orthonormalise so downstream float checks (1e-4 in float32) pass on 6-digit text poses.
    u, _, vt = np.linalg.svd(rotation)
    matrix = matrix.copy()
    matrix[:3, :3] = u @ vt
    return matrix


def check_intrinsics_matrix(intrinsics: np.ndarray, *, source: str | Path) -> np.ndarray:
    """Return ``K (3, 3)`` as float64 after checking finite entries, ``fx, fy > 0`` and a ``[0, 0, 1]`` last
    row."""
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (3, 3):
        raise DataError(source, f"intrinsics: expected a 3x3 matrix, got shape {k.shape}")
    if not np.isfinite(k).all():
        raise DataError(source, "intrinsics are not finite (contain inf or nan)")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise DataError(source, f"focal length must be positive, got fx={k[0, 0]:g}, fy={k[1, 1]:g}")
    if np.abs(k[2] - [0.0, 0.0, 1.0]).max() > 1e-9 or abs(k[1, 0]) > 1e-9:
        raise DataError(
            source,
            "intrinsics: expected an upper-triangular pinhole matrix with last row [0 0 1], got "
            f"{k.tolist()}",
        )
    return k


def check_same_size(
    image_hw: tuple[int, int], depth_hw: tuple[int, int], *, image_path: str | Path, depth_path: str | Path
) -> None:
    if tuple(image_hw) != tuple(depth_hw):
        raise DataError(
            depth_path,
            f"image/depth size mismatch: depth is {depth_hw[1]}x{depth_hw[0]} (WxH) but image "
            f"{Path(image_path).name} is {image_hw[1]}x{image_hw[0]}",
        )

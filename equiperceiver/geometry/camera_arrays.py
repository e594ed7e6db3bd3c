"""numpy camera helpers (float64 arrays, the reconstruction and data code): one implementation each of
pose inversion, rigid transforms, projection, back-projection and camera centres. The torch versions for
the model are in :mod:`~equiperceiver.geometry.cameras` and :mod:`~equiperceiver.geometry.se3`."""

from __future__ import annotations

import numpy as np


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """The inverse of rigid transforms ``(..., 4, 4)`` (e.g. ``cam_from_world -> world_from_cam``)."""
    return np.linalg.inv(pose)


def transform_points(points: np.ndarray, b_from_a: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` in frame a -> frame b with the rigid ``b_from_a (4, 4)``: ``R x + t``."""
    return points @ b_from_a[:3, :3].T + b_from_a[:3, 3]


def project(points_cam: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` -> homogeneous pixels ``K x`` ``(N, 3)`` (divide by the last column)."""
    return points_cam @ intrinsics.T


def backproject(pixels: np.ndarray, intrinsics: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Homogeneous pixels ``(N, 3)`` (``u, v, 1``) at z-depth ``(N,)`` -> camera-frame points ``K^-1 p z``
    ``(N, 3)``."""
    return pixels @ np.linalg.inv(intrinsics).T * depth[:, None]


def camera_centres(cam_from_world: np.ndarray) -> np.ndarray:
    """World positions ``-R^T t`` of cameras ``(V, 4, 4)`` -> ``(V, 3)``."""
    return np.stack([-p[:3, :3].T @ p[:3, 3] for p in cam_from_world])

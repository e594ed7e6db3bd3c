"""Shape metrics for implicit-surface tasks (Occupancy Networks' protocol): volumetric IoU on sampled
points and the Chamfer-L1 distance between surface samples."""

from __future__ import annotations

import numpy as np
import torch


def occupancy_iou(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """``|pred ∩ gt| / |pred ∪ gt|`` of boolean occupancies (any shape; 1.0 when both are empty)."""
    pred, gt = pred.bool(), gt.bool()
    union = (pred | gt).sum()
    return float((pred & gt).sum() / union) if union else 1.0


def chamfer_l1(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """``(mean_a min_b |a - b| + mean_b min_a |a - b|) / 2`` for point sets ``(N, 3)``, ``(M, 3)``."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(points_a, np.float64), np.asarray(points_b, np.float64)
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, *, seed: int = 0) -> np.ndarray:
    """``count`` points uniformly on a triangle mesh (area-weighted), ``(count, 3)``; deterministic for
    ``seed``."""
    v = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (M, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=-1)
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(v), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=-1)  # uniform barycentrics
    return np.einsum("nk,nkd->nd", w, v[tri])

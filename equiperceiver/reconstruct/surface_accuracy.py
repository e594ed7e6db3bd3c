"""Accuracy of a reconstruction against a ground-truth surface: similarity alignment, Chamfer distance,
F-score.

* Alignment: the Sim(3) ``x -> s R x + t`` taking the reconstruction's camera centres onto the
  ground-truth ones (Umeyama, least squares), so an up-to-scale COLMAP frame is compared in metres.
* Accuracy: distance of every reconstructed point to the GT mesh (point-to-triangle).
* Completeness: distance of GT surface samples to the nearest reconstructed point. The samples are
  the GT depth maps of the input views lifted to 3D (the surface the cameras saw), so parts of the
  scene no camera saw do not count as missing.
* Chamfer: the mean of mean accuracy and mean completeness. F-score at ``tau``: harmonic mean of
  precision (share of points within ``tau`` of the mesh) and recall (share of GT samples within ``tau``).
"""

from __future__ import annotations

import numpy as np


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale ``s``, rotation ``R (3, 3)`` and ``t (3,)`` minimising ``sum |s R source + t - target|^2``
    (``(N, 3)`` each, N >= 3)."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3 or len(source) < 3:
        raise ValueError(f"umeyama: expected two (N >= 3, 3) arrays, got {source.shape} and {target.shape}")
    mu_s, mu_t = source.mean(0), target.mean(0)
    cov = (target - mu_t).T @ (source - mu_s) / len(source)
    u, d, vt = np.linalg.svd(cov)
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rotation = u @ sign @ vt
    variance = ((source - mu_s) ** 2).sum(1).mean()
    scale = float(np.trace(np.diag(d) @ sign) / variance)
    return scale, rotation, mu_t - scale * rotation @ mu_s


def apply_sim3(points: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    return scale * np.asarray(points, np.float64) @ rotation.T + translation


def distance_to_mesh(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unsigned distance ``(N,)`` of ``points (N, 3)`` to a triangle mesh (Open3D ray-casting scene)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(triangles, np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64)


def surface_metrics(
    points: np.ndarray,
    gt_vertices: np.ndarray,
    gt_triangles: np.ndarray,
    gt_samples: np.ndarray,
    *,
    threshold: float,
) -> dict:
    """Accuracy, completeness, Chamfer and F-score (at ``threshold``) of ``points (N, 3)`` against a GT mesh
    and GT surface samples ``(M, 3)``, all in the same (metric) frame."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        raise ValueError("surface_metrics: the reconstruction has no points")
    accuracy = distance_to_mesh(points, gt_vertices, gt_triangles)
    completeness = cKDTree(points).query(gt_samples, k=1)[0]
    precision = float((accuracy < threshold).mean())
    recall = float((completeness < threshold).mean())
    fscore = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return {
        "threshold": threshold,
        "accuracy_mean": float(accuracy.mean()),
        "accuracy_median": float(np.median(accuracy)),
        "completeness_mean": float(completeness.mean()),
        "completeness_median": float(np.median(completeness)),
        "chamfer": float(0.5 * (accuracy.mean() + completeness.mean())),
        "precision": precision,
        "recall": recall,
        "fscore": fscore,
        "num_points": len(points),
        "num_gt_samples": len(gt_samples),
    }

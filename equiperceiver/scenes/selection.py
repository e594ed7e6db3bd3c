"""Choosing partner views: co-visibility of the sparse points weighted by triangulation angle, pose distance
as fallback.

For a view pair ``(i, j)`` sharing sparse points ``P_ij`` the score is ``sum_p G(theta_p)`` with
``theta_p`` the angle between the rays from both camera centres to ``p`` and ``G`` MVSNet's piecewise
Gaussian around the preferred angle ``theta_0`` (sigma 1 deg below it, 10 deg above): pairs with too
small a baseline (theta near 0) or too wide a one score little. A pair counts only when it shares at
least ``min_shared`` points (overlap) and its median angle is at least 1 degree (baseline). Views with
fewer co-visible partners than asked (few or no sparse points) are topped up by pose distance:
the nearest camera centres among cameras whose optical axes differ by less than 60 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_MEDIAN_ANGLE_DEG = 1.0
MAX_AXIS_ANGLE_DEG = 60.0


@dataclass(kw_only=True)
class Partners:
    """``partners[i]``: partner view indices of view i, best first; ``method[i][k]``: ``covisibility`` or
    ``pose``; ``score[i][k]``: the co-visibility score (0 for pose-distance partners); ``shared[i][k]``:
    sparse points shared."""

    partners: list[list[int]]
    method: list[list[str]]
    score: list[list[float]]
    shared: list[list[int]]

    def pairs(self, best: int | None = None) -> list[tuple[int, int]]:
        """Unordered pairs ``(i, j)``, ``i < j``, over all views' partners (each once), or over each view's
        ``best`` first partners only."""
        return sorted({(min(i, j), max(i, j)) for i, row in enumerate(self.partners) for j in row[:best]})


def angle_weight(theta_deg: np.ndarray, theta0_deg: float) -> np.ndarray:
    sigma = np.where(theta_deg <= theta0_deg, 1.0, 10.0)
    return np.exp(-((theta_deg - theta0_deg) ** 2) / (2 * sigma**2))


def select_partners(
    centres: np.ndarray,
    axes: np.ndarray,
    observations: list[np.ndarray],
    points: np.ndarray,
    *,
    num: int,
    theta0_deg: float = 10.0,
    min_shared: int = 10,
) -> Partners:
    """Partners of every view.

    Args:
        centres: ``(V, 3)`` camera centres; axes: ``(V, 3)`` unit optical axes, world frame.
        observations: per view, ``(M,)`` indices of the sparse points it observes.
        points: ``(N, 3)`` sparse points.
        num: partners per view (fewer when there are fewer other views).
    """
    v = len(centres)
    num = min(num, v - 1)
    score = np.zeros((v, v))
    shared = np.zeros((v, v), dtype=np.int64)
    sets = [np.unique(o) for o in observations]
    for i in range(v):
        for j in range(i + 1, v):
            common = np.intersect1d(sets[i], sets[j], assume_unique=True)
            shared[i, j] = shared[j, i] = len(common)
            if len(common) < max(min_shared, 1):
                continue
            a = points[common] - centres[i]
            b = points[common] - centres[j]
            cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
            theta = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
            if np.median(theta) < MIN_MEDIAN_ANGLE_DEG:
                continue
            score[i, j] = score[j, i] = angle_weight(theta, theta0_deg).sum()
    axis_cos = np.clip(axes @ axes.T, -1.0, 1.0)
    distance = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    out = Partners(partners=[], method=[], score=[], shared=[])
    for i in range(v):
        ranked = [j for j in np.argsort(-score[i], kind="stable") if j != i and score[i, j] > 0][:num]
        method = ["covisibility"] * len(ranked)
        if len(ranked) < num:
            near = np.degrees(np.arccos(axis_cos[i])) < MAX_AXIS_ANGLE_DEG
            order = [
                j
                for j in np.argsort(distance[i], kind="stable")
                if j != i and j not in ranked and distance[i, j] > 0
            ]
            fill = [j for j in order if near[j]] + [j for j in order if not near[j]]
            extra = fill[: num - len(ranked)]
            ranked += extra
            method += ["pose"] * len(extra)
        out.partners.append([int(j) for j in ranked])
        out.method.append(method)
        out.score.append([float(score[i, j]) for j in ranked])
        out.shared.append([int(shared[i, j]) for j in ranked])
    return out

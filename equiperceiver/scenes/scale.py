"""The scale between metric depth and an up-to-scale COLMAP model, from the sparse points.

For every observation of a sparse point in view i, ``z_model / z_metric`` is the ratio of the point's
depth in the camera (model units) to the depth map's value at the observed pixel (metres). Per view
the median ratio; the scale (model units per metre) is the median over views. The spread reported is
the median absolute deviation of the log ratios (0.01 ~ 1%).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_RATIOS_PER_VIEW = 5


@dataclass(kw_only=True)
class ScaleEstimate:
    """``scale``: model units per depth unit; ``per_view``: the per-view medians (None where too few
    ratios); ``counts``: ratios per view; ``log_mad``: spread of all log ratios; ``method``: how it was
    set."""

    scale: float
    per_view: list[float | None]
    counts: list[int]
    log_mad: float | None
    method: str

    def to_json(self, names: list[str]) -> dict:
        return {
            "scale": self.scale,
            "method": self.method,
            "log_mad": self.log_mad,
            "per_view": {n: s for n, s in zip(names, self.per_view)},
            "ratios_per_view": {n: c for n, c in zip(names, self.counts)},
        }


def depth_ratios(
    depth: np.ndarray, cam_from_world: np.ndarray, points: np.ndarray, xy: np.ndarray
) -> np.ndarray:
    """``z_model / depth`` at the observations ``xy (M, 2)`` of ``points (M, 3)`` in one view; invalid ones
    dropped."""
    h, w = depth.shape
    z = points @ cam_from_world[2, :3] + cam_from_world[2, 3]
    u = np.floor(xy[:, 0]).astype(np.int64)
    v = np.floor(xy[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z > 0)
    d = np.zeros(len(z))
    d[inside] = depth[v[inside], u[inside]]
    ok = inside & (d > 0)
    return z[ok] / d[ok]


def estimate_scale(
    depths: np.ndarray,
    cam_from_world: np.ndarray,
    points: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray]],
) -> ScaleEstimate:
    """Scale of ``depths (V, H, W)`` into the model of ``cam_from_world (V, 4, 4)`` and ``points (N, 3)``.

    ``observations[i] = (point_index (M,), xy (M, 2))`` in the depth maps' pixels. Raises ``ValueError``
    when no view has ``MIN_RATIOS_PER_VIEW`` valid ratios.
    """
    per_view, counts, logs = [], [], []
    for i, (index, xy) in enumerate(observations):
        ratios = depth_ratios(depths[i], cam_from_world[i], points[index], xy) if len(index) else np.zeros(0)
        ratios = ratios[np.isfinite(ratios) & (ratios > 0)]
        counts.append(len(ratios))
        if len(ratios) >= MIN_RATIOS_PER_VIEW:
            per_view.append(float(np.median(ratios)))
            logs.append(np.log(ratios))
        else:
            per_view.append(None)
    known = [s for s in per_view if s is not None]
    if not known:
        raise ValueError(
            f"cannot estimate the scale: no view has {MIN_RATIOS_PER_VIEW} sparse points with valid depth "
            f"(ratios per view: {counts}); pass --metric if the model is metric"
        )
    scale = float(np.median(known))
    all_logs = np.concatenate(logs)
    log_mad = float(np.median(np.abs(all_logs - np.log(scale))))
    return ScaleEstimate(
        scale=scale, per_view=per_view, counts=counts, log_mad=log_mad, method="sparse-point depth ratios"
    )

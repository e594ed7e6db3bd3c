"""Scene scale before inference: put an up-to-scale COLMAP model into (guessed) metres for the model.

A stereo model trained on metric poses reads depth off the baseline, so it must see poses in metres.
The normalisation multiplies camera translations (and sparse points) by ``metres_per_unit``; depth
predicted in that frame is mapped back into model units by dividing by it. Choices:

* ``scene-depth`` (default): the median over views of each view's median sparse-point depth becomes
  ``scene_depth`` metres (2.5 m: the middle of the indoor training range);
* ``given``: a user-given metric scale (``--scale METRES_PER_UNIT``);
* ``metric``: the model is metric already (``--metric``), factor 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_SCENE_DEPTH = 2.5  # metres


@dataclass(kw_only=True)
class SceneNormalisation:
    """``metres_per_unit``: the factor applied to translations; ``method``: ``scene-depth``, ``given`` or
    ``metric``; ``median_sparse_depth``: the median per-view sparse depth in model units (None without
    points)."""

    metres_per_unit: float
    method: str
    median_sparse_depth: float | None
    scene_depth: float | None = None

    def to_json(self) -> dict:
        return {
            "metres_per_unit": self.metres_per_unit,
            "method": self.method,
            "median_sparse_depth_units": self.median_sparse_depth,
            "scene_depth_m": self.scene_depth,
        }

    def describe(self) -> str:
        """One line for the terminal."""
        f = self.metres_per_unit
        if self.method == "scene-depth":
            return (
                f"scale before inference: poses x {f:.6g} (median sparse depth "
                f"{self.median_sparse_depth:.4g} units -> {self.scene_depth:g} m)"
            )
        if self.method == "given":
            return f"scale before inference: poses x {f:.6g} (--scale)"
        return "scale before inference: none (--metric, poses are metric)"


def sparse_depths(
    cam_from_world: np.ndarray, points: np.ndarray, observations: list[tuple[np.ndarray, np.ndarray]]
) -> list[np.ndarray]:
    """Per view the z-depths ``(M',)`` of the sparse points it observes that lie in front of it.

    ``cam_from_world (V, 4, 4)``, ``points (N, 3)``, ``observations[i] = (point_index (M,), xy (M, 2))``.
    """
    out = []
    for pose, (index, _) in zip(cam_from_world, observations):
        z = points[index] @ pose[2, :3] + pose[2, 3] if len(index) else np.zeros(0)
        out.append(z[np.isfinite(z) & (z > 0)])
    return out


def median_sparse_depth(
    cam_from_world: np.ndarray, points: np.ndarray, observations: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[float | None, list[float | None]]:
    """The median over views of each view's median sparse-point depth (points in front only), and the per-view
    medians (arguments as :func:`sparse_depths`)."""
    per_view = [
        float(np.median(z)) if len(z) else None for z in sparse_depths(cam_from_world, points, observations)
    ]
    known = [z for z in per_view if z is not None]
    return (float(np.median(known)) if known else None), per_view


def sparse_depth_bounds(
    cam_from_world: np.ndarray,
    points: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray]],
    *,
    quantiles: tuple[float, float] = (0.02, 0.98),
    min_points: int = 20,
) -> list[tuple[float, float] | None]:
    """Per view the ``quantiles`` of its sparse-point depths, ``(near, far)`` in the poses' units, or None
    for a view with fewer than ``min_points`` points in front (arguments as :func:`sparse_depths`)."""
    return [
        (float(np.quantile(z, quantiles[0])), float(np.quantile(z, quantiles[1])))
        if len(z) >= min_points
        else None
        for z in sparse_depths(cam_from_world, points, observations)
    ]


def scene_normalisation(
    cam_from_world: np.ndarray,
    points: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray]],
    *,
    metric: bool = False,
    metres_per_unit: float | None = None,
    scene_depth: float = DEFAULT_SCENE_DEPTH,
) -> SceneNormalisation:
    """The factor that puts the model frame into metres (see the module docstring).

    Raises ``ValueError`` when ``scene-depth`` is asked for but no view sees a sparse point in front of it.
    """
    median, _ = median_sparse_depth(cam_from_world, points, observations)
    if metric:
        return SceneNormalisation(metres_per_unit=1.0, method="metric", median_sparse_depth=median)
    if metres_per_unit is not None:
        if not (np.isfinite(metres_per_unit) and metres_per_unit > 0):
            raise ValueError(f"scale: expected positive metres per model unit, got {metres_per_unit}")
        return SceneNormalisation(
            metres_per_unit=float(metres_per_unit), method="given", median_sparse_depth=median
        )
    if not scene_depth > 0:
        raise ValueError(f"scene_depth: expected a positive depth in metres, got {scene_depth}")
    if median is None or not median > 0:
        raise ValueError(
            "cannot normalise the scene scale: no view sees a sparse point in front of it; "
            "pass --metric (metric poses) or --scale METRES_PER_UNIT"
        )
    return SceneNormalisation(
        metres_per_unit=scene_depth / median,
        method="scene-depth",
        median_sparse_depth=median,
        scene_depth=scene_depth,
    )


def scale_translations(cam_from_world, factor: float):
    """``cam_from_world (..., 4, 4)`` (numpy or torch) with the translations multiplied by ``factor``: the
    same cameras in a world scaled by ``factor`` (points scale the same way)."""
    out = cam_from_world.copy() if isinstance(cam_from_world, np.ndarray) else cam_from_world.clone()
    out[..., :3, 3] = out[..., :3, 3] * factor
    return out

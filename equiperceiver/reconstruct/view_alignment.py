"""Per-view alignment of model depth to the sparse points each view observes.

One global scale leaves every view with its own scale error: on photos unlike a model's training data its
per-view scale can differ by tens of per cent, so the fused views disagree and the consistency filter drops
most of them. Each view's depth ``d`` is instead mapped by ``z = a d`` (``scale``: the median of the ratios,
as the global scale) or ``z = a d + b`` (``affine``: a Huber fit of the relative residuals ``(a d + b - z) /
z``, iteratively reweighted) to the z-depths ``z`` of the sparse points it observes (sampled like the
agreement check, :func:`~equiperceiver.scenes.agreement.depth_at`). ``auto`` picks per view the fit with
the lower held-out error: the median relative error on one half of the points of a fit to the other half,
both ways round (fixed halves, so the choice is reproducible); the affine fit must be ``AFFINE_MARGIN``
better to win. A view with fewer than ``MIN_POINTS`` points keeps its depth, a non-positive affine slope
falls back to the scale; ``global`` aligns nothing. Every fit is in relative terms, so the result does not
depend on the model's units.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal, get_args

import numpy as np

from equiperceiver.scenes.agreement import depth_at

AlignMode = Literal["auto", "affine", "scale", "global"]
ALIGN_MODES: tuple[str, ...] = get_args(AlignMode)
MIN_POINTS = 20  # fewer sparse points with depth: the view keeps its depth
AFFINE_MARGIN = 0.05  # auto: the affine fit's held-out error must be this much lower than the scale fit's
HUBER_K = 1.345  # Huber threshold in robust standard deviations (95% efficiency for Gaussian residuals)


@dataclass(frozen=True)
class ViewFit:
    """How one view's depth was mapped: ``depth' = scale * depth + shift`` (model units), by ``method``
    (``scale``, ``affine`` or ``none``) from ``points`` sparse points; ``heldout_error`` the held-out median
    relative error of each fit ``auto`` compared (empty otherwise)."""

    method: str
    scale: float
    shift: float
    points: int
    heldout_error: dict

    def to_json(self) -> dict:
        return asdict(self)


def fit_scale(d: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """``z ~ a d``: the median ratio (``d``, ``z`` positive, ``(M,)``)."""
    return float(np.median(z / d)), 0.0


def fit_affine(d: np.ndarray, z: np.ndarray, iterations: int = 20) -> tuple[float, float]:
    """``z ~ a d + b``: Huber fit of ``(a d + b - z) / z``, started at the scale fit."""
    a, b = fit_scale(d, z)
    design = np.stack([d / z, 1.0 / z], axis=1)  # residual = design @ (a, b) - 1
    for _ in range(iterations):
        r = design @ np.array([a, b]) - 1.0
        sigma = 1.4826 * float(np.median(np.abs(r))) + 1e-12
        w = np.sqrt(np.minimum(1.0, HUBER_K * sigma / np.maximum(np.abs(r), 1e-15)))
        (a_new, b_new), *_ = np.linalg.lstsq(design * w[:, None], w, rcond=None)
        converged = abs(a_new - a) <= 1e-10 * abs(a) and abs(b_new - b) <= 1e-10 * float(np.median(z))
        a, b = float(a_new), float(b_new)
        if converged:
            break
    return a, b


FITS = {"scale": fit_scale, "affine": fit_affine}


def heldout_error(d: np.ndarray, z: np.ndarray, fit) -> float:
    """Median relative error of ``fit`` on each half of the points when fitted to the other (halves: even and
    odd positions of a fixed permutation)."""
    order = np.random.default_rng(0).permutation(len(d))
    halves = order[0::2], order[1::2]
    errors = []
    for train, test in (halves, halves[::-1]):
        a, b = fit(d[train], z[train])
        errors.append(np.abs(a * d[test] + b - z[test]) / z[test])
    return float(np.median(np.concatenate(errors)))


def fit_view(d: np.ndarray, z: np.ndarray, mode: str) -> ViewFit:
    """The ``mode`` fit (``scale``, ``affine`` or ``auto``) of depth samples ``d`` to sparse depths ``z``."""
    ok = np.isfinite(d) & np.isfinite(z) & (d > 0) & (z > 0)
    d, z = d[ok].astype(np.float64), z[ok].astype(np.float64)
    if len(d) < MIN_POINTS:
        return ViewFit("none", 1.0, 0.0, len(d), {})
    errors = {}
    if mode == "auto":
        errors = {name: heldout_error(d, z, fit) for name, fit in FITS.items()}
        mode = "affine" if errors["affine"] < (1.0 - AFFINE_MARGIN) * errors["scale"] else "scale"
    a, b = FITS[mode](d, z)
    if not a > 0:  # a view whose depth decreases with the points' depth: the slope says nothing
        a, b, mode = fit_scale(d, z)[0], 0.0, "scale"
    return ViewFit(mode, a, b, len(d), errors)


def align_views(
    depths: np.ndarray,
    cam_from_world: np.ndarray,
    points: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray]],
    mode: str,
) -> tuple[np.ndarray, list[ViewFit]]:
    """``depths (V, H, W)`` (0 = none) in the units of ``points (N, 3)`` -> aligned depths and a fit per view.

    ``observations[i] = (point_index (M,), xy (M, 2))`` in the depth maps' pixels; ``cam_from_world (V, 4,
    4)``. Depth an affine map sends to 0 or below is dropped (0).
    """
    if mode not in ALIGN_MODES:
        raise ValueError(f"align: expected one of {ALIGN_MODES}, got {mode!r}")
    if mode == "global":
        return depths, [ViewFit("none", 1.0, 0.0, len(o[0]), {}) for o in observations]
    out, fits = depths.copy(), []
    for i, (index, xy) in enumerate(observations):
        z = points[index] @ cam_from_world[i][2, :3] + cam_from_world[i][2, 3]
        fit = fit_view(depth_at(depths[i], np.asarray(xy, dtype=np.float64)), z, mode)
        valid = depths[i] > 0
        mapped = fit.scale * depths[i][valid].astype(np.float64) + fit.shift
        out[i][valid] = np.where(mapped > 0, mapped, 0.0).astype(depths.dtype)
        fits.append(fit)
    return out, fits

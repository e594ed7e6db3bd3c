"""Agreement of predicted depth with COLMAP's sparse points, per view: can this depth map be trusted?

For every sparse point a view observes, its z-depth in that view (from the pose) is compared with the
depth map at the observed pixel (bilinear between pixel centres where all 4 taps hold depth, else the
nearest pixel). Per view: ``abs_rel`` (raw, ``mean |pred - z| / z``), ``abs_rel_median_scaled`` (pred
times ``median(z) / median(pred)`` first: free of the global scale) and ``spearman`` (rank correlation
of pred and z; NaN, e.g. a constant prediction, counts as 0). A view is trustworthy when the rank
correlation reaches ``MIN_SPEARMAN``: the depth at least orders the scene's points correctly.
"""

from __future__ import annotations

import numpy as np

MIN_SPEARMAN = 0.5  # below: the view's depth is not trustworthy
MIN_POINTS = 5  # fewer usable points: the view is not checked (trustworthy None)


def depth_at(depth: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``depth (H, W)`` at image coordinates ``xy (M, 2)`` (pixel centres at +0.5); 0 outside or without
    depth."""
    h, w = depth.shape
    x, y = xy[:, 0] - 0.5, xy[:, 1] - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    out = np.zeros(len(xy), dtype=np.float64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    if inside.any():
        i = np.flatnonzero(inside)
        a, b, ax, ay = x0[i], y0[i], x[i] - x0[i], y[i] - y0[i]
        taps = np.stack([depth[b, a], depth[b, a + 1], depth[b + 1, a], depth[b + 1, a + 1]]).astype(
            np.float64
        )
        value = (1 - ay) * ((1 - ax) * taps[0] + ax * taps[1]) + ay * ((1 - ax) * taps[2] + ax * taps[3])
        out[i] = np.where((taps > 0).all(axis=0), value, 0.0)
    # nearest pixel where bilinear had no 4 valid taps
    u, v = np.floor(xy[:, 0]).astype(np.int64), np.floor(xy[:, 1]).astype(np.int64)
    near = (out == 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out[near] = depth[v[near], u[near]]
    return out


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks ``1..n`` of ``x (n,)``, ties given their mean rank (as ``scipy.stats.rankdata``'s default)."""
    order = np.argsort(x, kind="stable")
    sorted_x = x[order]
    starts = np.flatnonzero(np.r_[True, sorted_x[1:] != sorted_x[:-1]])  # first index of each tie group
    ends = np.r_[starts[1:], len(x)]
    mean_rank = (starts + ends + 1) / 2.0  # the mean of ranks starts + 1 .. ends
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of ``a`` and ``b`` (``(n,)`` each, neither constant): the Pearson
    correlation of their :func:`average_ranks` (``scipy.stats.spearmanr``'s value, without importing
    ``scipy.stats``, about a second of a reconstruction's start)."""
    ra, rb = average_ranks(np.asarray(a)), average_ranks(np.asarray(b))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float(np.dot(ra, rb) / np.sqrt(np.dot(ra, ra) * np.dot(rb, rb)))


def view_agreement(depth: np.ndarray, cam_from_world: np.ndarray, points: np.ndarray, xy: np.ndarray) -> dict:
    """Agreement of one view's ``depth (H, W)`` with the points ``(M, 3)`` it observes at ``xy (M, 2)``.

    ``cam_from_world (4, 4)`` maps the points' frame into the camera; depth and points share units.
    Returns ``points`` (how many were compared), ``abs_rel``, ``abs_rel_median_scaled``, ``spearman``
    (None when fewer than ``MIN_POINTS``) and ``trustworthy`` (bool, or None when not checked).
    """
    z = points @ cam_from_world[2, :3] + cam_from_world[2, 3] if len(points) else np.zeros(0)
    pred = depth_at(np.asarray(depth), np.asarray(xy, dtype=np.float64)) if len(points) else np.zeros(0)
    ok = np.isfinite(z) & (z > 0) & np.isfinite(pred) & (pred > 0)
    z, pred = z[ok], pred[ok]
    if len(z) < MIN_POINTS:
        return {
            "points": len(z),
            "abs_rel": None,
            "abs_rel_median_scaled": None,
            "spearman": None,
            "trustworthy": None,
        }
    scaled = pred * (np.median(z) / np.median(pred))
    rho = rank_correlation(pred, z) if np.ptp(pred) > 0 and np.ptp(z) > 0 else 0.0
    return {
        "points": len(z),
        "abs_rel": float(np.mean(np.abs(pred - z) / z)),
        "abs_rel_median_scaled": float(np.mean(np.abs(scaled - z) / z)),
        "spearman": rho,
        "trustworthy": bool(rho >= MIN_SPEARMAN),
    }


def sparse_agreement(
    depths: np.ndarray,
    cam_from_world: np.ndarray,
    points: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray]],
    names: list[str],
) -> dict[str, dict]:
    """Per view name, :func:`view_agreement` of ``depths (V, H, W)`` with the sparse points.

    ``cam_from_world (V, 4, 4)``; ``points (N, 3)``; ``observations[i] = (point_index (M,), xy (M, 2))`` in
    the depth maps' pixels.
    """
    return {
        name: view_agreement(depths[i], cam_from_world[i], points[index], xy)
        for i, (name, (index, xy)) in enumerate(zip(names, observations))
    }


def agreement_warnings(agreement: dict[str, dict]) -> list[str]:
    """One line per view whose depth is not trustworthy (or could not be checked)."""
    lines = []
    for name, a in agreement.items():
        if a["trustworthy"] is None:
            lines.append(
                f"warning: {name}: depth not checked against the sparse points "
                f"({a['points']} usable points, need {MIN_POINTS})"
            )
        elif not a["trustworthy"]:
            lines.append(
                f"warning: {name}: depth not trustworthy: rank correlation with the sparse points "
                f"{a['spearman']:.2f} < {MIN_SPEARMAN} ({a['points']} points, "
                f"abs_rel {a['abs_rel']:.3f}, median-scaled {a['abs_rel_median_scaled']:.3f})"
            )
    return lines


def agreement_line(name: str, a: dict) -> str:
    """One line of per-view numbers for the terminal."""
    if a["trustworthy"] is None:
        return f"  {name}: {a['points']} points, not checked"
    return (
        f"  {name}: {a['points']} points, abs_rel {a['abs_rel']:.3f}, "
        f"median-scaled {a['abs_rel_median_scaled']:.3f}, "
        f"rank correlation {a['spearman']:.3f}" + ("" if a["trustworthy"] else "  (not trustworthy)")
    )

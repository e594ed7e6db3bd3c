"""PNG preview grids: one row per view, the image beside its colour-mapped depth."""

from __future__ import annotations

import numpy as np


def colorize_depth(
    depth: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "turbo",
) -> np.ndarray:
    """``(H, W)`` depth -> ``(H, W, 3)`` uint8 through a matplotlib colormap; invalid pixels are black.

    ``vmin``/``vmax`` default to the 2nd/98th percentiles of the valid depths.
    """
    from matplotlib import colormaps

    depth = np.asarray(depth, dtype=np.float64)
    valid = (depth > 0) & np.isfinite(depth) if valid is None else np.asarray(valid, bool)
    out = np.zeros(depth.shape + (3,), dtype=np.uint8)
    if not valid.any():
        return out
    values = depth[valid]
    lo = float(np.percentile(values, 2)) if vmin is None else vmin
    hi = float(np.percentile(values, 98)) if vmax is None else vmax
    t = np.clip((depth - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    rgb = colormaps[cmap](t)[..., :3]
    out[valid] = (rgb[valid] * 255).round().astype(np.uint8)
    return out


def preview_grid(
    images: np.ndarray,
    depths: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    max_views: int = 8,
    gap: int = 4,
) -> np.ndarray:
    """A grid ``(rows*(H+gap)-gap, 2W+gap, 3)`` uint8: per view (up to ``max_views``) image | depth.

    Args:
        images: ``(V, H, W, 3)`` float in [0, 1] or uint8.
        depths: ``(V, H, W)`` metric depth, 0 where unknown.
        valid: optional ``(V, H, W)`` bool.

    All depth panels share one colour scale, so near and far read the same in every row.
    """
    images = np.asarray(images)
    if images.dtype != np.uint8:
        images = (np.clip(images, 0.0, 1.0) * 255).round().astype(np.uint8)
    depths = np.asarray(depths, dtype=np.float64)
    count = min(len(images), max_views)
    masks = (depths > 0) & np.isfinite(depths) if valid is None else np.asarray(valid, bool)
    values = depths[:count][masks[:count]]
    vmin, vmax = (
        (float(np.percentile(values, 2)), float(np.percentile(values, 98))) if values.size else (0.0, 1.0)
    )
    h, w = images.shape[1:3]
    grid = np.full((count * (h + gap) - gap, 2 * w + gap, 3), 255, dtype=np.uint8)
    for i in range(count):
        top = i * (h + gap)
        grid[top : top + h, :w] = images[i]
        grid[top : top + h, w + gap :] = colorize_depth(depths[i], valid=masks[i], vmin=vmin, vmax=vmax)
    return grid

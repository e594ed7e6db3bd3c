"""Implicit fields on grids: the query grid of a box and the iso-surface (marching cubes) of sampled
values."""

from __future__ import annotations

import numpy as np
import torch


def grid_points(lower: torch.Tensor, upper: torch.Tensor, resolution: int) -> torch.Tensor:
    """Cell-centred grid of boxes ``lower, upper (B, 3)``: ``(B, R^3, 3)`` in ``ij`` (x slowest) order."""
    t = (torch.arange(resolution, dtype=lower.dtype, device=lower.device) + 0.5) / resolution  # (R,)
    gx, gy, gz = torch.meshgrid(t, t, t, indexing="ij")
    unit = torch.stack([gx, gy, gz], dim=-1).reshape(-1, 3)  # (R^3, 3)
    return lower[:, None, :] + unit[None] * (upper - lower)[:, None, :]


def marching_cubes(
    values: np.ndarray, *, level: float, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Iso-surface of ``values (R, R, R)`` sampled by :func:`grid_points` on the box ``lower, upper (3,)``.

    Returns ``vertices (N, 3)`` in the box's coordinates and ``faces (M, 3)``, or None when the field
    does not cross ``level`` (no surface). Faces are oriented so normals point towards lower values
    (outwards for occupancy).
    """
    from skimage.measure import marching_cubes as skimage_marching_cubes

    values = np.asarray(values, dtype=np.float64)
    if not (values.min() < level < values.max()):
        return None
    r = values.shape[0]
    step = (np.asarray(upper, np.float64) - np.asarray(lower, np.float64)) / r
    verts, faces, _, _ = skimage_marching_cubes(values, level=level, spacing=tuple(step))
    # sample (i, j, k) sits at lower + (i + 0.5) * step
    return verts + np.asarray(lower, np.float64) + 0.5 * step, faces[
        :, ::-1
    ].copy()  # skimage winds them inwards here

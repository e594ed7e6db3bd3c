"""Multi-view geometric consistency of depth maps (the reprojection check of MVSNet-style fusion).

A pixel ``x`` of reference view r with depth ``d_r`` is lifted to 3D and projected into neighbour n
at ``x_n``; n's depth there (bilinear, only where all four neighbouring depths are valid) lifts
``x_n`` back to 3D, which is projected into r at ``x'`` with depth ``d'``. The neighbour agrees when
``|x' - x| < px_tolerance`` and ``|d' - d_r| / d_r < depth_tolerance``. A pixel is kept when at least
``min_consistent`` of its neighbours agree (capped at the number of neighbours it has).
"""

from __future__ import annotations

import numpy as np

from equiperceiver.geometry.camera_arrays import backproject, invert_pose, project, transform_points


def _pixel_centres(h: int, w: int) -> np.ndarray:
    """``(H*W, 3)`` homogeneous pixel centres ``(u + 0.5, v + 0.5, 1)``."""
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u.ravel() + 0.5, v.ravel() + 0.5, np.ones(h * w)], axis=1)


def _bilinear_valid(depth: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Depth at continuous image coordinates ``(x, y)`` (pixel centres at +0.5); 0 where any of the 4 taps is
    invalid."""
    h, w = depth.shape
    fx, fy = x - 0.5, y - 0.5
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    out = np.zeros(len(x), dtype=np.float64)
    if not inside.any():
        return out
    x0, y0, ax, ay = x0[inside], y0[inside], fx[inside] - x0[inside], fy[inside] - y0[inside]
    d00, d01 = depth[y0, x0], depth[y0, x0 + 1]
    d10, d11 = depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]
    ok = (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    value = (1 - ay) * ((1 - ax) * d00 + ax * d01) + ay * ((1 - ax) * d10 + ax * d11)
    out[np.flatnonzero(inside)] = np.where(ok, value, 0.0)
    return out


def agreeing_neighbours(
    depths: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    reference: int,
    neighbours: list[int],
    *,
    px_tolerance: float = 1.0,
    depth_tolerance: float = 0.01,
) -> np.ndarray:
    """``(H, W)`` int: how many of ``neighbours`` agree with each pixel of view ``reference``.

    Args:
        depths: ``(V, H, W)`` z-depth, 0 where unknown; intrinsics ``(V, 3, 3)``; cam_from_world
            ``(V, 4, 4)``.
    """
    _, h, w = depths.shape
    d_ref = depths[reference].astype(np.float64).ravel()
    valid = d_ref > 0
    pix = _pixel_centres(h, w)[valid]
    k_ref = intrinsics[reference].astype(np.float64)
    cam_ref = backproject(pix, k_ref, d_ref[valid])
    world_from_ref = invert_pose(cam_from_world[reference].astype(np.float64))
    count = np.zeros(h * w, dtype=np.int32)
    for n in neighbours:
        k_n = intrinsics[n].astype(np.float64)
        n_from_ref = cam_from_world[n].astype(np.float64) @ world_from_ref
        cam_n = transform_points(cam_ref, n_from_ref)
        z_n = cam_n[:, 2]
        front = z_n > 1e-9
        proj = project(cam_n, k_n)
        xn = np.where(front, proj[:, 0] / np.where(front, proj[:, 2], 1.0), -1.0)
        yn = np.where(front, proj[:, 1] / np.where(front, proj[:, 2], 1.0), -1.0)
        d_n = _bilinear_valid(depths[n], xn, yn)
        ok = d_n > 0
        back_n = backproject(np.stack([xn, yn, np.ones_like(xn)], axis=1), k_n, d_n)
        back_ref = transform_points(back_n, invert_pose(n_from_ref))
        z_back = back_ref[:, 2]
        ok &= z_back > 1e-9
        proj_back = project(back_ref, k_ref)
        safe = np.where(ok, z_back, 1.0)
        err = np.hypot(proj_back[:, 0] / safe - pix[:, 0], proj_back[:, 1] / safe - pix[:, 1])
        agree = ok & (err < px_tolerance) & (np.abs(z_back - d_ref[valid]) < depth_tolerance * d_ref[valid])
        count[np.flatnonzero(valid)] += agree.astype(np.int32)
    return count.reshape(h, w)


def consistency_masks(
    depths: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    partners: list[list[int]],
    *,
    min_consistent: int = 2,
    px_tolerance: float = 1.0,
    depth_tolerance: float = 0.01,
    progress=None,
) -> np.ndarray:
    """``(V, H, W)`` bool: the pixels kept in every view (valid depth, enough agreeing neighbours)."""
    masks = np.zeros(depths.shape, dtype=bool)
    for r, neighbours in enumerate(partners):
        need = min(min_consistent, len(neighbours))
        if need == 0:
            masks[r] = depths[r] > 0
        else:
            count = agreeing_neighbours(
                depths,
                intrinsics,
                cam_from_world,
                r,
                neighbours,
                px_tolerance=px_tolerance,
                depth_tolerance=depth_tolerance,
            )
            masks[r] = (depths[r] > 0) & (count >= need)
        if progress is not None:
            progress.update()
    return masks

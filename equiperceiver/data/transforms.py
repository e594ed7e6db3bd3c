"""Resizing images, depth maps and intrinsics together.

With the project's pixel convention (pixel ``(u, v)`` covers ``[u, u+1) x [v, v+1)``), resizing an
image by ``(sx, sy)`` maps every image coordinate ``x -> sx * x``: ``K -> diag(sx, sy, 1) K``.
"""

from __future__ import annotations

import numpy as np
from PIL import Image


def scale_intrinsics(intrinsics: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """``K (..., 3, 3)`` of an image resized by ``sx`` horizontally and ``sy`` vertically."""
    return np.diag([sx, sy, 1.0]) @ np.asarray(intrinsics, dtype=np.float64)


def opencv_to_pixel_corner(intrinsics: np.ndarray) -> np.ndarray:
    """Intrinsics calibrated with pixel CENTRES at integer coordinates (OpenCV, ROS, TUM) -> the project's
    convention.

    The project (like COLMAP) puts pixel centres at ``+0.5``: the principal point moves by ``+0.5`` px.
    """
    k = np.array(intrinsics, dtype=np.float64)
    k[0, 2] += 0.5
    k[1, 2] += 0.5
    return k


def resize_rgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W, 3)`` uint8 -> ``(h, w, 3)`` uint8 for ``size = (h, w)`` (bilinear, antialiased when
    shrinking)."""
    if image.shape[:2] == tuple(size):
        return image
    return np.asarray(Image.fromarray(image).resize((size[1], size[0]), Image.BILINEAR))


def nearest_indices(source: int, target: int) -> np.ndarray:
    """``(target,)`` int64: the source pixel under each target pixel's centre, along one axis of ``source``
    pixels resized to ``target``."""
    return np.minimum(((np.arange(target) + 0.5) * source / target).astype(np.int64), source - 1)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` float32 -> ``(h, w)`` by nearest neighbour: no depth is ever blended across an edge."""
    if depth.shape == tuple(size):
        return depth
    rows, cols = nearest_indices(depth.shape[0], size[0]), nearest_indices(depth.shape[1], size[1])
    return depth[rows[:, None], cols[None, :]]


def fit_size(height: int, width: int, max_side: int | None) -> tuple[int, int]:
    """``(h, w)`` with the longer side at most ``max_side`` and the aspect ratio kept (unchanged if it
    fits)."""
    if max_side is None or max(height, width) <= max_side:
        return height, width
    scale = max_side / max(height, width)
    return max(1, round(height * scale)), max(1, round(width * scale))


def scaled_size(size: tuple[int, int], factor: float) -> tuple[int, int]:
    """``size = (h, w)`` times ``factor``, each side rounded to a multiple of 8 (at least 8)."""
    return tuple(max(8, int(round(n * factor / 8)) * 8) for n in size)


def check_image_size(size, name: str = "size") -> tuple[int, int]:
    """A network input size (a model size, a training window) as ``(height, width)`` ints; raises ValueError
    naming ``name`` unless both are multiples of 8 of at least 32 (what the backbone's strides and the
    feature maps need)."""
    try:
        h, w = size
        ok = all(isinstance(x, int) and not isinstance(x, bool) and x >= 32 and x % 8 == 0 for x in (h, w))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name}: expected (height, width), multiples of 8 of at least 32, got {size!r}")
    return int(h), int(w)


def resize_views(views, size: tuple[int, int]):
    """:class:`~equiperceiver.data.Views` (``(*batch, V, 3, H, W)``) resized to ``size = (h, w)``.

    Images bilinear (antialiased when shrinking), depth and mask nearest, intrinsics scaled (same
    pixel convention); normals dropped when the size changes (they would need re-normalising).
    """
    import torch
    import torch.nn.functional as F

    from equiperceiver.containers import Views

    h, w = size
    H, W = views.image_size
    if (H, W) == (h, w):
        return views
    lead = views.images.shape[:-3]
    images = F.interpolate(
        views.images.reshape(-1, 3, H, W),
        size=(h, w),
        mode="bilinear",
        align_corners=False,
        antialias=(h < H or w < W),
    ).reshape(*lead, 3, h, w)
    sx, sy = w / W, h / H
    scale = torch.tensor(
        [[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]],
        dtype=views.intrinsics.dtype,
        device=views.intrinsics.device,
    )
    device = views.images.device
    rows = torch.from_numpy(nearest_indices(H, h)).to(device)  # nearest neighbour, as resize_depth
    cols = torch.from_numpy(nearest_indices(W, w)).to(device)
    depth = None if views.depth is None else views.depth[..., rows[:, None], cols[None, :]]
    mask = None if views.mask is None else views.mask[..., rows[:, None], cols[None, :]]
    return Views(
        images=images.clamp(0, 1),
        intrinsics=scale @ views.intrinsics,
        cam_from_world=views.cam_from_world,
        depth=depth,
        mask=mask,
        names=views.names,
    )


def crop_views(views, offsets, size: tuple[int, int]):
    """:class:`~equiperceiver.data.Views` (``(B, V, 3, H, W)``) cut to ``size = (h, w)`` windows whose
    top-left pixels are ``offsets (B, V, 2)`` integer ``(x0, y0)`` per view (inside the image): images,
    depth, mask and camera-frame normals sliced, the principal point moved by the offset
    (``K -> [[1, 0, -x0], [0, 1, -y0], [0, 0, 1]] K``, the same pixels' rays as before)."""
    import torch

    from equiperceiver.containers import Views

    h, w = size
    H, W = views.image_size
    b, v = views.images.shape[:2]
    offsets = torch.as_tensor(offsets, dtype=torch.long)
    if offsets.shape != (b, v, 2):
        raise ValueError(f"crop_views: expected offsets of shape ({b}, {v}, 2), got {tuple(offsets.shape)}")
    x0, y0 = offsets[..., 0], offsets[..., 1]
    if (
        not (0 < h <= H and 0 < w <= W)
        or (x0 < 0).any()
        or (y0 < 0).any()
        or (x0 + w > W).any()
        or (y0 + h > H).any()
    ):
        raise ValueError(f"crop_views: windows of {h}x{w} at {offsets.tolist()} do not fit {H}x{W} images")
    rows = (y0[..., None] + torch.arange(h)).to(views.images.device)  # (B, V, h)
    cols = (x0[..., None] + torch.arange(w)).to(views.images.device)  # (B, V, w)

    def cut(x):  # (B, V, ..., H, W) -> (B, V, ..., h, w)
        if x is None:
            return None
        lead = x.shape[2:-2]
        r = rows.view(b, v, *([1] * len(lead)), h, 1).expand(b, v, *lead, h, W)
        x = x.gather(-2, r)
        c = cols.view(b, v, *([1] * len(lead)), 1, w).expand(b, v, *lead, h, w)
        return x.gather(-1, c)

    shift = torch.zeros(b, v, 3, 3, dtype=views.intrinsics.dtype, device=views.intrinsics.device)
    shift[..., 0, 2] = -x0.to(shift)
    shift[..., 1, 2] = -y0.to(shift)
    shift = shift + torch.eye(3, dtype=shift.dtype, device=shift.device)
    return Views(
        images=cut(views.images),
        intrinsics=shift @ views.intrinsics,
        cam_from_world=views.cam_from_world,
        depth=cut(views.depth),
        mask=cut(views.mask),
        names=views.names,
        normals=cut(views.normals),
    )

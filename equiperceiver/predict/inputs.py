"""The public predictor's inputs: numpy or torch images, ``K`` and ``world_from_cam`` checked and turned into
Views.

Images are ``(V, H, W, 3)`` numpy (uint8, or float in [0, 1]; or a list of ``(H, W, 3)`` views of one size and
dtype) or ``(V, 3, H, W)`` torch (float in [0, 1], or uint8); ``K (V, 3, 3)`` pinhole intrinsics of the images
as given (pixel centres at ``+0.5``, as COLMAP); ``world_from_cam (V, 4, 4)`` rigid camera-to-world transforms
(OpenCV axes). Every problem is a ValueError naming the argument (and view) and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.checks import check_intrinsics_matrix, check_pose

RANGE_SLACK = 1e-3  # float images may overshoot [0, 1] by rounding


@dataclass(kw_only=True)
class ArrayInputs:
    """``views`` (float32, CPU, no depth); ``torch_out``: the images came as a torch tensor (on
    ``device``)."""

    views: Views
    torch_out: bool
    device: torch.device | None


def _as_numpy(value, name: str) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().double().numpy()
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}: expected a numeric numpy array or torch tensor, got {type(value).__name__}"
        ) from None


def _stack_views(images: list | tuple) -> np.ndarray:
    """A list of ``(H, W, 3)`` images as one ``(V, H, W, 3)`` array; the views must share one size."""
    arrays = [np.asarray(image) for image in images]
    for n, array in enumerate(arrays):
        if array.ndim != 3 or array.shape[-1] != 3:
            raise ValueError(f"images[{n}]: expected a (H, W, 3) colour image, got shape {array.shape}")
    for n, array in enumerate(arrays[1:], start=1):
        if array.shape != arrays[0].shape:
            (h0, w0), (h, w) = arrays[0].shape[:2], array.shape[:2]
            raise ValueError(f"images: views must share one size (view 0 is {h0}x{w0}, view {n} is {h}x{w})")
    dtypes = {array.dtype for array in arrays}
    if len(dtypes) > 1:
        raise ValueError(f"images: views must share one dtype, got {', '.join(sorted(map(str, dtypes)))}")
    return np.stack(arrays) if arrays else np.asarray(images)


def _images_chw(images) -> tuple[torch.Tensor, bool, torch.device | None]:
    """``(V, 3, H, W)`` float32 CPU in [0, 1], whether the input was torch, and its device."""
    if isinstance(images, torch.Tensor):
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected a torch tensor (V, 3, H, W), got shape {tuple(images.shape)}")
        data, torch_in, device = images.detach().cpu(), True, images.device
        layout = "(V, 3, H, W)"
    else:
        array = _stack_views(images) if isinstance(images, (list, tuple)) else np.asarray(images)
        if array.ndim != 4 or array.shape[-1] != 3:
            raise ValueError(f"images: expected a numpy array (V, H, W, 3), got shape {array.shape}")
        data, torch_in, device = (
            torch.from_numpy(np.ascontiguousarray(array)).permute(0, 3, 1, 2),
            False,
            None,
        )
        layout = "(V, H, W, 3)"
    if data.dtype == torch.uint8:
        data = data.float() / 255.0
    elif data.is_floating_point():
        data = data.float()
        if not torch.isfinite(data).all():
            raise ValueError("images: expected finite values, got inf or nan")
        lo, hi = float(data.min()), float(data.max())
        if lo < -RANGE_SLACK or hi > 1.0 + RANGE_SLACK:
            raise ValueError(
                f"images: float images must lie in [0, 1], got values in [{lo:.4g}, {hi:.4g}] "
                "(pass uint8 for 0-255 images)"
            )
        data = data.clamp(0.0, 1.0)
    else:
        raise ValueError(f"images: expected uint8 or float {layout}, got dtype {data.dtype}")
    if data.shape[0] < 2:
        raise ValueError(f"images: expected two or more views, got {data.shape[0]}")
    if min(data.shape[-2:]) < 2:
        raise ValueError(
            f"images: expected images of at least 2x2 pixels, got {data.shape[-1]}x{data.shape[-2]} (WxH)"
        )
    return data.contiguous(), torch_in, device


def views_from_arrays(images, K, world_from_cam) -> ArrayInputs:
    """Check the inputs (see the module docstring) and return them as :class:`Views` with
    ``cam_from_world``."""
    chw, torch_out, device = _images_chw(images)
    v = chw.shape[0]
    k = _as_numpy(K, "K")
    if k.shape != (v, 3, 3):
        raise ValueError(f"K: expected (V, 3, 3) = ({v}, 3, 3) for {v} images, got shape {k.shape}")
    pose = _as_numpy(world_from_cam, "world_from_cam")
    if pose.shape != (v, 4, 4):
        raise ValueError(
            f"world_from_cam: expected (V, 4, 4) = ({v}, 4, 4) for {v} images, got shape {pose.shape}"
        )
    k = np.stack([check_intrinsics_matrix(k[i], source=f"K[{i}]") for i in range(v)])
    pose = np.stack([check_pose(pose[i], source=f"world_from_cam[{i}]", what="pose") for i in range(v)])
    cam_from_world = np.linalg.inv(pose)
    views = Views(
        images=chw,
        intrinsics=torch.from_numpy(k).float(),
        cam_from_world=torch.from_numpy(cam_from_world).float(),
    )
    return ArrayInputs(views=views, torch_out=torch_out, device=device)


def check_pairs(pairs, num_views: int) -> list[tuple[int, int]]:
    """``pairs``: view index pairs ``(i, j)``, ``i != j``, covering every view; returned sorted, each once."""
    out = set()
    for n, pair in enumerate(pairs):
        try:
            i, j = (int(x) for x in pair)
        except (TypeError, ValueError):
            raise ValueError(f"pairs[{n}]: expected two view indices, got {pair!r}") from None
        if not (0 <= i < num_views and 0 <= j < num_views) or i == j:
            raise ValueError(
                f"pairs[{n}]: expected two different view indices in 0..{num_views - 1}, got {(i, j)}"
            )
        out.add((min(i, j), max(i, j)))
    covered = {i for p in out for i in p}
    missing = [i for i in range(num_views) if i not in covered]
    if missing:
        raise ValueError(f"pairs: views {missing} are in no pair (every view needs a partner)")
    return sorted(out)

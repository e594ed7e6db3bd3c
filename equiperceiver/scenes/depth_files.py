"""Depth maps read from files: ground-truth depth beside the images (``gt``) and COLMAP dense depth
(``colmap``).

Both return ``(V, H, W)`` float32 z-depth at the loaded images' size (nearest-neighbour resized, so
no depth is blended across an edge), 0 where unknown. ``gt`` depth is metric and aligned with the
original images: given the loaded :class:`~equiperceiver.data.colmap.ColmapScene`, it is undistorted
with them (:meth:`~equiperceiver.data.colmap.ColmapScene.fit_depth`). COLMAP depth is in the model's
units and aligned with the images of COLMAP's (undistorted) dense workspace.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from equiperceiver.data.transforms import resize_depth
from equiperceiver.errors import DataError
from equiperceiver.files import read_depth_npy, read_depth_png, read_json
from equiperceiver.scenes.colmap_array import read_colmap_array

if TYPE_CHECKING:
    from equiperceiver.data.colmap import ColmapScene

DEFAULT_DEPTH_UNITS = 1000.0  # 16-bit PNG in millimetres (ScanNet, the synthetic layout)


def _fit(depth: np.ndarray, size: tuple[int, int], path: Path) -> np.ndarray:
    h, w = depth.shape
    if abs(h / w - size[0] / size[1]) > 0.01 * size[0] / size[1]:
        raise DataError(
            path, f"depth map is {w}x{h} (WxH) but its image is {size[1]}x{size[0]}: the aspect ratios differ"
        )
    return resize_depth(depth, size)


def gt_depth_folder(image_dir: Path, depth_dir: Path | None) -> Path:
    folder = Path(depth_dir) if depth_dir is not None else Path(image_dir).parent / "depth"
    if not folder.is_dir():
        raise DataError(
            folder,
            "ground-truth depth folder not found (--depth-source gt reads depth files named like the "
            "images, .npy in metres or 16-bit .png; pass --depth-dir)",
        )
    return folder


def gt_depth_units(image_dir: Path, units_per_metre: float | None) -> float:
    """The unit of 16-bit depth PNGs: given, else ``cameras.json``'s ``depth_units_per_metre`` beside the
    images, else mm."""
    if units_per_metre is not None:
        return float(units_per_metre)
    meta_path = Path(image_dir).parent / "cameras.json"
    if meta_path.is_file():
        meta = read_json(meta_path)
        if isinstance(meta, dict) and "depth_units_per_metre" in meta:
            return float(meta["depth_units_per_metre"])
    return DEFAULT_DEPTH_UNITS


def read_gt_depth(
    names: list[str],
    size: tuple[int, int],
    *,
    image_dir: Path,
    depth_dir: Path | None = None,
    units_per_metre: float | None = None,
    scene: ColmapScene | None = None,
) -> np.ndarray:
    """Metric depth ``(V, H, W)`` of images ``names`` from ``depth_dir/<name without suffix>.npy`` (metres) or
    ``.png`` (16 bit).

    With ``scene`` (whose views are ``names``, in order) each map follows its image through the scene's
    undistortion and resizing; without it, it is resized to ``size``."""
    folder = gt_depth_folder(image_dir, depth_dir)
    units = gt_depth_units(image_dir, units_per_metre)
    out = np.zeros((len(names),) + tuple(size), dtype=np.float32)
    for i, name in enumerate(names):
        stem = folder / Path(name).with_suffix("")
        npy, png = stem.with_name(stem.name + ".npy"), stem.with_name(stem.name + ".png")
        if npy.is_file():
            depth, path = read_depth_npy(npy), npy
        elif png.is_file():
            depth, path = read_depth_png(png, units_per_metre=units), png
        else:
            raise DataError(
                png, f"no ground-truth depth for image {name} (looked for {npy.name} and {png.name})"
            )
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        out[i] = scene.fit_depth(i, depth, path) if scene is not None else _fit(depth, size, path)
    return out


def colmap_depth_folder(model_dir: Path, image_dir: Path, given: Path | None) -> Path:
    """``stereo/depth_maps`` of a COLMAP dense workspace: given, or searched beside the model and the
    images."""
    if given is not None:
        if not Path(given).is_dir():
            raise DataError(given, "COLMAP depth-map folder not found")
        return Path(given)
    model_dir, image_dir = Path(model_dir).resolve(), Path(image_dir).resolve()
    candidates = [
        model_dir / "stereo" / "depth_maps",
        model_dir.parent / "stereo" / "depth_maps",
        model_dir.parent.parent / "stereo" / "depth_maps",
        image_dir.parent / "stereo" / "depth_maps",
    ]
    for folder in candidates:
        if folder.is_dir():
            return folder
    raise DataError(
        model_dir,
        "no COLMAP dense depth maps found (looked for stereo/depth_maps beside the model and the "
        "images; run COLMAP's patch_match_stereo, or pass the folder)",
    )


def read_colmap_depth(
    names: list[str], size: tuple[int, int], *, folder: Path
) -> tuple[np.ndarray, list[str]]:
    """Depth ``(V, H, W)`` in model units from ``<name>.geometric.bin`` (else ``.photometric.bin``); also the
    kind used per view."""
    out = np.zeros((len(names),) + tuple(size), dtype=np.float32)
    kinds = []
    for i, name in enumerate(names):
        geometric, photometric = folder / f"{name}.geometric.bin", folder / f"{name}.photometric.bin"
        path = geometric if geometric.is_file() else photometric
        if not path.is_file():
            raise DataError(geometric, f"no COLMAP depth map for image {name} (nor {photometric.name})")
        depth = read_colmap_array(path)
        if depth.ndim != 2:
            raise DataError(path, f"expected a one-channel depth map, got {depth.shape[-1]} channels")
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        out[i] = _fit(depth, size, path)
        kinds.append("geometric" if path == geometric else "photometric")
    return out, kinds

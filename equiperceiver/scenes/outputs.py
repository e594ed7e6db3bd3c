"""The per-view files ``predict`` and ``reconstruct`` write: file stems named after the images, 16-bit depth
PNGs with colour-mapped pictures, and confidence pictures (every file atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.data.depth_preview import colorize_depth
from equiperceiver.errors import DataError
from equiperceiver.files import write_png_atomic

MAX_UINT16 = 65535


def view_file_stem(name: str) -> str:
    """A flat file stem for an image name (sub-folders joined with ``__``, suffix dropped)."""
    return Path(name).with_suffix("").as_posix().replace("/", "__")


def check_distinct_stems(names: list[str], source: str | Path) -> None:
    """DataError naming ``source`` when two image names have one :func:`view_file_stem` (``a.png`` and
    ``a.jpg``): their views would write the same output files, the first view's lost."""
    first: dict[str, str] = {}
    for name in names:
        stem = view_file_stem(name)
        if stem not in first:
            first[stem] = name
        elif first[stem] == name:
            raise DataError(source, f"two images share the file name {name} (output files are named by it)")
        else:
            raise DataError(
                source,
                f"images {first[stem]} and {name} would write the same output files ({stem}.*: output files "
                "are named without the suffix); rename one",
            )


def depth_png_units(depths: np.ndarray, preferred: float) -> float:
    """PNG units per depth unit: ``preferred``, divided by 10 until the largest depth fits 16 bits."""
    units = preferred
    top = float(depths.max(initial=0.0))
    while top * units > MAX_UINT16:
        units /= 10.0
    return units


def write_depth_pngs(
    out_dir: Path, names: list[str], depths: np.ndarray, *, units: float, bar: bool = False
) -> list[Path]:
    """Per view ``depth/<stem>.png`` (16 bit, ``depth * units``, 0 = none) and ``depth/<stem>.color.png``
    (turbo, one scale for all views: the 2nd-98th percentile of the depths; ``bar``: with a colour bar in
    depth units)."""
    values = depths[depths > 0]
    lo, hi = (
        (float(np.percentile(values, 2)), float(np.percentile(values, 98))) if values.size else (0.0, 1.0)
    )
    paths = []
    for name, depth in zip(names, depths):
        stem = view_file_stem(name)
        raw = np.round(depth.astype(np.float64) * units).clip(0, MAX_UINT16).astype(np.uint16)
        paths.append(write_png_atomic(out_dir / "depth" / f"{stem}.png", raw))
        picture = colorize_depth(depth, vmin=lo, vmax=hi)
        if bar:
            texts = [f"{hi:.3g}", f"{(lo + hi) / 2:.3g}", f"{lo:.3g}"]
            picture = np.concatenate(
                [picture, colour_bar(picture.shape[0], cmap="turbo", texts=texts)], axis=1
            )
        write_png_atomic(out_dir / "depth" / f"{stem}.color.png", picture)
    return paths


def write_confidence_pngs(
    out_dir: Path, names: list[str], confidence: np.ndarray, valid: np.ndarray
) -> list[Path]:
    """Per view ``depth/<stem>.confidence.png``: confidence ``(V, H, W)`` in [0, 1] colour-mapped (viridis,
    fixed 0-1 scale, black where ``valid`` is False) with a colour bar on the right."""
    paths = []
    for name, conf, ok in zip(names, confidence, valid):
        picture = colorize_depth(conf, valid=ok, vmin=0.0, vmax=1.0, cmap="viridis")
        picture = np.concatenate([picture, colour_bar(picture.shape[0])], axis=1)
        paths.append(write_png_atomic(out_dir / "depth" / f"{view_file_stem(name)}.confidence.png", picture))
    return paths


def colour_bar(
    height: int,
    *,
    cmap: str = "viridis",
    width: int = 56,
    labels=(1.0, 0.5, 0.0),
    texts: list[str] | None = None,
) -> np.ndarray:
    """``(height, width, 3)`` uint8: a vertical colour bar, value 1 at the top, 0 at the bottom, with
    ``labels`` (positions in [0, 1]) marked beside it and written as ``texts`` (default: the positions)."""
    from matplotlib import colormaps
    from PIL import Image, ImageDraw

    bar_w = max(6, width // 4)
    t = np.linspace(1.0, 0.0, height)[:, None].repeat(bar_w, axis=1)
    out = np.full((height, width, 3), 255, dtype=np.uint8)
    out[:, 2 : 2 + bar_w] = (colormaps[cmap](t)[..., :3] * 255).round().astype(np.uint8)
    image = Image.fromarray(out)
    draw = ImageDraw.Draw(image)
    for value, text in zip(labels, texts if texts is not None else [f"{v:.1f}" for v in labels]):
        y = round((1.0 - value) * (height - 1))
        draw.line([(2 + bar_w, y), (6 + bar_w, y)], fill=(0, 0, 0))
        draw.text((8 + bar_w, min(max(y - 5, 0), height - 11)), text, fill=(0, 0, 0))
    return np.asarray(image)

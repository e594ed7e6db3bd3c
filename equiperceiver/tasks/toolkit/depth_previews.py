"""PNG previews of per-pixel predictions: colour-map grids (one row per view) and the depth tasks'
image | GT | prediction | error rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from equiperceiver.data.depth_preview import colorize_depth
from equiperceiver.files import write_png_atomic


def write_map_previews(
    columns: list[torch.Tensor], height: int, width: int, out_dir: Path, *, prefix: str
) -> list[Path]:
    """Per sample a PNG ``{prefix}_{b}.png`` of per-pixel colour maps: one row per view, one column per map.
    ``columns``: maps ``(B, V, height * width, 3)`` with values in [0, 1] (e.g. GT | prediction)."""
    grid = torch.stack(
        [c.reshape(*c.shape[:2], height, width, 3) for c in columns], dim=3
    )  # (B, V, h, M, w, 3)
    rgb = (grid.flatten(1, 2).flatten(2, 3).clamp(0, 1) * 255).round().byte().cpu().numpy()
    return [write_png_atomic(Path(out_dir) / f"{prefix}_{b}.png", image) for b, image in enumerate(rgb)]


def write_depth_previews(
    images: torch.Tensor,
    gt: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    out_dir: Path,
    *,
    prefix: str,
    stride: int = 1,
) -> list[Path]:
    """Per sample a PNG ``{prefix}_{b}.png``: one row per view, columns image | GT depth | predicted depth |
    abs. rel. error. ``images (B, V, 3, H, W)``; depth maps ``(B, V, H/stride, W/stride)``."""
    out_dir = Path(out_dir)
    paths = []
    s = stride
    for b in range(depth.shape[0]):
        rows = []
        for v in range(depth.shape[1]):
            img = (
                images[b, v, :, s // 2 :: s, s // 2 :: s].permute(1, 2, 0).clamp(0, 1).cpu().numpy() * 255
            ).astype(np.uint8)
            g, p = gt[b, v].cpu().numpy(), depth[b, v].cpu().numpy()
            ok = valid[b, v].cpu().numpy() & (g > 0)
            lo, hi = (
                (float(np.percentile(g[ok], 2)), float(np.percentile(g[ok], 98))) if ok.any() else (0.1, 10.0)
            )
            err = np.where(ok, np.abs(p - g) / np.maximum(g, 1e-6), 0.0)
            rows.append(
                np.concatenate(
                    [
                        img,
                        colorize_depth(g, valid=ok, vmin=lo, vmax=hi),
                        colorize_depth(p, valid=np.ones_like(ok), vmin=lo, vmax=hi),
                        colorize_depth(err, valid=ok, vmin=0.0, vmax=0.5, cmap="magma"),
                    ],
                    axis=1,
                )
            )
        path = out_dir / f"{prefix}_{b}.png"
        write_png_atomic(path, np.concatenate(rows, axis=0))
        paths.append(path)
    return paths

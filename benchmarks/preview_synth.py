"""Preview of the stereo task's synthetic pairs: one row per pair, view 0 | view 1 | depth of view 0.

Run from a source checkout:  python benchmarks/preview_synth.py [--out docs/images/synthetic_pairs.png]
    [--pairs 6] [--size 192x256] [--seed 0] [--augment]  (``--augment`` also shows view 0 as training sees it)
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/images/synthetic_pairs.png")
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--size", default="192x256", help="HxW")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--augment", action="store_true", help="add a column: view 0 after training augmentation"
    )
    args = parser.parse_args()
    height, width = (int(x) for x in args.size.lower().split("x"))

    import torch
    from PIL import Image

    from equiperceiver.data.augment import AugmentConfig, augment_views
    from equiperceiver.data.depth_preview import colorize_depth
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config

    dataset = SyntheticDataset(
        config=photo_synth_config(height=height, width=width), num_scenes=args.pairs, seed=args.seed
    )
    gap, rows = 4, []
    for i in range(len(dataset)):
        views = dataset[i]
        images = views.images
        panels = [images[0], images[1]]
        if args.augment:
            panels.append(augment_views(images[:1], AugmentConfig(), torch.Generator().manual_seed(i))[0])
        panels = [(p.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for p in panels]
        panels.append(
            colorize_depth(views.depth[0].numpy(), valid=views.mask[0].numpy(), vmin=0.3, vmax=10.0)
        )
        row = np.full((height, len(panels) * (width + gap) - gap, 3), 255, np.uint8)
        for k, panel in enumerate(panels):
            row[:, k * (width + gap) : k * (width + gap) + width] = panel
        rows.append(row)
    grid = np.full((len(rows) * (height + gap) - gap, rows[0].shape[1], 3), 255, np.uint8)
    for r, row in enumerate(rows):
        grid[r * (height + gap) : r * (height + gap) + height] = row
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".png")
    os.close(fd)
    Image.fromarray(grid).save(tmp)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    print(f"wrote {out} ({grid.shape[1]}x{grid.shape[0]})")


if __name__ == "__main__":
    main()

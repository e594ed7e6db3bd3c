"""Every shipped model's predictions on fixed held-out inputs, saved or compared bit for bit.

For refactors that must not change what the models compute: record before, compare after, on the same
machine (float rounding of matrix products differs between CPUs, so a fingerprint is per machine).

    python benchmarks/prediction_fingerprint.py --out before.npz
    python benchmarks/prediction_fingerprint.py --compare before.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from equiperceiver.pretrained import SHIPPED
from equiperceiver.train.trained import load_trained

# a few eval samples of each task, from a seed no shipped evaluation uses
OVERRIDES = {
    "stereo_depth": ["task.data.eval_scenes=2", "task.data.eval_seed=880000"],
    "novel_view_depth": [
        "task.data.eval_scenes=2",
        "task.data.eval_sets_per_scene=1",
        "task.data.eval_seed=880000",
    ],
    "pose": ["task.data.eval_scenes=2", "task.data.eval_sets_per_scene=1", "task.data.eval_seed=880000"],
    "pointcloud_field": ["task.data.eval_shapes=2", "task.data.eval_seed=880000"],
}


def fingerprint(name: str) -> dict[str, np.ndarray]:
    """``{NAME/key: array}``: the task's predictions for its first eval batch."""
    probe = load_trained(f"pretrained:{name}")
    trained = load_trained(f"pretrained:{name}", overrides=OVERRIDES.get(probe.spec.name, []))
    dataset = trained.task.build_dataset("eval")
    batch = trained.task.collate([dataset[i] for i in range(min(2, len(dataset)))])
    torch.manual_seed(0)
    with torch.no_grad():
        prediction = trained.task.predict(trained.model, batch)
    return {
        f"{name}/{key}": value.detach().cpu().numpy()
        for key, value in prediction.items()
        if isinstance(value, torch.Tensor)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", type=Path, help="write the fingerprint (.npz)")
    group.add_argument("--compare", type=Path, help="compare with a fingerprint written before")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # one reduction order
    arrays: dict[str, np.ndarray] = {}
    for name in sorted(SHIPPED):
        arrays.update(fingerprint(name))
    if args.out:
        tmp = args.out.with_name(args.out.name + ".tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(args.out)
        print(f"{args.out}: {len(arrays)} arrays of {len(SHIPPED)} models")
        return 0
    before = dict(np.load(args.compare))
    changed = 0
    for key in sorted(set(before) | set(arrays)):
        if key not in before or key not in arrays:
            print(f"{key}: only {'before' if key in before else 'now'}")
            changed += 1
        elif before[key].shape != arrays[key].shape or not np.array_equal(before[key], arrays[key]):
            diff = (
                np.abs(before[key].astype(np.float64) - arrays[key]).max()
                if before[key].shape == arrays[key].shape
                else "shape"
            )
            print(f"{key}: differs (max {diff})")
            changed += 1
    print(f"{len(arrays) - changed} of {len(set(before) | set(arrays))} arrays bitwise identical")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())

"""The decoder's query stride (``inference.query_stride``, ``equiperceiver.load(..., query_stride=n)``): the
depth decoded at the centres of n x n blocks of the model size and upsampled, against every pixel (n = 1).

For each checkpoint and stride: abs_rel, raw and median-scaled, of the model alone and of the refined
default of ``predict_depth``, on held-out generated photo-like pairs rendered at 384x512 (seed 930000; no
training set or other table uses it) and on the real Middlebury 2014 Motorcycle pair (741x500, ground truth,
as ``real_stereo.py``); and the seconds a Motorcycle pair takes, the model alone and refined (the least of
``--repeats`` rounds over the strides), with the ratio to stride 1 of the same checkpoint in the same process.

    python benchmarks/query_stride.py --out /tmp/stride                    # both shipped models
    python benchmarks/query_stride.py --out /tmp/stride --pairs 1 --strides 1,2

``--json PATH`` also writes the table for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from _runs import (
    add_checkpoint_arguments,
    add_json_argument,
    chosen_checkpoints,
    markdown_table,
    photo_like_pairs,
    write_results,
)
from real_stereo import DEPTH_RANGE, motorcycle, scores
from tqdm import tqdm

SEED = 930000
RENDER = (384, 512)
COLUMNS = [
    "model",
    "query stride",
    "generated, alone",
    "generated, refined",
    "Motorcycle, alone",
    "Motorcycle, refined",
    "Motorcycle s/pair, alone",
    "Motorcycle s/pair, refined",
]


def target(gt: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GT depth and the pixels scored: known, within the depth range ``real_stereo.py`` scores."""
    return gt, known & (gt > DEPTH_RANGE[0]) & (gt < DEPTH_RANGE[1])


def abs_rels(predictor, images, K, world_from_cam, gts, refine: bool) -> tuple[float, float]:
    """Mean abs_rel raw and median-scaled of ``predict_depth`` over the views with ground truth ``gts``
    (``(gt, valid)`` per view, None for a view without)."""
    depth = predictor.predict_depth(images, K, world_from_cam, pairs=[(0, 1)], refine=refine).depth
    found = [scores(np.asarray(depth[v], np.float64), *gt) for v, gt in enumerate(gts) if gt is not None]
    return float(np.mean([s["abs_rel"] for s in found])), float(
        np.mean([s["abs_rel_median_scaled"] for s in found])
    )


def measure(path: str, strides: list[int], pairs: list, repeats: int) -> list[dict]:
    from equiperceiver.predict import load

    left, right, gt, K, world_from_cam = motorcycle()
    real = (np.stack([left, right]), K, world_from_cam)
    real_gts = [target(np.nan_to_num(gt), np.isfinite(gt)), None]
    rows, predictors = [], []
    for stride in strides:
        predictor = load(path, device="cpu", query_stride=stride)
        predictors.append(predictor)
        row = {"stride": stride}
        for refine in (False, True):
            key = "refined" if refine else "alone"
            found = []
            for views in tqdm(pairs, desc=f"{path} stride {stride} {key}", leave=False):
                gts = [target(views.depth[v].double().numpy(), views.mask[v].numpy()) for v in range(2)]
                arrays = (
                    views.images[:2].permute(0, 2, 3, 1).numpy(),
                    views.intrinsics[:2].numpy(),
                    torch.linalg.inv(views.cam_from_world[:2].double()).numpy(),
                )
                found.append(abs_rels(predictor, *arrays, gts, refine))
            row[f"generated {key}"] = np.mean(found, axis=0).tolist()
            row[f"real {key}"] = list(abs_rels(predictor, *real, real_gts, refine))  # also the warm-up
            row[f"seconds {key}"] = float("inf")
        rows.append(row)
    # timed round-robin over the strides, so a slow spell of the machine falls on all of them alike
    for _ in range(repeats):
        for row, predictor in zip(rows, predictors):
            for refine in (False, True):
                t0 = time.perf_counter()
                predictor.predict_depth(*real, pairs=[(0, 1)], refine=refine)
                key = f"seconds {'refined' if refine else 'alone'}"
                row[key] = min(row[key], time.perf_counter() - t0)
    return rows


def cells(name: str, rows: list[dict]) -> list[list]:
    """Table rows: abs_rel raw / median-scaled, seconds with the ratio to stride 1's."""
    base = next((r for r in rows if r["stride"] == 1), rows[0])
    pair = lambda v: f"{v[0]:.3f} / {v[1]:.3f}"  # noqa: E731
    timed = lambda r, k: f"{r[k]:.2f} ({r[k] / base[k]:.2f}x)"  # noqa: E731
    return [
        [
            name,
            r["stride"],
            pair(r["generated alone"]),
            pair(r["generated refined"]),
            pair(r["real alone"]),
            pair(r["real refined"]),
            timed(r, "seconds alone"),
            timed(r, "seconds refined"),
        ]
        for r in rows
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_checkpoint_arguments(parser)
    parser.add_argument("--pairs", type=int, default=8, help="held-out generated pairs (default 8)")
    parser.add_argument(
        "--strides", default="1,2,4", help="query strides, the first the reference (default 1,2,4)"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="timed Motorcycle rounds, the least kept (default 3)"
    )
    add_json_argument(parser)
    args = parser.parse_args(argv)
    strides = [int(x) for x in args.strides.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    pairs = photo_like_pairs(args.pairs, SEED, RENDER)
    results = {
        name: measure(path, strides, pairs, args.repeats) for name, path in chosen_checkpoints(args).items()
    }
    rows = [row for name, found in results.items() for row in cells(name, found)]
    text = markdown_table(COLUMNS, rows)
    print(text)
    (out / "query_stride.json").write_text(json.dumps(results, indent=1))
    (out / "query_stride.md").write_text(text + "\n")
    if args.json:
        write_results(
            args.json,
            title="The decoder's query stride: abs_rel raw / median-scaled of the model alone and refined "
            f"on {args.pairs} held-out generated pairs at {RENDER[0]}x{RENDER[1]} (seed {SEED}) and on "
            "Motorcycle, and seconds per Motorcycle pair (ratio to stride 1)",
            script=__file__,
            columns=COLUMNS,
            rows=[dict(zip(COLUMNS, r)) for r in rows],
            threads=torch.get_num_threads(),
        )


if __name__ == "__main__":
    main()

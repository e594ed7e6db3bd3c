"""How well a confidence ranks the errors of the refined depth (``predict_depth``'s default): sparsification.

For each checkpoint, the refined depth of held-out generated photo-like pairs rendered at 384x512 (seed
930000; no training set uses it) and of the real Middlebury 2014 Motorcycle pair (the left view, as
``real_stereo.py``) is scored on the most confident 25%, 50%, 75% and all of its pixels (mean abs_rel),
ranked by three confidences: the model's own (upsampled from the model size), the refinement's match
weight alone, and what ``predict_depth`` returns, ``refined_confidence`` (their mean). A good confidence
gives the lowest error on its most confident pixels, falling towards the whole image's.

    python benchmarks/refined_confidence.py --out /tmp/confidence
    python benchmarks/refined_confidence.py --out /tmp/confidence --pairs 1

``--json PATH`` also writes the table for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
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
from real_stereo import DEPTH_RANGE, motorcycle
from tqdm import tqdm

SEED = 930000
RENDER = (384, 512)
SHARES = (0.25, 0.5, 0.75, 1.0)
COLUMNS = ["model", "pairs", "ranked by", *(f"abs_rel, most confident {round(100 * s)}%" for s in SHARES)]


def sparsification(depth, gt, valid, confidence) -> list[float]:
    """Mean abs_rel of the most confident ``SHARES`` of the valid pixels."""
    error = np.abs(depth[valid] - gt[valid]) / gt[valid]
    order = np.argsort(-confidence[valid], kind="stable")
    return [float(error[order[: max(1, int(s * len(error)))]].mean()) for s in SHARES]


def refined(predictor, images, K, world_from_cam):
    """The refined depth ``(2, H, W)``, the model's confidence and the match weight, both ``(2, H, W)``."""
    from equiperceiver.predict.inputs import views_from_arrays
    from equiperceiver.predict.predictor import depth_from_pairs
    from equiperceiver.stereo.refine import refine_views

    views = views_from_arrays(images, K, world_from_cam).views
    depth, confidence = depth_from_pairs(2, [(0, 1)], predictor.predict_pairs(views, [(0, 1)]))
    refined, weight = refine_views(  # what predict_depth's refinement runs (poses in metres)
        views.images, views.intrinsics, views.cam_from_world.double(), torch.from_numpy(depth), [[1], [0]]
    )
    return refined.numpy(), confidence, weight.numpy()


def measure(path: str, pairs: list) -> dict[str, dict[str, list[float]]]:
    from equiperceiver.predict import load
    from equiperceiver.predict.predictor import refined_confidence

    predictor = load(path, device="cpu")
    rankings = {
        "the model's confidence": lambda w, c: c,
        "the match weight": lambda w, c: w,
        "refined_confidence (returned)": refined_confidence,
    }
    found = {"generated": {k: [] for k in rankings}, "Motorcycle": {k: [] for k in rankings}}
    for views in tqdm(pairs, desc=path, leave=False):
        depth, confidence, weight = refined(
            predictor,
            views.images[:2].permute(0, 2, 3, 1).numpy(),
            views.intrinsics[:2].numpy(),
            torch.linalg.inv(views.cam_from_world[:2].double()).numpy(),
        )
        for v in range(2):
            gt = views.depth[v].double().numpy()
            valid = views.mask[v].numpy() & (gt > DEPTH_RANGE[0]) & (gt < DEPTH_RANGE[1])
            for name, rank in rankings.items():
                score = sparsification(depth[v], gt, valid, rank(weight[v], confidence[v]))
                found["generated"][name].append(score)
    left, right, gt, K, world_from_cam = motorcycle()
    depth, confidence, weight = refined(predictor, np.stack([left, right]), K, world_from_cam)
    valid = np.isfinite(gt) & (gt > DEPTH_RANGE[0]) & (gt < DEPTH_RANGE[1])
    for name, rank in rankings.items():
        found["Motorcycle"][name].append(
            sparsification(depth[0], np.nan_to_num(gt), valid, rank(weight[0], confidence[0]))
        )
    return {where: {k: np.mean(v, axis=0).tolist() for k, v in per.items()} for where, per in found.items()}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_checkpoint_arguments(parser)
    parser.add_argument("--pairs", type=int, default=8, help="held-out generated pairs (default 8)")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    pairs = photo_like_pairs(args.pairs, SEED, RENDER)
    rows = []
    for name, path in chosen_checkpoints(args).items():
        for where, per in measure(path, pairs).items():
            label = f"{args.pairs} generated {RENDER[0]}x{RENDER[1]}" if where == "generated" else where
            rows += [[name, label, ranking, *(f"{x:.4f}" for x in values)] for ranking, values in per.items()]
    text = markdown_table(COLUMNS, rows)
    print(text)
    (out / "refined_confidence.md").write_text(text + "\n")
    if args.json:
        write_results(
            args.json,
            title="Sparsification of the refined depth: mean abs_rel of its most confident pixels, ranked "
            f"by the model's confidence, the match weight and their mean (generated pairs seed {SEED}; "
            "Motorcycle's left view)",
            script=__file__,
            columns=COLUMNS,
            rows=[dict(zip(COLUMNS, r)) for r in rows],
            threads=torch.get_num_threads(),
        )


if __name__ == "__main__":
    main()

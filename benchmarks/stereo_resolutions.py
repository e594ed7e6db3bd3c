"""Stereo depth at several model resolutions, and the per-pixel median over them (the ``resolutions`` of
``DepthPredictor``, ``reconstruct --resolutions``), on held-out photo-like pairs.

For each checkpoint and each render size, every pair is predicted once at the training size times each
factor of ``--factors`` (through ``DepthPredictor.predict_pairs``, squeezed like training); the median
depth over the first k factors is then scored for k = 2 .. len(factors). Prints abs_rel and its ratio to
the training size's, per model and render size, and writes ``OUT/resolutions.json`` / ``.md``. The pairs
come from seed 555000 (training used seed 0, the stereo evaluation 100000).

    python benchmarks/stereo_resolutions.py --out /tmp/res                 # both shipped models
    python benchmarks/stereo_resolutions.py --out /tmp/res --pairs 4       # check the script

``--json PATH`` also writes the table for docs/benchmarks.md (``benchmarks/report.py``), one row per model and
render size.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from _runs import add_checkpoint_arguments, add_json_argument, chosen_checkpoints, write_results
from tqdm import tqdm

SEED = 555000


def abs_rel(depth: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    ok = mask & (gt > 0)
    return float(np.mean(np.abs(depth[ok] - gt[ok]) / gt[ok]))


def measure(path: str, render: tuple[int, int], factors: list[float], pairs: int) -> dict:
    """abs_rel (mean over images) per single factor and per median over the first k factors."""
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config
    from equiperceiver.predict import load

    predictor = load(path, device="cpu")
    data = SyntheticDataset(
        config=photo_synth_config(height=render[0], width=render[1]), num_scenes=pairs, seed=SEED
    )
    single = {f: [] for f in factors}
    median = {k: [] for k in range(2, len(factors) + 1)}
    for i in tqdm(range(pairs), desc=f"{path} at {render[0]}x{render[1]}", leave=False):
        views = data[i]
        gt, mask = views.depth.numpy(), views.mask.numpy()
        depths = [predictor.predict_pairs(views, [(0, 1)], resolutions=(f,))[0].depth for f in factors]
        for f, d in zip(factors, depths):
            single[f].append(abs_rel(d, gt, mask))
        for k in median:
            median[k].append(abs_rel(np.median(np.stack(depths[:k]), axis=0), gt, mask))
    return {
        "training_size": list(predictor.size),
        "single": {f"{f:g}": float(np.mean(v)) for f, v in single.items()},
        "median": {",".join(f"{f:g}" for f in factors[:k]): float(np.mean(v)) for k, v in median.items()},
    }


def table(results: dict) -> str:
    lines = ["| model | rendered at | resolutions | abs_rel | vs training size |", "|---|---|---|---|---|"]
    for name, per_render in results.items():
        for render, r in per_render.items():
            base = r["single"]["1"] if "1" in r["single"] else float("nan")
            rows = list(r["single"].items()) + [(f"median {k}", v) for k, v in r["median"].items()]
            for key, value in rows:
                lines.append(f"| {name} | {render} | {key} | {value:.4f} | {value / base:.3f}x |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_checkpoint_arguments(parser)
    parser.add_argument("--pairs", type=int, default=40, help="held-out pairs per render size (default 40)")
    parser.add_argument(
        "--render",
        nargs="+",
        default=["192x256", "96x128"],
        metavar="HxW",
        help="render sizes of the held-out pairs (default 192x256 96x128)",
    )
    parser.add_argument(
        "--factors",
        default="1,1.25,1.5,1.75",
        help="model resolutions (x the training size), the first 1 (default 1,1.25,1.5,1.75)",
    )
    add_json_argument(parser)
    args = parser.parse_args(argv)
    models = chosen_checkpoints(args)
    factors = [float(x) for x in args.factors.split(",")]
    if factors[0] != 1.0:
        raise SystemExit(f"--factors: the first factor must be 1 (the reference), got {args.factors}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    results = {}
    for name, path in models.items():
        results[name] = {}
        for render in args.render:
            size = tuple(int(x) for x in render.split("x"))
            results[name][render] = measure(path, size, factors, args.pairs)
    text = table(results)
    print(text)
    (out / "resolutions.json").write_text(json.dumps(results, indent=1))
    (out / "resolutions.md").write_text(text + "\n")
    if args.json:
        write_json(args.json, results, factors, pairs=args.pairs)


def write_json(path: str, results: dict, factors: list[float], *, pairs: int) -> None:
    """One row per model and render size: abs_rel at each factor and of each median, with the ratio to
    the training size's in brackets."""
    singles = [f"{f:g}" for f in factors]
    medians = [",".join(singles[:k]) for k in range(2, len(factors) + 1)]
    columns = ["model", "rendered at", *(f"x{f}" for f in singles)]
    columns += [f"median x{singles[0]}-{m.split(',')[-1]}" for m in medians]
    rows = []
    for name, per_render in results.items():
        for render, r in per_render.items():
            base = r["single"][singles[0]]
            values = [r["single"][f] for f in singles] + [r["median"][m] for m in medians]
            cells = [f"{base:.3f}"] + [f"{v:.3f} ({v / base:.2f}x)" for v in values[1:]]
            rows.append(dict(zip(columns, [name, render, *cells])))
    write_results(
        path,
        title=f"Stereo checkpoints' abs_rel on {pairs} held-out photo-like pairs (seed {SEED}) predicted at "
        "multiples of the training size and as the per-pixel median over them; in brackets the ratio to one "
        "pass at the training size",
        script=__file__,
        columns=columns,
        rows=rows,
        threads=torch.get_num_threads(),
    )


if __name__ == "__main__":
    main()

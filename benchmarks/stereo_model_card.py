"""The numbers of docs/models.md for shipped (or any) stereo checkpoints, measured in one process.

For each checkpoint: held-out synthetic scenes of its own training config (other seeds than training),
rendered at its model size (``DepthPredictor.size``), in the dataset's frame and in random SE(3) world
frames, the constant-depth reference, the median of pred/GT, the confidence sparsification curve;
optionally the agreement with a real COLMAP model's sparse points through `equiperceiver reconstruct`; and
the time to load the model and predict one pair at its model size (median of 3, interleaved between the
checkpoints).

    python benchmarks/stereo_model_card.py --out /tmp/card \\
        --colmap SCENE/sparse/0 --images SCENE/images      # defaults: both shipped models

``--json PATH`` also writes the tables for docs/benchmarks.md (``benchmarks/report.py``): the accuracy to
PATH, the timings to ``<PATH stem>_speed.json`` and the sparse-point agreement to ``<PATH stem>_colmap.json``
beside it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from _runs import add_checkpoint_arguments, add_json_argument, chosen_checkpoints, write_results

COLUMNS = ("abs_rel", "rmse", "a1", "abs_rel_median_scaled", "pred_over_gt")
SPARSIFICATION = ("abs_rel_conf_25", "abs_rel_conf_50", "abs_rel_conf_75", "abs_rel_conf_100")


def synthetic_metrics(path: str, size: tuple[int, int], out: Path) -> dict:
    """``equiperceiver eval`` of the checkpoint at ``path`` on its held-out scenes rendered at ``size``."""
    from equiperceiver.train.runner import evaluate_checkpoint

    # every held-out pair, whatever the checkpoint's own eval section cut its training-end evaluation to,
    # rendered at the model size the API runs it at (a model trained on windows of larger renders records it)
    height, width = size
    overrides = ["eval.max_batches=0", f"task.data.height={height}", f"task.data.width={width}"]
    return evaluate_checkpoint(path, out_dir=out, overrides=overrides, progress=False)


def colmap_runs(resolutions: tuple[float, ...]) -> list[tuple[str, list[str]]]:
    """``(label suffix, reconstruct flags)`` of the model alone on real photos: its recorded ``resolutions``
    and, where it records several, one pass."""
    count = len(resolutions)
    if count == 1:
        return [(", --no-refine", ["--no-refine"])]
    one = ["--resolutions", "1", "--no-refine"]
    return [(f" ({count} resolutions, --no-refine)", ["--no-refine"]), (", " + " ".join(one), one)]


def colmap_agreement(path: str, colmap: str, images: str, out: Path, flags: list[str]) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "equiperceiver.cli",
        "reconstruct",
        colmap,
        "--images",
        images,
        "--checkpoint",
        path,
        "--out",
        str(out),
        *flags,  # the model alone (--no-refine): the refinement has its rows in reconstruct_aerial
        "--quiet",
        "--overwrite",  # the benchmark's own folder under --out: a re-run replaces it
    ]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"reconstruct failed for {path}:\n{done.stderr[-2000:]}")
    report = json.loads((out / "report.json").read_text())
    return {"views": report["sparse_agreement"]["views"], "points": report["points"], "mesh": report["mesh"]}


def load_and_predict_seconds(path: str, views) -> tuple[float, float]:
    """Seconds to build + load the model and predict one pair, and the prediction alone."""
    from equiperceiver.predict import load

    t0 = time.perf_counter()
    model = load(path, device="cpu")
    t1 = time.perf_counter()
    with torch.no_grad():
        model.predict_pairs(views, [(0, 1)])
    t2 = time.perf_counter()
    return t2 - t0, t2 - t1


def test_pair(size: tuple[int, int]):
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config

    return SyntheticDataset(config=photo_synth_config(height=size[0], width=size[1]), num_scenes=1, seed=7)[0]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_checkpoint_arguments(parser)
    parser.add_argument("--colmap", help="a COLMAP model folder with real photos (sparse-point agreement)")
    parser.add_argument("--images", help="its images folder")
    parser.add_argument(
        "--colmap-title",
        default="a real COLMAP model",
        help="what the COLMAP scene is, for the table's title (default: %(default)s)",
    )
    add_json_argument(parser)
    args = parser.parse_args(argv)
    from equiperceiver.predict import load

    models = chosen_checkpoints(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    results = {}
    for name, path in models.items():
        slug = name.lower().replace(" ", "").replace("+", "_")
        predictor = load(path, device="cpu")  # its model size and recorded resolutions
        results[name] = {"path": path, "synthetic": synthetic_metrics(path, predictor.size, out / slug)}
        if args.colmap:
            results[name]["colmap"] = {
                name + suffix: colmap_agreement(
                    path, args.colmap, args.images, out / f"{slug}_colmap{i}", flags
                )
                for i, (suffix, flags) in enumerate(colmap_runs(predictor.resolutions))
            }
    timings = {name: [] for name in models}
    views = test_pair((96, 128))
    for _ in range(3):
        for name, path in models.items():
            timings[name].append(load_and_predict_seconds(path, views))
    for name in models:
        results[name]["load_and_predict_s"] = statistics.median(t[0] for t in timings[name])
        results[name]["predict_s"] = statistics.median(t[1] for t in timings[name])
    lines = ["| model | frame | " + " | ".join(COLUMNS) + " |", "|---|---|" + "---|" * len(COLUMNS)]
    for name, r in results.items():
        for frame in ("dataset", "random_se3"):
            row = r["synthetic"][frame]
            lines.append(
                f"| {name} | {frame} | "
                + " | ".join(f"{row.get(k, float('nan')):.3f}" for k in COLUMNS)
                + " |"
            )
    ref = next(iter(results.values()))["synthetic"]["reference"]
    lines.append(
        "| constant (train median) | — | "
        + " | ".join(f"{ref.get(k, float('nan')):.3f}" for k in COLUMNS)
        + " |"
    )
    lines += [
        "",
        "| model | " + " | ".join(SPARSIFICATION) + " | load + predict (s) | predict (s) |",
        "|---|" + "---|" * (len(SPARSIFICATION) + 2),
    ]
    for name, r in results.items():
        row = r["synthetic"]["dataset"]
        lines.append(
            f"| {name} | "
            + " | ".join(f"{row.get(k, float('nan')):.3f}" for k in SPARSIFICATION)
            + f" | {r['load_and_predict_s']:.2f} | {r['predict_s']:.2f} |"
        )
    if args.colmap:
        lines += [
            "",
            "| model | view | points | abs_rel | abs_rel (median-scaled) | Spearman |",
            "|---|---|---|---|---|---|",
        ]
        for r in results.values():
            for label, run in r["colmap"].items():
                for view, a in run["views"].items():
                    lines.append(
                        f"| {label} | {view} | {a['points']} | {a['abs_rel']:.3f} | "
                        f"{a['abs_rel_median_scaled']:.3f} | {a['spearman']:.2f} |"
                    )
    md = "\n".join(lines)
    (out / "card.json").write_text(json.dumps(results, indent=1, default=float))
    (out / "card.md").write_text(md + "\n")
    print(md)
    if args.json:
        write_json(Path(args.json), results, colmap=args.colmap_title if args.colmap else None)


def write_json(path: Path, results: dict, *, colmap: str | None) -> None:
    """The card's tables in benchmarks/report.py's schema (see the module docstring)."""

    def value(row: dict, key: str):
        v = row.get(key)
        return None if v is None or v != v else round(float(v), 3)

    columns = ["model", "frame", "abs_rel", "rmse", "δ<1.25", "abs_rel median-scaled", "pred/GT"]
    columns.append("abs_rel of the 25% / 50% / 75% most confident pixels")
    rows = []
    for name, r in results.items():
        for frame, label in (("dataset", "dataset"), ("random_se3", "random SE(3)")):
            m = r["synthetic"][frame]
            conf = [m.get(k) for k in SPARSIFICATION[:3]]
            sparsification = (
                " / ".join(f"{v:.3f}" for v in conf) if all(v is not None for v in conf) else None
            )
            rows.append([name, label, *(value(m, k) for k in COLUMNS), sparsification])
    ref = next(iter(results.values()))["synthetic"]["reference"]
    rows.append(["constant (training median)", None, *(value(ref, k) for k in COLUMNS[:4]), None, None])
    common = dict(script=__file__, threads=torch.get_num_threads())
    write_results(
        path,
        title="Stereo checkpoints on held-out photo-like scenes of their training config (other seeds), in "
        "the dataset's frame and averaged over random SE(3) world frames",
        columns=columns,
        rows=[dict(zip(columns, row)) for row in rows],
        note="pred/GT is the median of predicted over true depth, 1 for a metric scale.",
        **common,
    )
    columns = ["model", "load + predict (s)", "predict (s)"]
    write_results(
        path.with_name(f"{path.stem}_speed.json"),
        title="Time to load a stereo checkpoint and predict one 96x128 pair in one pass at its model size "
        "(median of 3, imports done)",
        columns=columns,
        rows=[
            dict(zip(columns, [name, round(r["load_and_predict_s"], 2), round(r["predict_s"], 2)]))
            for name, r in results.items()
        ],
        **common,
    )
    if colmap:
        columns = ["model", "view", "points", "abs_rel", "abs_rel median-scaled", "Spearman"]
        rows = [
            [label, view, a["points"], round(a["abs_rel"], 3), round(a["abs_rel_median_scaled"], 3)]
            + [round(a["spearman"], 2)]
            for r in results.values()
            for label, run in r["colmap"].items()
            for view, a in run["views"].items()
        ]
        write_results(
            path.with_name(f"{path.stem}_colmap.json"),
            title=f"Agreement of the checkpoints' depth with the sparse points of {colmap}, per view, "
            "through equiperceiver reconstruct",
            columns=columns,
            rows=[dict(zip(columns, row)) for row in rows],
            note="abs_rel is taken after reconstruct scales the scene to a 2.5 m median depth and so "
            "includes that guess, while the median-scaled abs_rel and the rank correlation (Spearman) do "
            "not.",
            **common,
        )


if __name__ == "__main__":
    main()

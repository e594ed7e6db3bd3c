"""The paper's Table 4 ablation on our stereo task: the stereo model (``epio_stereo``) and one change at a
time, every variant trained with ``equiperceiver run tasks/stereo_depth`` on the same data, steps, batch
and optimiser, then evaluated on the same held-out pairs in the dataset's frame and in random SE(3) world
frames. Prints a markdown table beside the paper's numbers and writes it with all metrics to
``OUT/ablation.json`` / ``OUT/ablation.md``.

A variant whose run folder already holds ``metrics.json`` is read, not retrained (an interrupted run
continues). ``--jobs 2`` trains two variants at once, one thread each (2 cores).

    python benchmarks/stereo_ablation.py --out runs/ablation --jobs 2       # 2 seeds, ~1 h on 2 cores
    python benchmarks/stereo_ablation.py --out /tmp/ab --preset smoke       # check the script (seconds)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _runs import add_seeded_run_arguments, mean_spread, train_runs

ROOT = Path(__file__).resolve().parents[1]
# name -> (row label, model preset (configs/model/ablations/), the paper's Abs.Rel / RMSE / δ<1.25)
VARIANTS = {
    "full": ("Full model (l_max 8)", "epio_stereo", (0.086, 0.229, 0.923)),
    "no_camera": (
        "w/o camera information (no ray/camera embedding)",
        "epio_stereo_no_camera",
        (0.229, 0.473, 0.661),
    ),
    "no_camera_latent": ("w/o camera-rotation latent", "epio_stereo_no_camera_latent", None),
    "fourier": ("w/ Fourier instead of SH", "epio_stereo_fourier", (0.131, 0.318, 0.843)),
    "conventional_attention": (
        "w/o equi-attention (conventional)",
        "epio_stereo_conventional_attention",
        (0.127, 0.314, 0.851),
    ),
    "lmax1": ("l_max = 1", "epio_stereo_lmax1", (0.134, 0.310, 0.869)),
    "lmax2": ("l_max = 2", "epio_stereo_lmax2", (0.125, 0.302, 0.875)),
    "lmax4": ("l_max = 4", "epio_stereo_lmax4", (0.116, 0.283, 0.898)),
}
#: the shared CPU budget (overridable on the command line): fixed steps, not minutes, so that a variant's
#: speed does not change how much it learns
BUDGET = [
    "train.steps=400",
    "train.max_minutes=0",
    "train.checkpoint_every=0",
    "eval.random_frames=2",
    "eval.previews=1",
    "task.data.train_scenes=100",
    "task.data.train_sets_per_scene=4",
    "task.data.eval_scenes=10",
    "task.data.eval_sets_per_scene=2",
]
COLUMNS = [("abs_rel", "Abs.Rel."), ("rmse", "RMSE"), ("a1", "δ<1.25")]


def table(results: dict, seeds: list[int]) -> str:
    """Markdown: ours in the dataset frame and in random frames (mean ± half the range over the seeds), the
    paper's, and the constant predictor."""
    lines = [
        "| variant | "
        + " | ".join(c for _, c in COLUMNS)
        + " | Abs.Rel. (random SE(3)) | paper Abs.Rel. / RMSE / δ<1.25 |",
        "|" + "---|" * (len(COLUMNS) + 3),
    ]
    for key in dict.fromkeys(k for k, _ in results):
        label, _, paper = VARIANTS[key]
        runs = [results[(key, s)] for s in seeds]
        ours = " | ".join(mean_spread([m["dataset"][k] for m in runs]) for k, _ in COLUMNS)
        moved = mean_spread([m["random_se3"]["abs_rel"] for m in runs])
        paper_cells = " / ".join(f"{v:.3f}" for v in paper) if paper else "—"
        lines.append(f"| {label} | {ours} | {moved} | {paper_cells} |")
    ref = next(iter(results.values()))["reference"]
    lines.append(
        "| constant depth (train median) | " + " | ".join(f"{ref[k]:.3f}" for k, _ in COLUMNS) + " | — | — |"
    )
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/stereo_ablation")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), help="only these (default: all)")
    add_seeded_run_arguments(parser, each="variant")
    args = parser.parse_args(argv)
    out = Path(args.out)
    budget = [] if args.preset else BUDGET
    runs = {
        (key, seed): (
            out / f"{key}_seed{seed}",
            [*budget, *args.overrides, f"model.preset={VARIANTS[key][1]}", f"train.seed={seed}"],
        )
        for key in (args.variants or VARIANTS)
        for seed in args.seeds
    }
    t0 = time.perf_counter()
    keyed = train_runs(
        ROOT / "tasks" / "stereo_depth",
        {f"{key}, seed {seed}": v for (key, seed), v in runs.items()},
        preset=args.preset,
        jobs=args.jobs,
    )
    results = dict(zip(runs, keyed.values()))
    md = table(results, args.seeds)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(
        json.dumps({"budget": budget, "overrides": args.overrides, "results": keyed}, indent=1)
    )
    (out / "ablation.md").write_text(md + "\n")
    print(md)
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

"""The paper's Table 4 ablation on our stereo task: the stereo model (``epio_stereo``) and one change at a
time, every variant trained with ``equiperceiver run tasks/stereo_depth`` on the same data, steps, batch
and optimiser, then evaluated on the same held-out pairs in the dataset's frame and in random SE(3) world
frames. Prints a markdown table beside the paper's numbers and writes it with all metrics to
``OUT/ablation.json`` / ``OUT/ablation.md``.

A variant whose run folder already holds ``metrics.json`` is read, not retrained (an interrupted run
continues). ``--jobs 2`` trains two variants at once, one thread each (2 cores).

    python benchmarks/stereo_ablation.py --out runs/ablation --jobs 2       # 2 seeds, ~1 h on 2 cores
    python benchmarks/stereo_ablation.py --out /tmp/ab --preset smoke       # check the script (seconds)

``--variants A B --json PATH --merge`` trains only those variants and replaces their rows in an existing
results file (the others' rows, the constant row and the command lines before are kept; the budget and
the seeds must be the ones it was measured with).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _runs import (
    add_json_argument,
    add_seeded_run_arguments,
    markdown_table,
    mean_spread,
    threads_per_run,
    train_runs,
    write_results,
)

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
    "spherical_grid_attention": (
        "w/ spherical-grid attention (appendix)",
        "epio_stereo_spherical_grid_attention",
        None,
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


HEADER = ["variant", *(c for _, c in COLUMNS), "Abs.Rel. (random SE(3))", "paper Abs.Rel. / RMSE / δ<1.25"]


def table_rows(results: dict, seeds: list[int]) -> list[list]:
    """One row per variant: ours in the dataset frame and in random frames (mean ± half the range over the
    seeds), the paper's; then the constant predictor (cells as :data:`HEADER`, None for none)."""
    rows = []
    for key in dict.fromkeys(k for k, _ in results):
        label, _, paper = VARIANTS[key]
        runs = [results[(key, s)] for s in seeds]
        ours = [mean_spread([m["dataset"][k] for m in runs]) for k, _ in COLUMNS]
        moved = mean_spread([m["random_se3"]["abs_rel"] for m in runs])
        rows.append([label, *ours, moved, " / ".join(f"{v:.3f}" for v in paper) if paper else None])
    ref = next(iter(results.values()))["reference"]
    rows.append(["constant depth (train median)", *(f"{ref[k]:.3f}" for k, _ in COLUMNS), None, None])
    return rows


def table(results: dict, seeds: list[int]) -> str:
    """:func:`table_rows` as markdown."""
    return markdown_table(HEADER, table_rows(results, seeds))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/stereo_ablation")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), help="only these (default: all)")
    add_seeded_run_arguments(parser, each="variant")
    add_json_argument(parser)
    parser.add_argument(
        "--merge", action="store_true", help="with --json: replace only these variants' rows in the file"
    )
    args = parser.parse_args(argv)
    if args.merge and not (args.json and Path(args.json).is_file()):
        parser.error("--merge needs --json naming an existing results file")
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
    if args.json:
        steps = next(
            (o.partition("=")[2] for o in [*budget, *args.overrides][::-1] if o.startswith("train.steps=")),
            "?",
        )
        rows = [dict(zip(HEADER, row)) for row in table_rows(results, args.seeds)]
        fields = dict(
            title="The paper's Table-4 ablation on the stereo model: epio_stereo with one change each "
            f"(configs/model/ablations/), {steps} steps of batch 4 on 400 photo-like pairs, "
            f"{len(args.seeds)} training seeds, 40 held-out images; mean ± half the range over the seeds, "
            "the paper's ScanNet numbers beside",
            note="At this budget only differences beyond about ±0.05 abs_rel exceed what a training seed "
            "moves.",
            rows=rows,
        )
        if args.merge:
            fields = merged(Path(args.json), rows)
        write_results(
            args.json,
            script=__file__,
            columns=HEADER,
            threads=threads_per_run(args.jobs, args.overrides),
            **fields,
        )


def merged(path: Path, new: list[dict]) -> dict:
    """The results file ``path``'s title, note, rows and command, with the rows of ``new`` (by variant label)
    replaced or added in :data:`VARIANTS`' order (the constant row last, as measured before), both command
    lines (one a line), and both machines where they differ."""
    from report import command_line, machine

    old = json.loads(path.read_text())
    by_label = {r["variant"]: r for r in old["rows"]}
    by_label.update({r["variant"]: r for r in new if not r["variant"].startswith("constant")})
    order = [label for label, _, _ in VARIANTS.values()]
    rows = [by_label.pop(label) for label in order if label in by_label]
    rows += list(by_label.values())  # the constant row
    here = machine()
    labels = ", ".join(r["variant"] for r in new if not r["variant"].startswith("constant"))
    machine_text = old["machine"] if here == old["machine"] else f"{old['machine']}; {labels}: {here}"
    return {
        "title": old["title"],
        "note": old["note"],
        "rows": rows,
        "command": f"{old['command']}\n{command_line(__file__)}",
        "machine_text": machine_text,
    }


if __name__ == "__main__":
    main()

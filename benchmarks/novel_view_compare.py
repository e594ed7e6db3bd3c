"""The paper's "varying views" table on our synthetic split: abs_rel of novel-view depth with 2, 3 and 4
input views, EPIO against DeFiNe + CCJ, under one shared budget (same data, steps, batch, optimiser), over
several training seeds.

The query camera is the same (the last view of each 5-view camera set) for every input count. Each cell
is the mean over the seeds with the spread (half the range) after ±. Prints a markdown table and writes
it with all metrics to ``OUT/compare.json`` / ``OUT/compare.md``. A run folder that already holds
``metrics.json`` is read, not retrained.

    python benchmarks/novel_view_compare.py --out runs/novel_view --jobs 2          # ~40 min on 2 cores
    python benchmarks/novel_view_compare.py --out runs/nv --views 2 --seeds 0 train.steps=3000
    python benchmarks/novel_view_compare.py --out /tmp/nv --preset smoke --seeds 0  # check the script
    python benchmarks/novel_view_compare.py --out runs/nv_mixed --mixed --jobs 2 train.steps=1500
    python benchmarks/novel_view_compare.py --out runs/nvmix3x --mixed --jobs 2 -- train.steps=1500 \
        task.data.train_scenes=600   # 1800 sets: better with every view (docs/tasks.md), ~80 min

``--mixed`` trains one model per model and seed on every count of ``--views`` (``task.train_num_inputs``:
each step draws one) and evaluates it with each count (``RUN/eval_{n}views``), instead of one model per count.
``--json PATH`` also writes the table for docs/benchmarks.md (``benchmarks/report.py``).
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
MODELS = {
    "EPIO": ["model.preset=epio_stereo", "task.jitter=false"],
    "DeFiNe + CCJ": ["model.preset=define_stereo", "task.jitter=true"],
    "DeFiNe": ["model.preset=define_stereo", "task.jitter=false"],
}
#: the shared CPU budget (overridable on the command line): the default run's data and model, fixed steps
BUDGET = [
    "train.steps=500",
    "train.max_minutes=0",
    "train.checkpoint_every=0",
    "eval.random_frames=2",
    "eval.previews=1",
]


def table_rows(
    results: dict, models: list[str], views: list[int], seeds: list[int], key: str = "abs_rel"
) -> tuple[list[str], list[list[str]]]:
    """The table's column names and rows (cells as text)."""
    columns, rows = ["model", *(f"{n} views" for n in views)], []
    for frame, suffix in (("dataset", ""), ("random_se3", ", random SE(3) frames")):
        for name in models:
            cells = [mean_spread([results[(name, n, s)][frame][key] for s in seeds]) for n in views]
            rows.append([f"{name}{suffix}", *cells])
    ref = [results[(models[0], n, seeds[0])]["reference"][key] for n in views]
    rows.append(["constant depth (train median)", *(f"{r:.3f}" for r in ref)])
    return columns, rows


def table(results: dict, models: list[str], views: list[int], seeds: list[int], key: str = "abs_rel") -> str:
    return markdown_table(*table_rows(results, models, views, seeds, key))


def slug(name: str) -> str:
    return name.lower().replace(" + ", "_").replace(" ", "_")


def per_count_runs(args, out: Path, budget: list[str]) -> tuple[dict, dict]:
    """One run per model, input count and seed. Returns ``{(model, count, seed): metrics}`` and the same
    keyed by a readable name."""
    runs = {}
    for n in args.views:
        for name in args.models:
            for seed in args.seeds:
                folder = out / f"{slug(name)}_{n}views_seed{seed}"
                overrides = [
                    *budget,
                    *args.overrides,
                    *MODELS[name],
                    f"task.num_inputs={n}",
                    f"train.seed={seed}",
                ]
                if args.preset == "smoke":
                    overrides.append(f"task.data.num_extra_views={max(1, n - 1)}")
                runs[(name, n, seed)] = (folder, overrides)
    keyed = train_runs(
        ROOT / "tasks" / "novel_view_depth",
        {f"{k[0]}, {k[1]} views, seed {k[2]}": v for k, v in runs.items()},
        preset=args.preset,
        jobs=args.jobs,
    )
    results = dict(zip(runs, keyed.values()))
    return results, keyed


def mixed_runs(args, out: Path, budget: list[str]) -> tuple[dict, dict]:
    """One run per model and seed trained on every count of ``args.views``, evaluated with each count."""
    from equiperceiver.train.runner import evaluate_checkpoint

    runs = {}
    counts = sorted(args.views)
    for seed in args.seeds:  # seed-major: with --jobs 2 the models of one seed train side by side
        for name in args.models:
            overrides = [
                *budget,
                *args.overrides,
                *MODELS[name],
                f"task.train_num_inputs=[{','.join(map(str, counts))}]",
                f"task.num_inputs={counts[-1]}",
                f"train.seed={seed}",
            ]
            if args.preset == "smoke":
                overrides.append(f"task.data.num_extra_views={max(1, counts[-1] - 1)}")
            runs[(name, seed)] = (out / f"{slug(name)}_mixed_seed{seed}", overrides)
    train_runs(
        ROOT / "tasks" / "novel_view_depth",
        {f"{k[0]}, views {counts}, seed {k[1]}": v for k, v in runs.items()},
        preset=args.preset,
        jobs=args.jobs,
    )
    results, keyed = {}, {}
    for (name, seed), (folder, _) in runs.items():
        for n in counts:
            eval_dir = folder / f"eval_{n}views"
            done = eval_dir / "metrics.json"
            if done.is_file():
                metrics = json.loads(done.read_text())
            else:
                metrics = evaluate_checkpoint(
                    folder, out_dir=eval_dir, overrides=[f"task.num_inputs={n}"], progress=False
                )
            print(f"{name}, seed {seed}, {n} views: abs_rel {metrics['dataset']['abs_rel']:.3f}", flush=True)
            results[(name, n, seed)] = metrics
            keyed[f"{name}, trained on {counts}, {n} views, seed {seed}"] = metrics
    return results, keyed


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/novel_view_compare")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 4], help="input-view counts")
    parser.add_argument(
        "--models", nargs="+", choices=list(MODELS), default=["EPIO", "DeFiNe + CCJ"], help="models to train"
    )
    parser.add_argument(
        "--mixed", action="store_true", help="one model per model and seed, trained on all --views counts"
    )
    add_seeded_run_arguments(parser, each="run")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    out = Path(args.out)
    budget = [] if args.preset else BUDGET
    t0 = time.perf_counter()
    results, keyed = (mixed_runs if args.mixed else per_count_runs)(args, out, budget)
    md = table(results, args.models, args.views, args.seeds)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(
        json.dumps(
            {
                "budget": budget,
                "mixed": args.mixed,
                "overrides": args.overrides,
                "seconds": time.perf_counter() - t0,
                "results": keyed,
            },
            indent=1,
        )
    )
    (out / "compare.md").write_text(md + "\n")
    print(md)
    print(f"total {time.perf_counter() - t0:.0f} s")
    if args.json:
        columns, rows = table_rows(results, args.models, args.views, args.seeds)
        how = "one model per model and seed trained on every count" if args.mixed else "one model per count"
        write_results(
            args.json,
            title=f"Novel-view depth abs_rel with {', '.join(map(str, args.views))} input views, {how}, "
            f"{' against '.join(args.models)} under one budget; mean ± half the range over training "
            f"seed{'s' if len(args.seeds) > 1 else ''} {', '.join(map(str, args.seeds))}",
            script=__file__,
            columns=columns,
            rows=[dict(zip(columns, row)) for row in rows],
            threads=threads_per_run(args.jobs, args.overrides),
        )


if __name__ == "__main__":
    main()

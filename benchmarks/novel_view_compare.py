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
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _runs import mean_spread, train_runs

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


def table(results: dict, models: list[str], views: list[int], seeds: list[int], key: str = "abs_rel") -> str:
    lines = ["| model | " + " | ".join(f"{n} views" for n in views) + " |", "|" + "---|" * (1 + len(views))]
    for frame, suffix in (("dataset", ""), ("random_se3", ", random SE(3) frames")):
        for name in models:
            cells = [mean_spread([results[(name, n, s)][frame][key] for s in seeds]) for n in views]
            lines.append(f"| {name}{suffix} | " + " | ".join(cells) + " |")
    ref = [results[(models[0], n, seeds[0])]["reference"][key] for n in views]
    lines.append("| constant depth (train median) | " + " | ".join(f"{r:.3f}" for r in ref) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/novel_view_compare")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 4], help="input-view counts")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds (train.seed)")
    parser.add_argument(
        "--models", nargs="+", choices=list(MODELS), default=["EPIO", "DeFiNe + CCJ"], help="models to train"
    )
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at once (processes)")
    parser.add_argument("--preset", default=None, help="task preset (smoke: check the script quickly)")
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides applied to every run (after the budget)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    budget = [] if args.preset else BUDGET
    runs = {}
    for n in args.views:
        for name in args.models:
            for seed in args.seeds:
                folder = out / f"{name.lower().replace(' + ', '_').replace(' ', '_')}_{n}views_seed{seed}"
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
    t0 = time.perf_counter()
    keyed = train_runs(
        ROOT / "tasks" / "novel_view_depth",
        {f"{k[0]}, {k[1]} views, seed {k[2]}": v for k, v in runs.items()},
        preset=args.preset,
        jobs=args.jobs,
    )
    results = dict(zip(runs, keyed.values()))
    md = table(results, args.models, args.views, args.seeds)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(
        json.dumps(
            {
                "budget": budget,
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


if __name__ == "__main__":
    main()

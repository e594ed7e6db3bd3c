"""The paper's "varying views" table on our synthetic split: abs_rel of novel-view depth with 2, 3 and 4
input views, for EPIO, DeFiNe and DeFiNe + CCJ, under one shared budget (same data, steps, batch).

The query camera is the same (the last view of each 5-view camera set) for every input count; data is
rendered once per process and shared by all runs. Prints a markdown table and writes it with all
metrics to ``OUT/compare.json`` / ``OUT/compare.md``.

    python benchmarks/novel_view_compare.py --out runs/novel_view            # the CPU budget (~10 min)
    python benchmarks/novel_view_compare.py --out runs/nv --views 2 train.steps=2000 train.max_minutes=0
    python benchmarks/novel_view_compare.py --out /tmp/nv --preset smoke     # check the script (seconds)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from equiperceiver.train.runner import run_task

ROOT = Path(__file__).resolve().parents[1]
MODELS = {
    "EPIO": ["model=epio", "task.jitter=false"],
    "DeFiNe": ["model=define", "task.jitter=false"],
    "DeFiNe + CCJ": ["model=define", "task.jitter=true"],
}
#: the shared CPU budget (overridable on the command line)
BUDGET = [
    "train.steps=150",
    "train.max_minutes=1.5",
    "train.batch_size=4",
    "train.checkpoint_every=0",
    "eval.random_frames=1",
    "eval.previews=1",
    "task.data.train_scenes=24",
    "task.data.train_sets_per_scene=2",
    "task.data.eval_scenes=6",
    "task.data.eval_sets_per_scene=2",
]


def table(results: dict, views: list[int], key: str = "abs_rel") -> str:
    lines = ["| model | " + " | ".join(f"{n} views" for n in views) + " |", "|" + "---|" * (1 + len(views))]
    for name in MODELS:
        lines.append(
            f"| {name} | " + " | ".join(f"{results[(name, n)]['dataset'][key]:.3f}" for n in views) + " |"
        )
    lines.append(
        "| EPIO, random SE(3) frames | "
        + " | ".join(f"{results[('EPIO', n)]['random_se3'][key]:.3f}" for n in views)
        + " |"
    )
    lines.append(
        "| DeFiNe, random SE(3) frames | "
        + " | ".join(f"{results[('DeFiNe', n)]['random_se3'][key]:.3f}" for n in views)
        + " |"
    )
    ref = results[("EPIO", views[0])]["reference"][key]
    lines.append("| constant depth (train median) | " + " | ".join(f"{ref:.3f}" for _ in views) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/novel_view_compare")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 4], help="input-view counts")
    parser.add_argument("--preset", default=None, help="task preset (smoke: check the script quickly)")
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides applied to every run (after the budget)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    budget = [] if args.preset else BUDGET
    results, steps, t0 = {}, {}, time.perf_counter()
    for n in args.views:
        for name, extra in MODELS.items():
            folder = out / f"{name.lower().replace(' + ', '_').replace(' ', '_')}_{n}views"
            overrides = [*budget, *args.overrides, *extra, f"task.num_inputs={n}"]
            if args.preset == "smoke":
                overrides.append(f"task.data.num_extra_views={max(1, n - 1)}")
            run = run_task(
                ROOT / "tasks" / "novel_view_depth",
                preset=args.preset,
                overrides=overrides,
                out_dir=folder,
                progress=False,
            )
            results[(name, n)] = json.loads((run / "metrics.json").read_text())
            steps[f"{name}, {n} views"] = results[(name, n)]["steps"]
            print(
                f"{name}, {n} views: abs_rel {results[(name, n)]['dataset']['abs_rel']:.3f} after "
                f"{steps[f'{name}, {n} views']} steps ({time.perf_counter() - t0:.0f} s so far)",
                flush=True,
            )
    md = table(results, args.views)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(
        json.dumps(
            {
                "budget": budget,
                "overrides": args.overrides,
                "steps": steps,
                "seconds": time.perf_counter() - t0,
                "results": {f"{k[0]}, {k[1]} views": v for k, v in results.items()},
            },
            indent=1,
        )
    )
    (out / "compare.md").write_text(md + "\n")
    print(md)
    print(f"total {time.perf_counter() - t0:.0f} s; steps per run: {steps}")


if __name__ == "__main__":
    main()

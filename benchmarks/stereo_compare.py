"""The paper's Table 3 comparison on our synthetic split: EPIO vs DeFiNe vs DeFiNe + CCJ, same budget.

Each model is trained with ``equiperceiver run tasks/stereo_depth`` (same data, steps, batch and
optimiser) and evaluated in the dataset's frame and in random SE(3) world frames. Prints a markdown
table and writes it with all metrics to ``OUT/compare.json`` / ``OUT/compare.md``.

    python benchmarks/stereo_compare.py --out runs/compare                  # default budget
    python benchmarks/stereo_compare.py --out runs/compare train.steps=600 train.max_minutes=0
    python benchmarks/stereo_compare.py --out /tmp/compare --preset smoke --jobs 3  # check the script

A run folder that already holds ``metrics.json`` is read, not retrained.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from _runs import train_runs

ROOT = Path(__file__).resolve().parents[1]
MODELS = {
    "EPIO (no jitter)": ["model.preset=epio_stereo", "task.jitter=false"],
    "DeFiNe (no jitter)": ["model.preset=define_stereo", "task.jitter=false"],
    "DeFiNe + CCJ": ["model.preset=define_stereo", "task.jitter=true"],
}
COLUMNS = [("abs_rel", "Abs.Rel."), ("rmse", "RMSE"), ("a1", "δ<1.25")]


def table(results: dict) -> str:
    head = (
        "| model | "
        + " | ".join(f"{c} (dataset)" for _, c in COLUMNS)
        + " | "
        + " | ".join(f"{c} (random SE(3))" for _, c in COLUMNS)
        + " |"
    )
    lines = [head, "|" + "---|" * (1 + 2 * len(COLUMNS))]
    for name, m in results.items():
        cells = [f"{m['dataset'][k]:.3f}" for k, _ in COLUMNS] + [
            f"{m['random_se3'][k]:.3f}" for k, _ in COLUMNS
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    ref = next(iter(results.values()))["reference"]
    lines.append(
        "| constant depth (train median) | "
        + " | ".join(f"{ref[k]:.3f}" for k, _ in COLUMNS)
        + " | "
        + " | ".join("—" for _ in COLUMNS)
        + " |"
    )
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/compare")
    parser.add_argument(
        "--preset", default=None, help="task preset (e.g. smoke, to check the script quickly)"
    )
    parser.add_argument("--jobs", type=int, default=1, help="models trained at once (processes)")
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides applied to every model (the shared budget)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    runs = {
        name: (
            out / (name.split(" ")[0].lower() + ("_ccj" if "CCJ" in name else "")),
            [*args.overrides, *extra],
        )
        for name, extra in MODELS.items()
    }
    results = train_runs(ROOT / "tasks" / "stereo_depth", runs, preset=args.preset, jobs=args.jobs)
    md = table(results)
    budget = {k: results[next(iter(results))][k] for k in ("steps",)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(
        json.dumps({"budget": budget, "overrides": args.overrides, "results": results}, indent=1)
    )
    (out / "compare.md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()

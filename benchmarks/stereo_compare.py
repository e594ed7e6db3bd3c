"""The paper's Table 3 comparison on our synthetic split: EPIO vs DeFiNe vs DeFiNe + CCJ, same budget.

Each model is trained with ``equiperceiver run tasks/stereo_depth`` (same data, steps, batch and
optimiser) and evaluated in the dataset's frame and in random SE(3) world frames. Prints a markdown
table and writes it with all metrics to ``OUT/compare.json`` / ``OUT/compare.md``.

    python benchmarks/stereo_compare.py --out runs/compare                  # default budget
    python benchmarks/stereo_compare.py --out runs/compare train.steps=600 train.max_minutes=0
    python benchmarks/stereo_compare.py --out /tmp/compare --preset smoke --jobs 3  # check the script

A run folder that already holds ``metrics.json`` is read, not retrained. ``--json PATH`` also writes the table
for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from _runs import add_json_argument, markdown_table, threads_per_run, train_runs, write_results

ROOT = Path(__file__).resolve().parents[1]
MODELS = {
    "EPIO (no jitter)": ["model.preset=epio_stereo", "task.jitter=false"],
    "DeFiNe (no jitter)": ["model.preset=define_stereo", "task.jitter=false"],
    "DeFiNe + CCJ": ["model.preset=define_stereo", "task.jitter=true"],
}
COLUMNS = [("abs_rel", "Abs.Rel."), ("rmse", "RMSE"), ("a1", "δ<1.25")]


def table_rows(results: dict) -> tuple[list[str], list[list[str]]]:
    """The table's column names and rows (cells as text)."""
    columns = ["model", *(f"{c} (dataset)" for _, c in COLUMNS), *(f"{c} (random SE(3))" for _, c in COLUMNS)]
    rows = [
        [
            name,
            *(f"{m['dataset'][k]:.3f}" for k, _ in COLUMNS),
            *(f"{m['random_se3'][k]:.3f}" for k, _ in COLUMNS),
        ]
        for name, m in results.items()
    ]
    ref = next(iter(results.values()))["reference"]
    rows.append(
        ["constant depth (train median)", *(f"{ref[k]:.3f}" for k, _ in COLUMNS), *("—" for _ in COLUMNS)]
    )
    return columns, rows


def table(results: dict) -> str:
    return markdown_table(*table_rows(results))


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
    add_json_argument(parser)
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
    if args.json:
        columns, rows = table_rows(results)
        write_results(
            args.json,
            title=f"The paper's Table 3 on the stereo task: {', '.join(results)} under one budget "
            f"({budget['steps']} steps), in the dataset's frame and in random SE(3) world frames",
            script=__file__,
            columns=columns,
            rows=[dict(zip(columns, row)) for row in rows],
            threads=threads_per_run(args.jobs, args.overrides),
        )


if __name__ == "__main__":
    main()

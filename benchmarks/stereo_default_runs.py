"""The default stereo run (``equiperceiver run tasks/stereo_depth``: its data, batch, step limit and
training-time limit) with each of several model presets, one after the other on the same machine, each
evaluated on the same held-out pairs in the dataset's frame and in random SE(3) world frames. Training
stops at the time limit, so a slower model gets fewer steps: the table says how many each reached.

    python benchmarks/stereo_default_runs.py --out runs/default_runs              # epio_small vs s2grid
    python benchmarks/stereo_default_runs.py --out /tmp/dr --preset smoke        # check the script (seconds)

A model whose run folder already holds ``metrics.json`` is read, not retrained.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _runs import add_json_argument, markdown_table, threads_per_run, train_runs, write_results

ROOT = Path(__file__).resolve().parents[1]
MODELS = ["epio_small", "epio_small_s2grid"]
HEADER = [
    "model preset",
    "steps",
    "train (min)",
    "abs_rel",
    "rmse",
    "δ<1.25",
    "abs_rel median-scaled",
    "abs_rel (random SE(3))",
]


def table_rows(results: dict[str, dict]) -> list[list]:
    """One row per preset, then the constant predictor (cells as :data:`HEADER`, None for none)."""

    def scores(m: dict) -> list:
        return [round(m[k], 3) for k in ("abs_rel", "rmse", "a1", "abs_rel_median_scaled")]

    rows = [
        [preset, m["steps"], round(m["train_seconds"] / 60, 1), *scores(m["dataset"])]
        + [round(m["random_se3"]["abs_rel"], 3) if m.get("random_se3") else None]
        for preset, m in results.items()
    ]
    ref = next(iter(results.values()))["reference"]
    return [*rows, ["constant depth (train median)", None, None, *scores(ref), None]]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/default_runs")
    parser.add_argument("--models", nargs="+", default=MODELS, help="model presets (configs/model/)")
    parser.add_argument("--preset", help="a run preset for all (e.g. smoke)")
    parser.add_argument("overrides", nargs="*", help="key=value for every run")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    out = Path(args.out)
    runs = {name: (out / name, [*args.overrides, f"model.preset={name}"]) for name in args.models}
    results = train_runs(ROOT / "tasks" / "stereo_depth", runs, preset=args.preset)
    rows = table_rows(results)
    md = markdown_table(HEADER, rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "default_runs.md").write_text(md + "\n")
    print(md)
    if args.json:
        write_results(
            args.json,
            title="The default stereo run (equiperceiver run tasks/stereo_depth: 900 photo-like pairs at "
            "96x128, batch 4, at most 1200 steps within its training-time limit) with each model preset, "
            "one after the other, evaluated on the same held-out images",
            script=__file__,
            columns=HEADER,
            rows=[dict(zip(HEADER, row)) for row in rows],
            threads=threads_per_run(1, args.overrides),
            note="Training stops at the time limit, so the steps reached follow each model's speed on "
            "this machine.",
        )


if __name__ == "__main__":
    main()

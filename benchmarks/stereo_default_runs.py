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

from _runs import add_json_argument, threads_per_run, train_runs, write_results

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


def table_rows(results: dict[str, dict]) -> list[dict]:
    """One row per preset, then the constant predictor (cells as :data:`HEADER`, None for none)."""
    rows = []
    for preset, m in results.items():
        d = m["dataset"]
        rows.append(
            dict(
                zip(
                    HEADER,
                    [
                        preset,
                        m["steps"],
                        round(m["train_seconds"] / 60, 1),
                        round(d["abs_rel"], 3),
                        round(d["rmse"], 3),
                        round(d["a1"], 3),
                        round(d["abs_rel_median_scaled"], 3),
                        round(m["random_se3"]["abs_rel"], 3) if m.get("random_se3") else None,
                    ],
                )
            )
        )
    ref = next(iter(results.values()))["reference"]
    rows.append(
        dict(
            zip(
                HEADER,
                [
                    "constant depth (train median)",
                    None,
                    None,
                    round(ref["abs_rel"], 3),
                    round(ref["rmse"], 3),
                    round(ref["a1"], 3),
                    round(ref["abs_rel_median_scaled"], 3),
                    None,
                ],
            )
        )
    )
    return rows


def table(rows: list[dict]) -> str:
    cell = lambda v: "—" if v is None else str(v)  # noqa: E731
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    return "\n".join(lines + ["| " + " | ".join(cell(r[h]) for h in HEADER) + " |" for r in rows])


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
    md = table(rows)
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
            rows=rows,
            threads=threads_per_run(1, args.overrides),
            note="Training stops at the time limit, so the steps reached follow each model's speed on "
            "this machine.",
        )


if __name__ == "__main__":
    main()

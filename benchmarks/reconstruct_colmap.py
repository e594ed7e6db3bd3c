"""`equiperceiver reconstruct` on a real COLMAP scene without ground-truth depth: per view, how well the depth
it fuses orders the sparse points (rank correlation, before the fine alignment), whether the refined depth
was kept, the depths kept by the consistency filter, the fused points and the time; for its defaults and
with one option changed.

    python benchmarks/reconstruct_colmap.py SCENE [--out DIR] [--json PATH] [-- extra reconstruct flags]

SCENE holds ``sparse/0`` (or ``sparse``) and ``images``. The same sparse points choose, per view, between
the refined and the model's depth, so the rank correlation of the defaults' row is not an independent check;
the refined depth's own correlation is its own column.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _runs import add_json_argument, markdown_table, write_results

RUNS = {
    "defaults": [],
    "--no-refine": ["--no-refine"],
    "--align global": ["--align", "global"],
    "--refine-partners 1": ["--refine-partners", "1"],
    "--refine-window 5": ["--refine-window", "5"],
}
COLUMNS = [
    "run",
    "rank correlation per view",
    "refined depth's rank correlation",
    "views refined",
    "depths kept",
    "fused points",
    "total (s)",
    "s/view",
]


def run(scene: Path, out: Path, flags: list[str]) -> dict:
    from equiperceiver.scenes.inputs import find_model_dir

    model = find_model_dir(scene)
    if model is None:
        raise SystemExit(f"{scene}: expected a COLMAP model in it, in sparse/0 or in sparse")
    command = [
        sys.executable, "-m", "equiperceiver.cli", "reconstruct", str(model),
        "--images", str(scene / "images"), "--out", str(out), "--overwrite", "--quiet", *flags,
    ]  # fmt: skip
    subprocess.run(command, check=True)
    return json.loads((out / "report.json").read_text())


def row(label: str, report: dict) -> dict:
    views = report["sparse_agreement"]["views"]
    choice = report["depth"].get("refined_views") or {}
    rank = lambda x: "—" if x is None else f"{x:.3f}"  # noqa: E731
    refined = sum(c["refined"] for c in choice.values())
    return {
        "run": label,
        "rank correlation per view": " / ".join(rank(v["spearman"]) for v in views.values()),
        "refined depth's rank correlation": " / ".join(rank(c["spearman_refined"]) for c in choice.values())
        or None,
        "views refined": f"{refined} of {len(choice)}" if choice else "off",
        "depths kept": f"{100 * report['filter']['kept_fraction']:.1f}%",
        "fused points": report["points"]["fused"],
        "total (s)": round(report["timings"]["total"], 1),
        "s/view": round(report["timings"]["per_view"], 2),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scene", type=Path, help="folder with sparse/0 (or sparse) and images")
    parser.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    parser.add_argument("--title", default=None, help="the results table's title")
    add_json_argument(parser)
    parser.add_argument("extra", nargs="*", help="flags passed to every run (after --)")
    args = parser.parse_args(argv)
    work = args.out or Path(tempfile.mkdtemp(prefix="reconstruct_colmap_"))
    rows = []
    for label, flags in RUNS.items():
        folder = work / label.strip("-").replace(" ", "_")
        rows.append(row(label, run(args.scene, folder, flags + args.extra)))
        print(f"{label}: {rows[-1]['rank correlation per view']}", file=sys.stderr)
    print(markdown_table(COLUMNS, [[r[c] for c in COLUMNS] for r in rows]))
    if args.json:
        write_results(
            args.json,
            title=args.title or f"equiperceiver reconstruct of {args.scene.name} with the shipped EPIO",
            script="benchmarks/reconstruct_colmap.py",
            command=" ".join(["python benchmarks/reconstruct_colmap.py SCENE", *args.extra]),
            columns=COLUMNS,
            rows=rows,
            threads="reconstruct's default (all cores)",
            note="The rank correlations are of the depth each run fuses, before the fine alignment, with the "
            "sparse points that also choose between the refined and the model's depth, and the first row's "
            "time also holds the process's one-time imports and model loading (the --align global row does "
            "the same work without them).",
        )


if __name__ == "__main__":
    main()

"""``equiperceiver bench NAME``: run one of the benchmark scripts under ``benchmarks/``."""

from __future__ import annotations

import argparse
import runpy

BENCHMARKS = {
    "layers": "bench_layers.py",
    "model": "bench_model.py",
    "stereo": "stereo_compare.py",
    "synth": "bench_synth.py",
}


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "bench", help="run a benchmark (prints ratios against a baseline in the same process)"
    )
    parser.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark script")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from equiperceiver.resources import BENCHMARKS_DIR

    script = BENCHMARKS_DIR / BENCHMARKS[args.name]
    if not script.is_file():
        raise SystemExit(
            f"benchmark script {script} not found (a source checkout has them in benchmarks/, an installed "
            "package in equiperceiver/_bundled/benchmarks/)"
        )
    import sys

    sys.argv = [str(script), *args.args]
    runpy.run_path(str(script), run_name="__main__")
    return 0

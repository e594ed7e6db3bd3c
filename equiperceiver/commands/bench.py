"""``equiperceiver bench NAME``: run one of the benchmark scripts under ``benchmarks/``."""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import runpy
import sys
import tempfile

from equiperceiver.commands.common import add_common_arguments, print_json

BENCHMARKS = {
    "layers": "bench_layers.py",
    "model": "bench_model.py",
    "sphere_grid": "sphere_grid_equivariance.py",
    "stereo": "stereo_compare.py",
    "synth": "bench_synth.py",
}


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "bench", help="run a benchmark (prints ratios against a baseline in the same process)"
    )
    parser.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark script")
    add_common_arguments(
        parser,
        json="the benchmark, its script and arguments, and the lines it printed (give --json before NAME: "
        "what follows NAME goes to the script)",
    )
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
    sys.argv = [str(script), *args.args]
    sys.path.insert(0, str(script.parent))  # as `python benchmarks/X.py`: the scripts' shared modules (_runs)
    if not args.json:
        runpy.run_path(str(script), run_name="__main__")
        return 0
    with captured_stdout() as lines:
        runpy.run_path(str(script), run_name="__main__")
    print_json({"benchmark": args.name, "script": script, "args": args.args, "output": lines})
    return 0


@contextlib.contextmanager
def captured_stdout():
    """Collect what is printed to stdout inside the block (Python's ``sys.stdout`` and file descriptor 1,
    so child processes too) into the yielded list of lines, filled when the block ends."""
    lines: list[str] = []
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as fd_file, io.StringIO() as text:
        os.dup2(fd_file.fileno(), 1)
        try:
            with contextlib.redirect_stdout(text):
                yield lines
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            fd_file.seek(0)
            lines += text.getvalue().splitlines() + fd_file.read().decode(errors="replace").splitlines()

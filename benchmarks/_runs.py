"""Shared by the comparison benchmarks: train a list of runs of one task, in parallel processes if asked,
and read back runs that are already done (a run folder holding ``metrics.json`` is not retrained, so an
interrupted benchmark continues where it stopped); the ``--out``/``--model`` arguments of the scripts that
measure stereo checkpoints and their held-out photo-like pairs; and timing two implementations of one step
alternately."""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def add_seeded_run_arguments(parser, *, each: str) -> None:
    """``--seeds``, ``--jobs``, ``--preset`` and the trailing ``key=value`` overrides (applied to ``each``
    run, after the budget) of the scripts that train runs over several seeds."""
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds (train.seed)")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at once (processes)")
    parser.add_argument("--preset", default=None, help="task preset (smoke: check the script quickly)")
    parser.add_argument(
        "overrides", nargs="*", help=f"key=value overrides applied to every {each} (after the budget)"
    )


def threads_per_run(jobs: int, overrides: list[str]) -> int | str:
    """The intra-op threads of each run :func:`train_runs` trains (for a results file): ``train.threads`` of
    the overrides, else cores / jobs for ``jobs > 1``, else the run's own choice from the load."""
    for item in reversed(overrides):
        key, _, value = item.partition("=")
        if key == "train.threads" and value.isdigit() and int(value) > 0:
            return int(value)
    if jobs > 1:
        return max(1, multiprocessing.cpu_count() // jobs)
    return "chosen by each run from the load (train.threads 0)"


def best_of(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls of ``fn``, in seconds."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def alternately(first, second, repeats: int, rounds: int = 2) -> tuple[float, float]:
    """:func:`best_of` ``first`` and ``second``, timed in turns for ``rounds`` rounds (noise hits both
    alike): their fastest times in seconds."""
    times = [[], []]
    for _ in range(rounds):
        times[0].append(best_of(first, repeats))
        times[1].append(best_of(second, repeats))
    return min(times[0]), min(times[1])


def speed_columns(reference_s: float, fused_s: float) -> dict:
    """The fused-op benchmarks' timing columns: both times in ms and the speed-up of the fused op."""
    return {
        "PyTorch (ms)": round(reference_s * 1e3, 1),
        "fused (ms)": round(fused_s * 1e3, 1),
        "speed-up": f"{reference_s / fused_s:.1f}x",
    }


def fused_op_arguments(description: str, repeats: int, argv=None):
    """The arguments of the scripts that time a fused op against its PyTorch reference (``--repeats``,
    ``--json``), after checking the fused kernels build here."""
    from equiperceiver.nn import kernels

    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=repeats)
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if kernels.load() is None:
        raise SystemExit("the fused kernels are not available here (no compiler, or switched off)")
    return args


def add_json_argument(parser) -> None:
    parser.add_argument(
        "--json", metavar="PATH", help="also write the table here (the schema of benchmarks/report.py)"
    )


def write_results(path, **fields) -> None:
    """``report.write_results`` (benchmarks/report.py, beside this module)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from report import write_results as write

    write(path, **fields)


def markdown_table(columns: list[str], rows: list[list]) -> str:
    """A markdown table: the header, then one line per row (a None cell is shown as a dash)."""
    cell = lambda v: "—" if v is None else str(v)  # noqa: E731
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(map(cell, row)) + " |" for row in rows])


def mean_spread(values: list[float]) -> str:
    """A table cell: the mean, and with several values (seeds) ``± half their range``."""
    mean = statistics.fmean(values)
    return f"{mean:.3f}" if len(values) == 1 else f"{mean:.3f} ± {(max(values) - min(values)) / 2:.3f}"


def _train(task_dir: str, folder: str, preset: str | None, overrides: list[str]) -> dict:
    from equiperceiver.train.runner import run_task

    run = run_task(
        task_dir, preset=preset, overrides=overrides, out_dir=folder, overwrite=True, progress=False
    )
    return json.loads((run / "metrics.json").read_text())


def train_runs(
    task_dir: Path, runs: dict[str, tuple[Path, list[str]]], *, preset: str | None = None, jobs: int = 1
) -> dict[str, dict]:
    """``runs``: key -> (run folder, overrides). Returns key -> metrics, in the order of ``runs``.

    ``jobs > 1`` trains that many runs at once, each in its own process with ``train.threads`` =
    cores / jobs unless the overrides set it (each process renders its own copy of the data)."""
    results, todo = {}, {}
    for key, (folder, overrides) in runs.items():
        done = Path(folder) / "metrics.json"
        if done.is_file():
            results[key] = json.loads(done.read_text())
            print(f"{key}: read {done}", flush=True)
        else:
            todo[key] = (folder, overrides)
    t0 = time.perf_counter()

    def report(key: str, metrics: dict) -> None:
        first = next(iter(metrics["dataset"]))
        print(
            f"{key}: {first} {metrics['dataset'][first]:.3f} after {metrics['steps']} steps "
            f"({time.perf_counter() - t0:.0f} s so far)",
            flush=True,
        )

    if jobs <= 1:
        for key, (folder, overrides) in todo.items():
            results[key] = _train(str(task_dir), str(folder), preset, overrides)
            report(key, results[key])
    else:
        threads = max(1, multiprocessing.cpu_count() // jobs)
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            futures = {
                key: pool.submit(
                    _train,
                    str(task_dir),
                    str(folder),
                    preset,
                    [f"train.threads={threads}", *overrides],
                )
                for key, (folder, overrides) in todo.items()
            }
            for key, future in futures.items():
                results[key] = future.result()
                report(key, results[key])
    return {key: results[key] for key in runs}


SHIPPED_STEREO = {"EPIO": "pretrained:stereo-epio", "DeFiNe + CCJ": "pretrained:stereo-define-ccj"}


def photo_like_pairs(count: int, seed: int, size: tuple[int, int]) -> list:
    """``count`` generated photo-like pairs (one camera set per scene) of ``seed`` rendered at ``size``, as
    :class:`~equiperceiver.containers.Views`."""
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config

    data = SyntheticDataset(
        config=photo_synth_config(height=size[0], width=size[1]), num_scenes=count, seed=seed
    )
    return [data[i] for i in range(count)]


def add_checkpoint_arguments(parser) -> None:
    """``--out`` and repeatable ``--model NAME=PATH`` (default: the two shipped stereo models)."""
    parser.add_argument("--out", required=True)
    parser.add_argument(
        "--model", action="append", metavar="NAME=PATH", help="checkpoints (default: the shipped two)"
    )


def chosen_checkpoints(args) -> dict[str, str]:
    """``{name: path}`` of ``--model`` (or the shipped stereo models)."""
    return dict(m.split("=", 1) for m in args.model) if args.model else dict(SHIPPED_STEREO)

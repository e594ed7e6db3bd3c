"""``equiperceiver run NAME_OR_PATH``: train and evaluate a task, writing a run folder."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments, add_device_argument, device_from_args


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("run", help="train and evaluate a task (folder path or registered name)")
    parser.add_argument(
        "task",
        help="registered task name (stereo_depth) or task folder written as a path (tasks/stereo_depth, "
        "./my_task); a bare name never imports a folder of that name here",
    )
    parser.add_argument(
        "overrides", nargs="*", help="key=value config overrides, e.g. model=define train.steps=100"
    )
    parser.add_argument("--config", help="YAML file merged over the task's default config")
    parser.add_argument("--preset", help="a preset of the task's config (e.g. smoke: runs in seconds)")
    parser.add_argument("--out", help="run folder (default runs/<task>-<model>-<time>)")
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    add_device_argument(parser, default=None, what="training and evaluation")
    add_common_arguments(
        parser, quiet="no progress bars and no summary", overwrite="replace the run already in --out"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Exit 0, or 130 when Ctrl-C stopped training (the checkpoint is saved and the run evaluated first)."""
    import json

    from equiperceiver.train.runner import run_task

    device = device_from_args(args)
    overrides = list(args.overrides) + ([f"train.device={device}"] if device is not None else [])
    out = run_task(
        args.task,
        preset=args.preset,
        config_file=args.config,
        overrides=overrides,
        out_dir=args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(f"run folder: {out}")
    metrics = out / "metrics.json"
    if metrics.is_file() and json.loads(metrics.read_text()).get("interrupted"):
        print(
            "equiperceiver run: interrupted (checkpoint saved; continue with --resume)",
            file=__import__("sys").stderr,
        )
        return 130
    return 0

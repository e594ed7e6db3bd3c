"""``equiperceiver eval [RUN_OR_CHECKPOINT] --data SOURCE``: re-evaluate a saved checkpoint, maybe on other
data."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import (
    add_common_arguments,
    add_device_argument,
    add_task_argument,
    device_from_args,
    print_json,
    say,
)


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "eval", help="re-evaluate a checkpoint (run folder, checkpoint folder or pretrained:NAME)"
    )
    parser.add_argument(
        "checkpoint",
        nargs="?",
        default=None,
        help="run folder, its checkpoint/ folder or pretrained:NAME (default: the shipped "
        "pretrained:stereo-epio, which needs --data)",
    )
    parser.add_argument(
        "--data", help="data source for the task (e.g. synthetic, or a folder the task's loaders read)"
    )
    parser.add_argument(
        "--out",
        help="where to write metrics.json and previews (default RUN/eval; for pretrained:NAME, eval/NAME "
        "in the working folder)",
    )
    parser.add_argument(
        "overrides", nargs="*", help="key=value overrides of the saved run config (e.g. eval.random_frames=5)"
    )
    add_task_argument(parser)
    add_device_argument(parser)
    add_common_arguments(
        parser,
        quiet=True,
        overwrite="replace an earlier evaluation in the output folder (its metrics.json; without it, that is "
        "refused before any evaluation)",
        json="the metrics written to metrics.json",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from equiperceiver.config import ConfigError
    from equiperceiver.errors import DataError
    from equiperceiver.pretrained import DEFAULT_STEREO, is_pretrained
    from equiperceiver.scenes.agreement import agreement_line
    from equiperceiver.train.runner import evaluate_trained
    from equiperceiver.train.trained import load_trained

    device = device_from_args(args)
    checkpoint, overrides = args.checkpoint, list(args.overrides)
    if checkpoint is not None and "=" in checkpoint and not Path(checkpoint).exists():
        checkpoint, overrides = None, [checkpoint, *overrides]  # `eval key=value ...` without a run folder
    implicit = checkpoint is None
    if implicit:
        if not args.data:
            raise ConfigError(
                f"without a run folder the shipped {DEFAULT_STEREO} is evaluated, which needs --data SOURCE"
            )
        checkpoint = DEFAULT_STEREO
    if args.out is None and is_pretrained(checkpoint):  # not beside the checkpoint: it is part of the install
        args.out = str(Path("eval") / checkpoint.partition(":")[2])
    if implicit:
        say(
            args, f"no checkpoint given: evaluating the shipped model {DEFAULT_STEREO} (output in {args.out})"
        )
    trained = load_trained(checkpoint, task=args.task, overrides=overrides)
    out = Path(args.out) if args.out is not None else trained.path.parent / "eval"  # where metrics.json goes
    if (out / "metrics.json").exists() and not args.overwrite:
        raise DataError(out, "already holds an evaluation (metrics.json); pass --overwrite to replace it")
    metrics = evaluate_trained(
        trained, source=args.data, out_dir=args.out, progress=not args.quiet, device=device
    )
    if args.json:
        for line in metrics.get("sparse_agreement", {}).get("warnings", []):
            print(line, file=sys.stderr)
        print_json(metrics)
        return 0
    keys = trained.task.summary_metrics or tuple(sorted(metrics.get("dataset", {}))[:6])
    for section in ("dataset", "random_se3", "reference"):
        row = metrics.get(section, {})
        print(f"{section:<11} " + "  ".join(f"{k} {row[k]:.4f}" for k in keys if k in row))
    if "sparse_agreement" in metrics:
        print(
            "agreement with the sparse points (model units x "
            f"{metrics['colmap_scale']['metres_per_unit']:.6g} -> metres, "
            f"{metrics['colmap_scale']['method']}):"
        )
        for name, a in metrics["sparse_agreement"]["views"].items():
            print(agreement_line(name, a))
        for line in metrics["sparse_agreement"]["warnings"]:
            print(line, file=sys.stderr)
    print(json.dumps({"images": metrics["num_images"], "checkpoint": metrics["checkpoint"]}))
    return 0

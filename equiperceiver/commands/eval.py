"""``equiperceiver eval RUN_OR_CHECKPOINT``: re-evaluate a saved checkpoint, optionally on other data."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("eval", help="re-evaluate a checkpoint (run folder or checkpoint folder)")
    parser.add_argument("checkpoint", help="run folder or its checkpoint/ folder")
    parser.add_argument("--data", help="data source for the task (e.g. synthetic, or a folder the task's loaders read)")
    parser.add_argument("--out", help="where to write metrics.json and previews (default RUN/eval)")
    parser.add_argument("overrides", nargs="*", help="key=value overrides of the saved run config (e.g. eval.random_frames=5)")
    parser.add_argument("--quiet", action="store_true")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import json

    from equiperceiver.train.run import evaluate_checkpoint

    metrics = evaluate_checkpoint(args.checkpoint, source=args.data, out_dir=args.out, overrides=args.overrides, progress=not args.quiet)
    keys = ("abs_rel", "rmse", "a1", "abs_rel_median_scaled")
    for section in ("dataset", "random_se3", "reference"):
        row = metrics.get(section, {})
        print(f"{section:<11} " + "  ".join(f"{k} {row[k]:.4f}" for k in keys if k in row))
    print(json.dumps({"images": metrics["num_images"], "checkpoint": metrics["checkpoint"]}))
    return 0

"""``equiperceiver tasks``: list the task plugins found (folders and entry points)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "tasks", help="list the task plugins found, with a one-line description each"
    )
    parser.add_argument(
        "--folder", action="append", help="also scan this folder of task folders (repeatable)"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from equiperceiver.tasks.registry import BUILTIN_TASKS_DIR, discover_tasks

    folders = [BUILTIN_TASKS_DIR] + [Path(f) for f in (args.folder or [])]
    found, errors = discover_tasks(folders)
    width = max([len(n) for n in found] + [4])
    for name, spec in sorted(found.items()):
        print(f"{name:<{width}}  {spec.description}  [{spec.source}]")
    for err in errors:
        print(f"ERROR {err}")
    return 1 if errors and not found else 0

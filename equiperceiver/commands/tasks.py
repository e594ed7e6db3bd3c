"""``equiperceiver tasks``: list the task plugins found (folders and entry points), then the checkpoints
shipped in this install (``pretrained:NAME``)."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments, print_json


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "tasks", help="list the task plugins found, with a one-line description each"
    )
    parser.add_argument(
        "--folder", action="append", help="also scan this folder of task folders (repeatable)"
    )
    add_common_arguments(
        parser,
        json="tasks (name: description, source), errors (plugin, cause) and shipped checkpoints "
        "(pretrained:NAME: description)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from equiperceiver.tasks.registry import BUILTIN_TASKS_DIR, discover_tasks

    folders = [BUILTIN_TASKS_DIR] + [Path(f) for f in (args.folder or [])]
    found, errors = discover_tasks(folders)
    if args.json:
        print_json(
            {
                "tasks": {
                    name: {"description": spec.description, "source": spec.source}
                    for name, spec in sorted(found.items())
                },
                "errors": [{"plugin": err.plugin, "cause": err.cause} for err in errors],
                "shipped": shipped_checkpoints(),
            }
        )
        return 1 if errors and not found else 0
    width = max([len(n) for n in found] + [4])
    for name, spec in sorted(found.items()):
        print(f"{name:<{width}}  {spec.description}  [{spec.source}]")
    for err in errors:
        print(f"ERROR {err}")
    shipped = shipped_checkpoints()
    if shipped:
        print("\nshipped checkpoints (use as RUN/--checkpoint):")
        width = max(len(n) for n in shipped)
        for name, description in shipped.items():
            print(f"  {name:<{width}}  {description}")
    return 1 if errors and not found else 0


def shipped_checkpoints() -> dict[str, str]:
    """``pretrained:NAME`` -> description, for the shipped checkpoints present in this install."""
    from equiperceiver.pretrained import PREFIX, SHIPPED, pretrained_folder

    present = {}
    for name, (_, description) in SHIPPED.items():
        try:
            pretrained_folder(name)
        except FileNotFoundError:
            continue
        present[PREFIX + name] = description
    return present

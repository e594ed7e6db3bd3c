"""The ``equiperceiver`` command line: a thin layer that parses arguments and calls library functions.

Each subcommand lives in ``equiperceiver/commands/<name>.py`` and exposes
``add_parser(subparsers) -> argparse.ArgumentParser`` whose parser sets ``func`` (called with the
parsed namespace, returns an exit code). Commands import their heavy dependencies lazily so that
``equiperceiver --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from equiperceiver import __version__

# Listed explicitly (no registration by import side effect); order = order in --help.
COMMAND_MODULES = [
    "equiperceiver.commands.tasks",
    "equiperceiver.commands.run",
    "equiperceiver.commands.eval",
    "equiperceiver.commands.info",
    "equiperceiver.commands.check_equivariance",
    "equiperceiver.commands.bench",
    "equiperceiver.commands.synth",
    "equiperceiver.commands.sfm",
    "equiperceiver.commands.reconstruct",
    "equiperceiver.commands.export",
]


def _user_errors() -> tuple[type, ...]:
    from equiperceiver.config import ConfigError
    from equiperceiver.data.errors import DataError
    from equiperceiver.plugins.registry import TaskLoadError

    return (ConfigError, DataError, TaskLoadError, FileNotFoundError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="equiperceiver",
        description="SE(3)-equivariant Perceiver IO for multi-view 3D learning.",
    )
    parser.add_argument("--version", action="version", version=f"equiperceiver {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # key=value overrides may come before or after options (argparse stops a '*' positional at an option)
    args, extra = parser.parse_known_args(argv)
    if extra:
        if not hasattr(args, "overrides") or any(e.startswith("-") or "=" not in e for e in extra):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.overrides = list(args.overrides or []) + extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except _user_errors() as err:
        # bad input from the user (config, data, plugin): one clear line, no traceback
        print(f"equiperceiver {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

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
    "equiperceiver.commands.predict",
    "equiperceiver.commands.reconstruct",
    "equiperceiver.commands.export",
    "equiperceiver.commands.visualize",
]


class CommandError(SystemExit):
    """A command failed on bad input: ``str()`` is the one-line message (already printed), ``code`` the exit
    status (2 usage/config, 1 data/runtime, 130 interrupted)."""

    def __init__(self, message: str, code: int):
        super().__init__(code)
        self.message = message

    def __str__(self) -> str:
        return self.message


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2) instead of the usage block."""

    def error(self, message: str):
        line = f"{self.prog}: error: {message} (see {self.prog} --help)"
        print(line, file=sys.stderr)
        raise CommandError(line, 2)


def exit_code(err: BaseException) -> int | None:
    """2 for usage/config errors, 1 for data/runtime errors, None for errors that are bugs (not the
    user's)."""
    from equiperceiver.config import ConfigError
    from equiperceiver.data.errors import DataError
    from equiperceiver.tasks.registry import TaskLoadError
    from equiperceiver.train.checkpoint import CheckpointError

    if isinstance(err, (ConfigError, TaskLoadError)):
        return 2
    if isinstance(err, (DataError, CheckpointError, OSError, FloatingPointError, ValueError)):
        return 1
    return None


def one_line(message: str, command: str) -> str:
    """``message`` on one line, without a repeated ``command:`` / ``equiperceiver command:`` prefix."""
    text = " ".join(str(message).split())
    for prefix in (f"equiperceiver {command}: error: ", f"equiperceiver {command}: ", f"{command}: "):
        while text.startswith(prefix):
            text = text[len(prefix) :]
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="equiperceiver",
        description="SE(3)-equivariant Perceiver IO for multi-view 3D learning.",
    )
    parser.add_argument("--version", action="version", version=f"equiperceiver {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).add_parser(subparsers)
    return parser


def _fail(command: str, message: str, code: int) -> CommandError:
    line = f"equiperceiver {command}: error: {one_line(message, command)}"
    print(line, file=sys.stderr)
    return CommandError(line, code)


def main(argv: list[str] | None = None) -> int:
    """Run a command; returns its exit status. A failing command prints one line to stderr and raises
    :class:`CommandError` (a ``SystemExit``: exit 2 usage/config, 1 data/runtime, 130 Ctrl-C). Set
    ``EQUIPERCEIVER_TRACEBACK=1`` to see the traceback of an unexpected error."""
    import os

    parser = build_parser()
    # key=value overrides may come before or after options (argparse stops a '*' positional at an option)
    args, extra = parser.parse_known_args(argv)
    if extra:
        if not hasattr(args, "overrides") or any(e.startswith("-") or "=" not in e for e in extra):
            if getattr(args, "command", None):
                raise _fail(
                    args.command,
                    f"unrecognized arguments: {' '.join(extra)} (expected key=value overrides "
                    f"or options; see equiperceiver {args.command} --help)",
                    2,
                )
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.overrides = list(args.overrides or []) + extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except CommandError:
        raise
    except SystemExit as err:  # a command's own SystemExit(message)
        if isinstance(err.code, int) or err.code is None:
            raise
        raise _fail(args.command, str(err.code), 1) from None
    except KeyboardInterrupt:
        raise _fail(args.command, "interrupted", 130) from None
    except Exception as err:  # noqa: BLE001 - every failure ends in one line
        code = exit_code(err)
        if os.environ.get("EQUIPERCEIVER_TRACEBACK"):
            raise
        if code is None:
            raise _fail(
                args.command,
                f"internal error: {type(err).__name__}: {err} "
                "(set EQUIPERCEIVER_TRACEBACK=1 to see the traceback)",
                1,
            ) from None
        raise _fail(args.command, str(err), code) from None


if __name__ == "__main__":
    sys.exit(main())

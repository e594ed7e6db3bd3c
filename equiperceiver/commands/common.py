"""Flags shared by several subcommands."""

from __future__ import annotations

import argparse


def add_device_argument(
    parser: argparse.ArgumentParser, *, default: str | None = "auto", what: str = ""
) -> None:
    """``--device auto|cpu|cuda`` (also ``cuda:N``, ``mps``); ``auto`` is CUDA when available, else the CPU.

    ``default=None`` leaves the choice to the config (``run``: ``train.device``). Check the value with
    :func:`device_from_args` before the work starts."""
    shown = "train.device of the config, auto unless set" if default is None else default
    parser.add_argument(
        "--device",
        default=default,
        metavar="auto|cpu|cuda",
        help=f"where {what or 'the model'} runs: auto (CUDA when available), cpu or cuda[:N] "
        f"(default: {shown})",
    )


def device_from_args(args: argparse.Namespace) -> str | None:
    """The ``--device`` value, checked: an unknown or unavailable device (``cuda`` on a CPU-only torch) is a
    one-line ConfigError (exit code 2). None when the flag was left to the config."""
    if getattr(args, "device", None) is None:
        return None
    from equiperceiver.train.runner import choose_device

    choose_device(args.device, key="--device")
    return args.device


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def resolutions_list(text: str) -> tuple[float, ...] | str:
    """argparse type of ``--resolutions``: ``auto`` or comma-separated positive numbers (``1,1.25,1.5``)."""
    return text if text == "auto" else resolution_factors(text)


def resolution_factors(text: str) -> tuple[float, ...]:
    """argparse type: comma-separated positive numbers (``1,1.25,1.5``)."""
    from equiperceiver.predict.resolutions import check_resolutions

    try:
        return check_resolutions(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated positive numbers such as 1,1.5, got {text!r}"
        ) from None


def add_resolutions_argument(parser: argparse.ArgumentParser) -> None:
    """``--resolutions``: the model resolutions (multiples of the training size) each pair is predicted at."""
    from equiperceiver.predict.resolutions import ENSEMBLE_RESOLUTIONS

    shipped = ",".join(f"{x:g}" for x in ENSEMBLE_RESOLUTIONS)
    parser.add_argument(
        "--resolutions",
        type=resolutions_list,
        default="auto",
        metavar="auto|F,F,...",
        help="predict each pair at the model's training size times each of these and keep the per-pixel "
        "median depth (default auto: the checkpoint's recommended ones, for pretrained:stereo-epio "
        f"{shipped}, else 1; 1 = one pass at the training size, ~8x faster than four)",
    )


def add_task_argument(parser: argparse.ArgumentParser) -> None:
    """``--task NAME|PATH``: the user's choice of the task for a checkpoint (never the checkpoint's); a bare
    name is a registered task, a folder is imported only when written as a path."""
    parser.add_argument(
        "--task",
        default=None,
        metavar="NAME|PATH",
        help="load the checkpoint's task from this registered task or task folder (trusted code you choose, "
        "written as a path: ./my_task) instead of its registered task name; a checkpoint never chooses code "
        "to import",
    )

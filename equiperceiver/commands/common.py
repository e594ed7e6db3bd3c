"""Flags shared by several subcommands.

The common flags (``--quiet``, ``--overwrite``, ``--json``, ``--device``) are spelled and mean the same in
every command that has them: :func:`add_common_arguments` and :func:`add_device_argument` put them in the
parser's one "common options" group (:func:`common_group`), so each ``--help`` lists them under that heading.
``predict`` and ``reconstruct`` share their posed-image options through :func:`add_posed_image_arguments`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: the heading of the common flags in every command's ``--help``
COMMON_TITLE = "common options"
#: ``--quiet``'s default help
NO_PROGRESS_BARS = "no progress bars"


def common_group(parser: argparse.ArgumentParser):
    """The parser's "common options" argument group, made on first use."""
    group = getattr(parser, "_equiperceiver_common", None)
    if group is None:
        group = parser.add_argument_group(COMMON_TITLE)
        parser._equiperceiver_common = group
    return group


def add_common_arguments(
    parser: argparse.ArgumentParser,
    *,
    quiet: bool | str = False,
    overwrite: str | None = None,
    json: str | None = None,
) -> None:
    """Add the common flags a command needs to its "common options" group; a flag left False/None is not
    added.

    * ``--quiet`` (``args.quiet``): ``quiet`` is its help (True: "no progress bars"); ``--no-progress`` is a
      hidden alias, so older scripts keep working;
    * ``--overwrite`` (``args.overwrite``): ``overwrite`` says what it replaces (without it, that is refused);
    * ``--json`` (``args.json``): ``json`` says what the one JSON object printed to stdout holds
      (:func:`print_json`); the command then prints nothing else to stdout.
    """
    group = common_group(parser)
    if quiet:
        group.add_argument("--quiet", action="store_true", help=NO_PROGRESS_BARS if quiet is True else quiet)
        group.add_argument("--no-progress", dest="quiet", action="store_true", help=argparse.SUPPRESS)
    if overwrite:
        group.add_argument("--overwrite", action="store_true", help=overwrite)
    if json:
        group.add_argument(
            "--json", action="store_true", help=f"print one JSON object to stdout (and nothing else): {json}"
        )


def print_json(obj) -> None:
    """``obj`` as one line of strict JSON on stdout: NaN and infinities become null, paths strings, numpy
    and torch values plain numbers and lists."""
    print(json.dumps(_plain(obj), allow_nan=False))


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy / torch scalars and arrays
        return _plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def say(args: argparse.Namespace, line: str) -> None:
    """Print a note ``line``: to stdout, or to stderr when ``--json`` keeps stdout for the JSON object."""
    print(line, file=sys.stderr if getattr(args, "json", False) else sys.stdout)


def add_device_argument(
    parser: argparse.ArgumentParser, *, default: str | None = "auto", what: str = ""
) -> None:
    """``--device auto|cpu|cuda`` (also ``cuda:N``, ``mps``) in the "common options" group; ``auto`` is CUDA
    when available, else the CPU.

    ``default=None`` leaves the choice to the config (``run``: ``train.device``). Check the value with
    :func:`device_from_args` before the work starts."""
    shown = "train.device of the config, auto unless set" if default is None else default
    common_group(parser).add_argument(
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
    from equiperceiver.devices import choose_device

    choose_device(args.device, key="--device")
    return args.device


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def odd_window(text: str) -> int:
    """argparse type of ``--refine-window``: an odd integer >= 3."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 3 or value % 2 == 0:
        raise argparse.ArgumentTypeError(f"expected an odd integer >= 3, got {text}")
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


def model_size(text: str) -> tuple[int, int]:
    """argparse type: ``H,W``, multiples of 8 of at least 32 (``192,256``)."""
    from equiperceiver.data.transforms import check_image_size

    try:
        return check_image_size(tuple(int(x) for x in text.split(",")))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected H,W (multiples of 8 of at least 32) such as 192,256, got {text!r}"
        ) from None


def add_resolutions_argument(parser: argparse.ArgumentParser) -> None:
    """``--resolutions``: the model resolutions (multiples of the model size) each pair is predicted at."""
    parser.add_argument(
        "--resolutions",
        type=resolutions_list,
        default="auto",
        metavar="auto|F,F,...",
        help="predict each pair at the model size times each of these and keep the per-pixel "
        "median depth (default auto: the checkpoint's recorded inference.resolutions, else 1; the shipped "
        "stereo models record 1, one pass at the model size)",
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


def add_posed_image_arguments(
    parser: argparse.ArgumentParser,
    *,
    scene_depth: float | None,
    summary: str,
    device_what: str = "",
    notes: dict[str, str] | None = None,
    refine: bool = True,
) -> None:
    """The options ``predict`` and ``reconstruct`` share (posed images in, depth out), defined once:
    ``--images``, ``--checkpoint``, ``--task``, ``--out``, ``--metric``, ``--scale``, ``--scene-depth``
    (default ``scene_depth``), ``--max-image-side``, ``--batch-size``, ``--resolutions``, ``--refine`` /
    ``--no-refine`` (default ``refine``), ``--refine-window`` and the common
    ``--device`` (``device_what`` runs), ``--overwrite``, ``--quiet`` and ``--json`` (``summary``: what it
    prints). ``notes``: per flag, command-specific text appended to its help."""
    from equiperceiver.scenes.normalise import DEFAULT_SCENE_DEPTH

    notes = notes or {}

    def helped(flag: str, text: str) -> str:
        return text + notes.get(flag, "")

    parser.add_argument(
        "--images",
        default=None,
        metavar="DIR",
        help=helped("--images", "the images the COLMAP model names (default: images/ beside the model)"),
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        metavar="RUN_OR_CKPT",
        help=helped(
            "--checkpoint",
            "trained stereo run or checkpoint folder, or pretrained:NAME (default: the shipped "
            "pretrained:stereo-epio)",
        ),
    )
    add_task_argument(parser)
    parser.add_argument("--out", required=True, metavar="OUT_DIR", help=helped("--out", "output folder"))
    parser.add_argument(
        "--metric",
        action="store_true",
        help=helped("--metric", "the COLMAP model's frame is metric: no scale normalisation"),
    )
    parser.add_argument(
        "--scale",
        type=float,
        default=None,
        metavar="METRES_PER_UNIT",
        help=helped(
            "--scale",
            "metres per unit of the poses' translations, if known: the model sees the poses times this "
            "(COLMAP: instead of --scene-depth)",
        ),
    )
    parser.add_argument(
        "--scene-depth",
        type=float,
        default=scene_depth,
        metavar="METRES",
        help=helped(
            "--scene-depth",
            "COLMAP: scale the poses so the median sparse-point depth is this before inference "
            f"(default {DEFAULT_SCENE_DEPTH:g}, the middle of the indoor training range)",
        ),
    )
    parser.add_argument(
        "--max-image-side",
        type=int,
        default=640,
        metavar="PX",
        help=helped("--max-image-side", "shrink images to this longer side (default 640; 0 = full size)"),
    )
    parser.add_argument(
        "--batch-size",
        type=positive_int,
        default=4,
        help=helped("--batch-size", "stereo pairs per forward pass (default 4)"),
    )
    add_resolutions_argument(parser)
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=refine,
        help=helped(
            "--refine",
            "refine each image's model depth at the images' resolution against all its partners: a plane "
            "sweep of ZNCC matching costs around it, aggregated semi-globally, the model's (rescaled) depth "
            f"where that is not reliable (default {'on' if refine else 'off'})",
        ),
    )
    parser.add_argument(
        "--refine-window",
        type=odd_window,
        default=None,
        metavar="N",
        help="the refinement's ZNCC window, N x N pixels, N odd >= 3 (default 11, for photos; a clean, "
        "noise-free pair matches a little better with 5)",
    )
    add_device_argument(parser, what=device_what)
    add_common_arguments(
        parser,
        quiet=True,
        overwrite="replace an earlier result in OUT_DIR (without it, a file the run would write that exists "
        "already is refused before any work)",
        json=summary,
    )

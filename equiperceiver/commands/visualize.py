"""``equiperceiver visualize latents|frame RUN_OR_PRETRAINED --out DIR``: pictures of a trained model on one
input pair of its task (default: the run's own evaluation data; for the shipped models a generated scene).

``latents``: chosen latent channels of each type as coloured spheres, beside the same after a random world
rotation (``latents.png``, ``latents.json``). ``frame``: the predicted canonical frame and the fused point
cloud with the world frame placed at each input camera in turn (``frame.png``, ``frame_camera<i>.ply`` and
``.glb``, ``frame.json``).
"""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments, add_task_argument


def index_list(text: str) -> list[int]:
    """argparse type: comma-separated integers >= 0 (``0,1``)."""
    try:
        values = [int(x) for x in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers >= 0 such as 0,1, got {text!r}")
    return values


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text}")
    return value


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "checkpoint",
        metavar="RUN_OR_PRETRAINED",
        help="run folder, its checkpoint/ folder or pretrained:NAME",
    )
    parser.add_argument(
        "--data",
        help="data source for the task (as eval --data; default: the run's evaluation data, generated scenes "
        "for the shipped models)",
    )
    parser.add_argument(
        "--index", type=non_negative_int, default=0, help="which input pair of the data (default 0)"
    )
    parser.add_argument("--out", required=True, help="folder for the pictures")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random world change (default 0)")
    parser.add_argument(
        "overrides",
        nargs="*",
        help="key=value overrides of the saved run config (e.g. task.data.eval_scenes=1: fewer scenes "
        "to render)",
    )
    add_task_argument(parser)
    add_common_arguments(
        parser,
        quiet=True,
        overwrite="replace the pictures and files of an earlier call in --out",
        json="what the .json file beside the pictures holds, and the files written",
    )


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "visualize", help="pictures of a trained model: its latents as spheres, its canonical frame"
    )
    views = parser.add_subparsers(dest="view", metavar="VIEW", required=True)
    latents = views.add_parser(
        "latents",
        help="latent channels of each type as coloured spheres, before and after a random world rotation",
    )
    _common(latents)
    latents.add_argument(
        "--channels",
        type=index_list,
        default=[0, 1],
        help="channel indices within each type (default 0,1)",
    )
    latents.add_argument(
        "--types", type=index_list, default=None, help="types l to draw (default: every l > 0 of the latents)"
    )
    latents.add_argument("--latent", type=non_negative_int, default=0, help="which latent (default 0)")
    latents.set_defaults(func=run_latents)
    frame = views.add_parser(
        "frame",
        help="canonical frame and fused point cloud with the world frame at each input camera in turn",
    )
    _common(frame)
    frame.add_argument(
        "--max-points", type=int, default=3000, help="cloud points per panel of the PNG (default 3000)"
    )
    frame.set_defaults(func=run_frame)
    return parser


def _load_model(args: argparse.Namespace, outputs: list[str]):
    """Check ``--out`` (writable; none of ``outputs``, file names or glob patterns, there unless
    ``--overwrite``) before anything loads, then load the trained model."""
    from pathlib import Path

    from equiperceiver.files import check_absent, check_writable_dir
    from equiperceiver.train.trained import load_trained

    out = check_writable_dir(args.out, "--out")
    if not args.overwrite and out.is_dir():
        check_absent(
            [p for pattern in outputs for p in sorted(Path(out).glob(pattern))],
            hint="pass --overwrite to replace it",
        )
    return load_trained(args.checkpoint, task=args.task, overrides=list(args.overrides))


def _load_views(args: argparse.Namespace, trained):
    """``(input views of the chosen sample, output folder)``."""
    from pathlib import Path

    from equiperceiver.visualize.inputs import load_sample

    views = load_sample(trained, data=args.data, index=args.index)["views"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return views, out


def _finish(args: argparse.Namespace, summary: dict, json_path, written: list, last_line: str) -> None:
    """Write ``summary`` to ``json_path``; print the files and ``last_line``, or with ``--json`` one JSON
    object (``summary`` and the files) and the notes to stderr."""
    from equiperceiver.commands.common import print_json, say
    from equiperceiver.files import write_json_atomic

    written = [*written, write_json_atomic(json_path, summary)]
    if args.json:
        print_json({**summary, "written": [str(p) for p in written]})
    else:
        for path in written:
            say(args, f"wrote {path}")
    say(args, last_line)


def describe_relation(error: float) -> str:
    """Words for :func:`~equiperceiver.visualize.latents.relation_error`."""
    if error < 1e-4:
        return "the spheres turn with the world, to float rounding"
    if error < 0.1:
        return "the spheres turn with the world approximately"
    return "no rotation relation"


def run_latents(args: argparse.Namespace) -> int:
    import torch

    from equiperceiver.config import ConfigError
    from equiperceiver.geometry.se3 import random_se3
    from equiperceiver.visualize.latents import (
        channel_picks,
        encode_pair,
        relation_error,
        render_latent_spheres,
        rotation_angle_deg,
        sphere_points,
    )

    trained = _load_model(args, ["latents.png", "latents.json"])
    irreps = trained.model.cfg.irreps
    try:
        rows = channel_picks(irreps, types=args.types, channels=args.channels)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if args.latent >= trained.model.cfg.num_latents:
        raise ConfigError(
            f"--latent: the model has {trained.model.cfg.num_latents} latents (0 to "
            f"{trained.model.cfg.num_latents - 1}), got {args.latent}"
        )
    views, out = _load_views(args, trained)
    g = random_se3(dtype=views.cam_from_world.dtype, generator=torch.Generator().manual_seed(args.seed))
    pair = encode_pair(trained.model, views, g)
    path = render_latent_spheres(pair, rows, out / "latents.png", latent=args.latent)
    error = relation_error(pair, [c for row in rows for _, c in row], sphere_points(40), latent=args.latent)
    summary = {
        "checkpoint": str(trained.path),
        "model": pair.kind,
        "irreps": str(irreps),
        "latent": args.latent,
        "types": [row[0][0] for row in rows],
        "channels": args.channels,
        "new_from_old": g.tolist(),
        "rotation_deg": rotation_angle_deg(pair.rotation),
        "relation_error": error,
    }
    _finish(
        args,
        summary,
        out / "latents.json",
        [path],
        f"max |S'(x) - S(R^T x)| / max |S| = {error:.1e} over the drawn channels "
        f"({describe_relation(error)})",
    )
    return 0


def run_frame(args: argparse.Namespace) -> int:
    from equiperceiver.config import ConfigError
    from equiperceiver.containers import RayQueries
    from equiperceiver.visualize.frame import (
        coincidence,
        frames_at_each_camera,
        render_frame_figure,
        write_frame_glb,
        write_frame_ply,
    )

    if args.max_points < 1:
        raise ConfigError(f"--max-points: expected >= 1, got {args.max_points}")
    trained = _load_model(args, ["frame.png", "frame.json", "frame_camera*.ply", "frame_camera*.glb"])
    if trained.task.queries is not RayQueries:
        raise ConfigError(
            f"RUN_OR_PRETRAINED: the frame picture needs a depth model (ray queries); {trained.path} was "
            f"trained on task {trained.spec.name}, which decodes {trained.task.queries.__name__}"
        )
    views, out = _load_views(args, trained)
    frames = frames_at_each_camera(trained.model, views, progress=not args.quiet)
    apart = coincidence(frames)
    kind = trained.model.cfg.kind
    frame_words = (
        f", the frames {apart['frame']:.1e}" if apart["frame"] is not None else " (no canonical frame)"
    )
    title = (
        f"{'EPIO' if kind == 'epio' else 'DeFiNe'}: the world frame at each input camera in turn\n"
        f"in the original frame the clouds are {apart['points']:.1e} apart{frame_words}"
    )
    written = [render_frame_figure(frames, out / "frame.png", max_points=args.max_points, title=title)]
    for view in frames:
        written.append(write_frame_ply(view, out / f"frame_camera{view.reference}.ply"))
        written.append(write_frame_glb(view, out / f"frame_camera{view.reference}.glb"))
    summary = {
        "checkpoint": str(trained.path),
        "model": kind,
        "references": [
            {
                "camera": v.reference,
                "new_from_old": v.new_from_old.tolist(),
                "frame": None if v.frame is None else v.frame.tolist(),
                "centre": v.centre.tolist(),
            }
            for v in frames
        ],
        "apart_in_original_frame": apart,
    }
    _finish(
        args,
        summary,
        out / "frame.json",
        written,
        f"in the original frame: points {apart['points']:.1e} apart, centres {apart['centre']:.1e}"
        + (f", frames {apart['frame']:.1e}" if apart["frame"] is not None else " (no canonical frame)"),
    )
    return 0

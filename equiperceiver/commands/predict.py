"""``equiperceiver predict``: per-view depth of posed images (a COLMAP model, or image files with
cameras.json)."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import (
    add_posed_image_arguments,
    device_from_args,
    positive_int,
    print_json,
    say,
)
from equiperceiver.predict.pairs import DEFAULT_PARTNERS

CAMERAS_HELP = (
    'cameras.json: {"views": [{"image": "a.jpg", "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], '
    '"world_from_cam": 4x4 (or "cam_from_world")}, ...]}; image paths relative to the file\'s folder, '
    "K of the full-size image (pixel centres at +0.5), OpenCV axes, translations in metres unless --scale"
)


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "predict",
        help="per-view depth of posed images (COLMAP model or images + cameras.json): 16-bit PNG, .npy, "
        "point clouds",
        description="Predict depth for every posed image with a trained stereo model (default: the shipped "
        "pretrained:stereo-epio), each image paired with partner views, and write per view: the depth as "
        "float32 .npy and 16-bit PNG in millimetres, a colour-mapped PNG with a colour bar, the confidence "
        "(models that have it), a JSON saying the units and the camera, and the view's point cloud (PLY); "
        "plus report.json. No fusion, no filtering (that is `reconstruct`). Forms: `predict COLMAP_DIR "
        "[--images DIR]` or `predict --image a.jpg --image b.jpg --cameras cameras.json`. "
        + CAMERAS_HELP
        + ".",
    )
    parser.add_argument(
        "colmap_dir",
        nargs="?",
        default=None,
        metavar="COLMAP_DIR",
        help="COLMAP model folder, a project folder with sparse/0, or a folder of images (SfM runs "
        "first); leave out with --cameras",
    )
    parser.add_argument(
        "--image",
        action="append",
        default=None,
        metavar="FILE",
        help="an image listed in --cameras (repeat; default: every image cameras.json lists)",
    )
    parser.add_argument("--cameras", default=None, metavar="JSON", help="per-image K and pose (format above)")
    parser.add_argument(
        "--pairs",
        default="auto",
        metavar="auto|FILE",
        help="auto (default: COLMAP co-visibility, else pose) or a text file of 'name_a name_b' lines "
        "(image names as in the COLMAP model, or the image file names)",
    )
    parser.add_argument(
        "--partners",
        type=positive_int,
        default=DEFAULT_PARTNERS,
        metavar="N",
        help=f"auto pairs: partner views per image (default {DEFAULT_PARTNERS}); a view's depth is "
        "the per-pixel median over its pairs",
    )
    add_posed_image_arguments(
        parser,
        scene_depth=None,  # None: --cameras refuses it; COLMAP models get the default
        summary="the run's report (report.json) and the files written",
        notes={
            "--images": " (COLMAP only)",
            "--metric": " (COLMAP only)",
            "--scale": "; cameras.json: when its poses are not in metres",
            "--max-image-side": "; outputs are at this size",
        },
    )
    parser.set_defaults(func=run)
    return parser


def _check_form(args: argparse.Namespace) -> None:
    from equiperceiver.config import ConfigError

    if (args.colmap_dir is None) == (args.cameras is None):
        raise ConfigError(
            "give either COLMAP_DIR or --cameras cameras.json (with --image files), not "
            + ("both" if args.colmap_dir else "neither")
        )
    if args.cameras is not None:
        for flag, value in (
            ("--images", args.images),
            ("--metric", args.metric),
            ("--scene-depth", args.scene_depth),
        ):
            if value:
                raise ConfigError(f"{flag} applies to a COLMAP model, not to --cameras")
    elif args.image:
        raise ConfigError("--image needs --cameras cameras.json (their K and poses)")
    if args.metric and args.scale is not None:
        raise ConfigError("--metric and --scale exclude each other")
    if args.scale is not None and not args.scale > 0:
        raise ConfigError(f"--scale: expected positive metres per unit, got {args.scale:g}")
    if args.scene_depth is not None and not args.scene_depth > 0:
        raise ConfigError(f"--scene-depth: expected a positive depth in metres, got {args.scene_depth:g}")
    if args.max_image_side < 0:
        raise ConfigError(
            f"--max-image-side: expected 0 (full size) or a positive number, got {args.max_image_side}"
        )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from equiperceiver.data.errors import DataError
    from equiperceiver.files import check_absent, check_writable_dir
    from equiperceiver.predict import load
    from equiperceiver.predict.pipeline import (
        load_colmap_scene,
        load_file_scene,
        output_files,
        predict_scene,
    )
    from equiperceiver.pretrained import DEFAULT_STEREO

    _check_form(args)
    device = device_from_args(args)  # a one-line error naming the flag, before anything loads
    out = check_writable_dir(args.out, "--out")
    if (out / "report.json").exists() and not args.overwrite:
        raise DataError(out, "already holds a prediction (report.json); pass --overwrite to replace it")
    planned = output_files(
        out, colmap_dir=args.colmap_dir, images=args.images, cameras=args.cameras, image_files=args.image
    )
    if not args.overwrite:  # every file the run will write, before any work
        check_absent(planned, hint="pass --overwrite to replace it")
    checkpoint = args.checkpoint
    if checkpoint is None:
        checkpoint = DEFAULT_STEREO
        say(args, f"no --checkpoint: using the shipped model {DEFAULT_STEREO}")
    predictor = load(checkpoint, device=device, task=args.task)
    side = args.max_image_side or None
    out.mkdir(parents=True, exist_ok=True)
    if args.cameras is not None:
        scene = load_file_scene(args.cameras, args.image, max_image_side=side)
    else:
        scene = load_colmap_scene(
            args.colmap_dir,
            args.images,
            out_dir=out,
            max_image_side=side,
            progress=not args.quiet,
            overwrite=args.overwrite,
        )
    report = predict_scene(
        scene,
        predictor,
        out,
        pairs=args.pairs,
        partners=args.partners,
        metric=args.metric,
        metres_per_unit=args.scale,
        scene_depth=args.scene_depth,
        batch_size=args.batch_size,
        resolutions=args.resolutions,
        refine=args.refine,
        refine_window=args.refine_window,
        progress=not args.quiet,
    )
    written = {
        "depth": Path(out) / "depth",
        "points": Path(out) / "points",
        "report": Path(out) / "report.json",
    }
    if args.json:
        print_json({"outputs": written, "report": report})
        return 0
    scale = report["scale"]
    pairs = report["pairs"]
    print(
        f"{report['inputs']['num_views']} views, {len(pairs['pairs'])} pairs ({pairs['method']}); "
        f"{scale['method']}; depth in {scale['units']} (.npy), millimetres (16-bit PNG); "
        f"{report['timings']['total']:.1f} s"
    )
    print(f"wrote {', '.join(str(path) for path in written.values())}")
    return 0

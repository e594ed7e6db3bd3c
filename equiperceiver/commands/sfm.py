"""``equiperceiver sfm IMAGES_DIR --out COLMAP_DIR``: COLMAP structure from motion (pycolmap, CPU)."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sfm",
        help="structure from motion on a folder of images with pycolmap (CPU): writes a COLMAP model",
        description="Extract SIFT features, match them (exhaustive or sequential) and run COLMAP's "
        "incremental mapper. Writes COLMAP_DIR/database.db and COLMAP_DIR/sparse/<k>/ (0 = the largest "
        "model).",
    )
    parser.add_argument("images", metavar="IMAGES_DIR", help="folder of images (searched recursively)")
    parser.add_argument("--out", required=True, metavar="COLMAP_DIR", help="output folder")
    parser.add_argument(
        "--matcher",
        choices=("exhaustive", "sequential"),
        default="exhaustive",
        help="exhaustive: all pairs (default); sequential: neighbours in file-name order (videos)",
    )
    parser.add_argument(
        "--overlap", type=int, default=10, help="sequential matcher: successors matched per image"
    )
    parser.add_argument(
        "--camera-model", default="SIMPLE_RADIAL", help="COLMAP camera model (default SIMPLE_RADIAL)"
    )
    parser.add_argument(
        "--camera-params",
        default=None,
        metavar="P1,P2,...",
        help="known camera parameters in COLMAP order, kept fixed (e.g. 'f,cx,cy' for SIMPLE_PINHOLE)",
    )
    parser.add_argument(
        "--multiple-cameras", action="store_true", help="one camera per image instead of one shared"
    )
    parser.add_argument(
        "--max-features", type=int, default=8192, help="SIFT features per image (default 8192)"
    )
    parser.add_argument("--threads", type=int, default=-1, help="threads (default: all cores)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--text", action="store_true", help="also write the model in text format")
    parser.add_argument("--verbose", action="store_true", help="show COLMAP's own log")
    add_common_arguments(parser, quiet=True, overwrite="replace database.db and sparse/ in COLMAP_DIR")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from equiperceiver.data.colmap import SfmOptions, run_sfm
    from equiperceiver.data.errors import DataError

    try:
        params = (
            None if args.camera_params is None else tuple(float(p) for p in args.camera_params.split(","))
        )
    except ValueError:
        raise SystemExit(
            f"equiperceiver sfm: --camera-params must be comma-separated numbers, got {args.camera_params!r}"
        ) from None
    options = SfmOptions(
        matcher=args.matcher,
        camera_model=args.camera_model,
        camera_params=params,
        single_camera=not args.multiple_cameras,
        max_num_features=args.max_features,
        sequential_overlap=args.overlap,
        num_threads=args.threads,
        seed=args.seed,
        write_text=args.text,
    )
    try:
        result = run_sfm(
            args.images,
            args.out,
            options=options,
            progress=not args.quiet,
            verbose=args.verbose,
            overwrite=args.overwrite,
        )
    except DataError as exc:
        raise SystemExit(f"equiperceiver sfm: {exc}") from None
    print(
        f"registered {len(result.registered)}/{result.num_images} images, {result.num_points} points; "
        f"{len(result.model_dirs)} model(s) in {result.model_dirs[0].parent} (largest: "
        f"{result.model_dirs[0]})"
    )
    return 0

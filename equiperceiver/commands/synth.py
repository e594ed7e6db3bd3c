"""``equiperceiver synth --out DIR --scenes N --views-per-scene K``: write a synthetic multi-view dataset."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments


def _size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 240x320, got {text!r}") from None
    if height < 8 or width < 8:
        raise argparse.ArgumentTypeError(f"image size must be at least 8x8, got {text!r}")
    return height, width


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "synth",
        help="generate a synthetic multi-view dataset (rooms of textured objects, ray-cast RGB, depth, "
        "normals)",
        description="Generate random textured rooms and render camera sets (a wide-baseline stereo pair plus "
        "optional extra views) into DIR; see docs/data.md for the layout.",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--scenes", type=int, required=True, metavar="N", help="number of scenes")
    parser.add_argument(
        "--views-per-scene",
        type=int,
        required=True,
        metavar="K",
        help="views per scene; a multiple of 2 + --extra-views (each camera set is a stereo pair plus "
        "extras)",
    )
    parser.add_argument(
        "--size", type=_size, default=(240, 320), metavar="HxW", help="image size (default 240x320)"
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    parser.add_argument(
        "--extra-views", type=int, default=0, metavar="E", help="extra views per camera set (default 0)"
    )
    parser.add_argument(
        "--hfov", type=float, default=60.0, metavar="DEG", help="horizontal field of view (default 60)"
    )
    parser.add_argument(
        "--depth-format",
        choices=("png16", "npy"),
        default="png16",
        help="png16: 16-bit PNG in millimetres (default); npy: float32 metres",
    )
    add_common_arguments(parser, quiet=True, overwrite="replace a dataset already in DIR")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from equiperceiver.data.errors import DataError
    from equiperceiver.data.synthetic.generate import SynthConfig
    from equiperceiver.data.synthetic.write import write_synthetic_dataset

    height, width = args.size
    try:
        config = SynthConfig(height=height, width=width, hfov_deg=args.hfov, num_extra_views=args.extra_views)
        out = write_synthetic_dataset(
            args.out,
            num_scenes=args.scenes,
            views_per_scene=args.views_per_scene,
            config=config,
            seed=args.seed,
            depth_format=args.depth_format,
            overwrite=args.overwrite,
            progress=not args.quiet,
        )
    except (DataError, ValueError) as exc:
        raise SystemExit(f"equiperceiver synth: {exc}") from None
    print(
        f"wrote {args.scenes} scenes x {args.views_per_scene} views to {out} (previews: "
        f"{out}/scene_*/preview.png)"
    )
    return 0

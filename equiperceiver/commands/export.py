"""``equiperceiver export RUN --out DIR``: a compact inference checkpoint (what the package ships)."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import resolution_factors


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "export",
        help="write a compact inference checkpoint (float16, no trainer state, "
        "no frozen pretrained backbone weights)",
    )
    parser.add_argument("checkpoint", help="run folder or its checkpoint/ folder")
    parser.add_argument("--out", required=True, help="folder to write (model.safetensors + config.yaml)")
    parser.add_argument("--dtype", choices=("float16", "float32"), default="float16")
    parser.add_argument(
        "--resolutions",
        type=resolution_factors,
        default=None,
        metavar="F,F,...",
        help="record the model resolutions (multiples of the training size) that predict/reconstruct use "
        "by default for this model (inference.resolutions; default: none recorded, i.e. 1)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import torch

    from equiperceiver.train.checkpoint import MODEL_FILE, export_checkpoint
    from equiperceiver.train.trained import load_trained

    trained = load_trained(args.checkpoint)
    extra = {"task_source": "", "exported_from": str(trained.path)}
    if args.resolutions is not None:
        extra["inference"] = {"resolutions": [float(x) for x in args.resolutions]}
    # the compact checkpoint names its task only by its registered name: loading it never imports a folder
    out = export_checkpoint(
        trained.path,
        args.out,
        model=trained.model,
        dtype=getattr(torch, args.dtype),
        extra_config=extra,
    )
    size = (out / MODEL_FILE).stat().st_size
    print(
        f"exported {trained.spec.name} ({trained.saved['model'].get('kind', '?')}) to {out}: "
        f"{size / 1e6:.2f} MB"
    )
    return 0

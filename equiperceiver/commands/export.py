"""``equiperceiver export RUN --out DIR``: a compact inference checkpoint (what the package ships)."""

from __future__ import annotations

import argparse
from pathlib import Path

from equiperceiver.commands.common import add_common_arguments, model_size, resolution_factors
from equiperceiver.predict.resolutions import QUERY_STRIDES


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "export",
        help="write a compact inference checkpoint (float16, no trainer state, "
        "no frozen pretrained backbone weights)",
    )
    parser.add_argument("checkpoint", help="run folder or its checkpoint/ folder")
    parser.add_argument(
        "--out", required=True, help="a new or empty folder to write (model.safetensors + config.yaml)"
    )
    parser.add_argument("--dtype", choices=("float16", "float32"), default="float16")
    parser.add_argument(
        "--resolutions",
        type=resolution_factors,
        default=None,
        metavar="F,F,...",
        help="record the model resolutions (multiples of the model size) that predict/reconstruct use "
        "by default for this model (inference.resolutions; default: none recorded, i.e. 1)",
    )
    parser.add_argument(
        "--size",
        type=model_size,
        default=None,
        metavar="H,W",
        help="record the model size that predict/reconstruct squeeze each pair to and scale --resolutions "
        "from (inference.size), for a model trained on windows of larger renders (task.train_crop); "
        "default: none recorded, i.e. the training size task.data.height/width",
    )
    parser.add_argument(
        "--query-stride",
        type=int,
        choices=QUERY_STRIDES,
        default=None,
        help="record that predict/reconstruct decode the depth at the centres of N x N blocks of the model "
        "size and upsample it (inference.query_stride): about N^2 times less decoder work; default: none "
        "recorded, i.e. every pixel",
    )
    add_common_arguments(
        parser,
        overwrite="replace the checkpoint already in --out (a folder holding other files is never replaced)",
    )
    parser.set_defaults(func=run)
    return parser


def check_out(out: Path, *, overwrite: bool) -> None:
    """``--out`` may be new, an empty folder, or (with ``overwrite``) a folder holding only a checkpoint's
    files: the export replaces the whole folder, so anything else in it would be lost."""
    from equiperceiver.data.errors import DataError
    from equiperceiver.files import check_writable_dir
    from equiperceiver.train.checkpoint import CONFIG_FILE, MANIFEST_FILE, MODEL_FILE, TRAINER_FILE

    check_writable_dir(out, "--out")
    held = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if not held:
        return
    others = [n for n in held if n not in (MODEL_FILE, CONFIG_FILE, MANIFEST_FILE, TRAINER_FILE)]
    if others or not {MODEL_FILE, CONFIG_FILE} <= set(held):
        shown = f"it holds {others[0]}" if others else f"it has no {MODEL_FILE} and {CONFIG_FILE}"
        raise DataError(
            out,
            f"not a checkpoint folder ({shown}), and an export replaces the whole --out folder; "
            "give --out a new or empty folder",
        )
    if not overwrite:
        raise DataError(out, "already holds a checkpoint; pass --overwrite to replace it")


def run(args: argparse.Namespace) -> int:
    import torch

    from equiperceiver.train.checkpoint import MODEL_FILE, export_checkpoint
    from equiperceiver.train.trained import load_trained

    check_out(Path(args.out), overwrite=args.overwrite)  # before anything loads
    trained = load_trained(args.checkpoint)
    extra = {"task_source": "", "exported_from": str(trained.path)}
    inference = {}
    if args.size is not None:
        inference["size"] = list(args.size)
    if args.resolutions is not None:
        inference["resolutions"] = [float(x) for x in args.resolutions]
    if args.query_stride is not None:
        inference["query_stride"] = args.query_stride
    if inference:
        extra["inference"] = inference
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

"""``equiperceiver info --model CONFIG``: parameter counts and the irreps of every stage."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments, print_json


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "info", help="print a model's parameter count and the irreps of every stage"
    )
    parser.add_argument("--model", default="epio_small", help="preset name (configs/model/) or YAML path")
    parser.add_argument("overrides", nargs="*", help="key=value overrides of the model config")
    add_common_arguments(
        parser, json="the model's kind, its parameter count and every stage's irreps and parameters"
    )
    parser.set_defaults(func=run)
    return parser


def describe(model) -> list[tuple[str, str, int]]:
    """Rows ``(stage, irreps or width, parameters)``."""
    from equiperceiver.model import count_parameters

    cfg, enc, dec = model.cfg, model.encoder, model.decoder
    rows = [
        (
            f"backbone ({type(getattr(enc.backbone, 'inner', enc.backbone)).__name__}, 1/4 res.)",
            f"{enc.backbone.out_channels} channels",
            count_parameters(enc.backbone),
        )
    ]
    if cfg.kind == "epio":
        rows.append(
            (
                "encoder tokens",
                str(enc.irreps_tokens),
                sum(
                    count_parameters(m)
                    for n, m in enc.named_children()
                    if n in ("embedding", "fourier_origin", "fourier_ray")
                ),
            )
        )
        rows.append(
            (
                f"latent array R'_0 ({cfg.num_latents} latents)",
                str(enc.latents.irreps_out),
                count_parameters(enc.latents),
            )
        )
        qk = getattr(enc.cross, "attn", None)
        if cfg.attention == "spherical_grid":
            grid = enc.cross.grid
            sphere = (
                f"spherical grid {grid.resolution}x{grid.resolution - 1} (band limit {grid.band_limit}), "
                f"{grid.num_channels} sphere channels"
            )
            cross, stack = sphere, sphere
        elif qk is not None:
            cross, stack = f"qk {qk.irreps_qk}", str(cfg.irreps)
        else:
            cross = stack = f"conventional, width {cfg.irreps.dim}"
        rows.append((f"cross-attention ({cfg.cross_heads} head)", cross, count_parameters(enc.cross)))
        rows.append(
            (
                f"self-attention x{cfg.num_self_attention} ({cfg.self_heads} heads)",
                stack,
                count_parameters(enc.blocks),
            )
        )
        if cfg.decoder.kind == "canonical":
            rows.append(
                (
                    "canonical frame (1o MLP + Gram-Schmidt)",
                    f"{dec.frame.mul}x1o -> 2x1o -> SO(3)",
                    count_parameters(dec.frame),
                )
            )
            q = dec.decoder
            rows.append(
                (
                    "invariant decoder (Perceiver IO)",
                    f"queries {q.fourier_origin.output_dim(3) + q.fourier_ray.output_dim(3)}-d Fourier -> "
                    f"{q.width}; latents {cfg.irreps.dim} invariants",
                    count_parameters(q),
                )
            )
        else:
            rows.append(
                (
                    "EquiDecoder",
                    f"queries {dec.embedding.irreps_out}, qk {dec.attn.irreps_qk}",
                    count_parameters(dec),
                )
            )
    else:
        rows.append(
            (
                f"latent array ({cfg.num_latents} x {cfg.irreps.dim})",
                "0e only (conventional)",
                enc.latent_array.numel(),
            )
        )
        rows.append(
            (
                f"cross-attention ({cfg.cross_heads} head)",
                f"tokens {enc.cross.to_k.in_features}-d",
                count_parameters(enc.cross),
            )
        )
        rows.append(
            (
                f"self-attention x{cfg.num_self_attention} ({cfg.self_heads} heads)",
                f"width {cfg.irreps.dim}",
                count_parameters(enc.blocks),
            )
        )
        q = dec.decoder
        rows.append(
            (
                "decoder (Perceiver IO)",
                f"queries {q.fourier_origin.output_dim(3) + q.fourier_ray.output_dim(3)}-d Fourier -> "
                f"{q.width}",
                count_parameters(q),
            )
        )
    rows.append(("head", type(model.head).__name__, count_parameters(model.head)))
    return rows


def run(args: argparse.Namespace) -> int:
    from equiperceiver.model import RAY_DEPTH, build_model, count_parameters
    from equiperceiver.model.presets import load_model_config

    cfg = load_model_config(args.model, args.overrides)
    model = build_model(cfg, RAY_DEPTH)
    rows = describe(model)
    if args.json:
        stages = [{"stage": stage, "irreps": irreps, "parameters": n} for stage, irreps, n in rows]
        print_json(
            {"model": args.model, "kind": cfg.kind, "parameters": count_parameters(model), "stages": stages}
        )
        return 0
    print(f"model {args.model}: {cfg.kind}, {count_parameters(model):,} parameters")
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    for stage, irreps, n in rows:
        print(f"  {stage:<{w0}}  {irreps:<{w1}}  {n:>12,}")
    return 0

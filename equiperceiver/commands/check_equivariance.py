"""``equiperceiver check-equivariance --model CONFIG``: invariance of EPIO vs DeFiNe under random SE(3) world
frames."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import add_common_arguments, print_json

TOLERANCE = {"float64": 1e-8, "float32": 1e-4}


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "check-equivariance",
        help="apply random SE(3) world-frame changes and report how much EPIO's and DeFiNe's outputs move",
    )
    parser.add_argument(
        "--model",
        default="epio_small",
        help="EPIO preset name or YAML path; DeFiNe is built at the same sizes",
    )
    parser.add_argument("--dtype", choices=sorted(TOLERANCE), default="float64")
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--size", default="64x64", help="input image size HxW")
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="key=value overrides of the model config")
    add_common_arguments(
        parser, json="per model (epio, define) its max_rel_change, frame_error, tolerance, passed"
    )
    parser.set_defaults(func=run)
    return parser


def check(
    model_spec,
    *,
    dtype: str = "float64",
    trials: int = 3,
    size=(64, 64),
    views: int = 2,
    seed: int = 0,
    overrides=None,
) -> dict:
    """``{"epio": {...}, "define": {...}}`` with ``max_rel_change``, ``frame_error``, ``tolerance``,
    ``passed``."""
    import dataclasses

    import torch

    from equiperceiver.model import RAY_DEPTH, build_model
    from equiperceiver.model.presets import load_model_config
    from equiperceiver.testing import random_views_and_queries, world_frame_check

    cfg = load_model_config(model_spec, overrides)
    torch_dtype = getattr(torch, dtype)
    results = {}
    for name, kind in (("epio", cfg.kind), ("define", "define")):
        if name == "epio" and kind != "epio":
            raise ValueError(f"--model {model_spec}: expected an EPIO config (kind: epio), got kind {kind!r}")
        torch.manual_seed(seed)
        model = build_model(dataclasses.replace(cfg, kind=kind), RAY_DEPTH).to(torch_dtype)
        gen = torch.Generator().manual_seed(seed)
        v, q = random_views_and_queries(
            views=views, height=size[0], width=size[1], dtype=torch_dtype, generator=gen
        )
        res = world_frame_check(model, v, q, trials=trials, generator=gen)
        res["tolerance"] = TOLERANCE[dtype]
        res["passed"] = res["max_rel_change"] <= TOLERANCE[dtype]
        results[name] = res
    return results


def run(args: argparse.Namespace) -> int:
    h, w = (int(s) for s in args.size.lower().split("x"))
    results = check(
        args.model,
        dtype=args.dtype,
        trials=args.trials,
        size=(h, w),
        views=args.views,
        seed=args.seed,
        overrides=args.overrides,
    )
    if args.json:
        print_json(results)
    else:
        print(
            f"model {args.model}, {args.dtype}, {args.trials} random SE(3) world frames, {args.views} views "
            f"{h}x{w}"
        )
        print(f"  {'model':<8} {'max rel. change of outputs':>28} {'frame error |R(gx) - gR(x)|':>30}")
        for name, r in results.items():
            frame = "n/a (no frame)" if r["frame_error"] is None else f"{r['frame_error']:.3e}"
            print(f"  {name:<8} {r['max_rel_change']:>28.3e} {frame:>30}")
        status = "PASS" if results["epio"]["passed"] else "FAIL"
        print(f"EPIO {status}: tolerance {results['epio']['tolerance']:g}")
    return 0 if results["epio"]["passed"] else 1

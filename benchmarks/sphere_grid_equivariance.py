"""How equivariant the spherical-grid attention is: the world-frame error of a model built with
``attention: spherical_grid`` against the grid resolution and the band limit, in float64.

For each band limit ``L`` the preset's latents and token harmonics are cut to the types ``l <= L``; for each
grid resolution that can hold them the seeded model (fresh weights) predicts depth for two random views and
again after ``--trials`` random SE(3) changes of every camera and query; the error is
``max |f(g x) - f(x)| / max |f(x)|`` (``equiperceiver.testing.world_frame_check``), and ``frame`` the largest
``|R(g x) - g R(x)|`` of the canonical frame. The same model with the equivariant attention is the reference
(float rounding). Prints a markdown table (``--json PATH``: also a results file for ``benchmarks/report.py``).
The cost of the attention is ``bench_model.py --variant``'s.

    python benchmarks/sphere_grid_equivariance.py                          # epio_small_s2grid, ~10 min CPU
    python benchmarks/sphere_grid_equivariance.py --band-limits 8 --resolutions 24,36
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from e3nn import o3

from equiperceiver.model import RAY_DEPTH, build_model
from equiperceiver.model.presets import load_model_config
from equiperceiver.testing import random_views_and_queries, world_frame_check


def band_limited(preset: str, band_limit: int, extra: list[str]) -> list[str]:
    """Overrides cutting ``preset``'s latents and token harmonics to ``l <= band_limit``."""
    cfg = load_model_config(preset)
    irreps = o3.Irreps([(mul, ir) for mul, ir in cfg.irreps if ir.l <= band_limit])
    orders = [l for l in cfg.encoding.sh_orders if l <= band_limit]
    return [f"hidden_irreps={irreps}", f"encoding.sh_orders=[{','.join(map(str, orders))}]", *extra]


def world_frame_error(preset: str, overrides: list[str], *, size, views: int, trials: int, seed: int) -> dict:
    torch.manual_seed(seed)
    model = build_model(load_model_config(preset, overrides), RAY_DEPTH).double()
    gen = torch.Generator().manual_seed(seed + 1)
    v, q = random_views_and_queries(
        views=views, height=size[0], width=size[1], query_stride=8, dtype=torch.float64, generator=gen
    )
    return world_frame_check(model, v, q, trials=trials, generator=gen)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--model", default="epio_small_s2grid", help="a preset with attention: spherical_grid"
    )
    parser.add_argument("--band-limits", default="2,4,8", help="comma-separated l_max values")
    parser.add_argument(
        "--resolutions",
        default="min,12,18,24,36,48",
        help="comma-separated grid resolutions; min: the smallest for the band limit, 2 (l_max + 1)",
    )
    parser.add_argument("--trials", type=int, default=2, help="random world frames per model")
    parser.add_argument("--size", default="64x64", help="HxW of the random views")
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--json", metavar="PATH", help="also write the table here (the schema of benchmarks/report.py)"
    )
    parser.add_argument("overrides", nargs="*", help="key=value overrides of the model config")
    args = parser.parse_args(argv)
    size = tuple(int(s) for s in args.size.split("x"))
    kw = dict(size=size, views=args.views, trials=args.trials, seed=args.seed)
    setting = (
        f"{args.model}, float64, fresh weights (seed {args.seed}), {args.views} random views {args.size}, "
        f"{args.trials} random SE(3) world frames"
    )
    print(f"model {setting}; {torch.get_num_threads()} threads")
    columns = ["band limit", "attention", "grid", "samples", "world-frame error", "frame error"]
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    rows = []

    def add(band_limit: int, attention: str, resolution: int | None, r: dict) -> None:
        grid = None if resolution is None else f"{resolution}x{resolution - 1}"
        samples = None if resolution is None else resolution * (resolution - 1)
        errors = [f"{r['max_rel_change']:.1e}", f"{r['frame_error']:.1e}"]
        rows.append(dict(zip(columns, [band_limit, attention, grid, samples, *errors])))
        print(
            f"| {band_limit} | {attention} | {grid or '—'} | {samples or '—'} | {' | '.join(errors)} |",
            flush=True,
        )

    for band_limit in (int(x) for x in args.band_limits.split(",")):
        base = band_limited(args.model, band_limit, list(args.overrides))
        add(
            band_limit,
            "equivariant",
            None,
            world_frame_error(args.model, [*base, "attention=equivariant"], **kw),
        )
        smallest = 2 * (band_limit + 1)
        chosen = {smallest if x == "min" else int(x) for x in args.resolutions.split(",")}
        for resolution in sorted(r for r in chosen if r >= smallest):
            overrides = [*base, f"sphere_grid.resolution={resolution}"]
            add(band_limit, "spherical grid", resolution, world_frame_error(args.model, overrides, **kw))
    if args.json:
        sys.path.insert(
            0, str(Path(__file__).resolve().parent)
        )  # report.py, also under `equiperceiver bench`
        from report import write_results

        write_results(
            args.json,
            title="World-frame error of the spherical-grid attention against the grid and the band limit: "
            f"{setting}; max |f(g x) - f(x)| / max |f(x)| of the depths, and of the canonical frame",
            script=__file__,
            columns=columns,
            rows=rows,
            threads=torch.get_num_threads(),
            note="The latents and token harmonics are cut to l <= band limit; the equivariant rows are the "
            "same model with the equivariant attention, exact to float rounding.",
        )


if __name__ == "__main__":
    main()

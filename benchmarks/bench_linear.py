"""EquivariantLinear: dense block-diagonal product vs per-type products, forward + backward.

Prints both timings and what the ``auto`` cost model picks, for the linears of the small and paper
presets (rows = tokens x batch), in e3nn's layout, head-major and component-major (the layout of the
encoders' attention stack), so the cost model's constants in ``equiperceiver/nn/linear.py`` can be
checked on a machine:

    python benchmarks/bench_linear.py [--threads 1] [--json PATH]

``--json PATH`` also writes the table for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from equiperceiver.nn.irreps_layout import component_major_order, head_major_permutation
from equiperceiver.nn.linear import EquivariantLinear

SMALL = "64x0e+16x1o+8x2e+8x4e+8x8e"
SMALL3 = "192x0e+48x1o+24x2e+24x4e+24x8e"
PAPER = "512x0e+64x1o+32x2e+8x4e+8x8e"
PAPER3 = "1536x0e+192x1o+96x2e+24x4e+24x8e"
SMALL_VECTORS = "16x1o+8x2e+8x4e+8x8e"
CASES = [  # (name, irreps_in, irreps_out, rows, heads for an output layout, component-major sides)
    ("small fc", SMALL, SMALL, 128, 0, False),
    ("small fc, comp.-major", SMALL, SMALL, 128, 0, True),
    ("small qkv 8 heads", SMALL, SMALL3, 128, 8, False),
    ("small qkv, comp.-major in", SMALL, SMALL3, 128, 8, True),
    ("small vectors", SMALL_VECTORS, SMALL_VECTORS, 128, 0, False),
    ("small vectors, c.-major", SMALL_VECTORS, SMALL_VECTORS, 128, 0, True),
    ("frame vectors, c.-major", "16x1o", "16x1o", 128, 0, True),
    ("small tokens kv", "960x0e+2x1o+2x2e+2x4e+2x8e", "128x0e+32x1o+16x2e+16x4e+16x8e", 2048, 1, False),
    ("paper fc", PAPER, PAPER, 256, 0, False),
    ("paper fc, comp.-major", PAPER, PAPER, 256, 0, True),
    ("paper qkv 8 heads", PAPER, PAPER3, 256, 8, False),
    ("paper fc, 1024 rows", PAPER, PAPER, 1024, 0, False),
]


def timed(fn, x, repeats):
    for _ in range(2):
        fn(x).sum().backward()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(x).sum().backward()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--json", metavar="PATH", help="also write the table here (benchmarks/report.py's schema)"
    )
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"{torch.get_num_threads()} threads; fwd+bwd ms (min of {args.repeats})")
    table = []
    for name, irreps_in, irreps_out, rows, heads, component in CASES:
        lin = EquivariantLinear(irreps_in, irreps_out)
        layout = "e3nn"
        if heads or component:
            layout = "custom"
            lin.add_layout(
                layout,
                input_order=component_major_order(lin.irreps_in) if component else None,
                output_order=(
                    head_major_permutation(lin.irreps_out, heads)
                    if heads
                    else component_major_order(lin.irreps_out)
                    if component
                    else None
                ),
            )
        x = lin.irreps_in.randn(rows, -1).requires_grad_()
        result = {}
        for mode in ("dense", "per_type"):
            lin.mode = mode
            result[mode] = timed(lambda x: lin(x, layout), x, args.repeats)
        lin.mode = "auto"
        pick = "dense" if lin.use_dense(rows, layout) else "per_type"
        best = min(result, key=result.get)
        print(
            f"  {name:<26} rows {rows:>5}: dense {result['dense']:7.2f}  per-type {result['per_type']:7.2f}  "
            f"auto picks {pick:<8} {'ok' if pick == best else 'WRONG'}"
        )
        table.append(
            [name, rows, round(result["dense"], 3), round(result["per_type"], 3), pick, pick == best]
        )
    if args.json:
        sys.path.insert(0, str(Path(__file__).resolve().parent))  # report.py beside this script
        from report import write_results

        columns = ["layer", "rows", "dense (ms)", "per-type (ms)", "auto picks", "right pick"]
        write_results(
            args.json,
            title="EquivariantLinear forward and backward: one dense block-diagonal product against per-type "
            "products, and what the auto cost model picks, for the small and paper presets' layers",
            script=__file__,
            columns=columns,
            rows=[dict(zip(columns, [*r[:5], "yes" if r[5] else "no"])) for r in table],
            threads=torch.get_num_threads(),
        )


if __name__ == "__main__":
    main()

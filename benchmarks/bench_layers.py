"""Forward+backward time of one equivariant attention block vs a conventional transformer block.

Same number of tokens, same total feature width (``irreps.dim``), same heads, same process;
prints the ratio. Run: ``python benchmarks/bench_layers.py`` (or ``equiperceiver bench layers``);
``--json PATH`` also writes the result for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from e3nn import o3

from equiperceiver.nn import AttentionBlock, EquivariantAttentionBlock


def time_fwd_bwd(module, x, *, repeats: int, warmup: int = 2) -> float:
    """Median seconds of one forward+backward."""
    times = []
    for i in range(warmup + repeats):
        module.zero_grad(set_to_none=True)
        xi = x.detach().requires_grad_(True)
        t0 = time.perf_counter()
        module(xi).square().mean().backward()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--irreps", default="512x0e+64x1o+32x2e+8x3o")
    parser.add_argument("--tokens", type=int, default=512)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--heads", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--json", metavar="PATH", help="also write the result here (benchmarks/report.py's schema)"
    )
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    irreps = o3.Irreps(args.irreps)
    equi = EquivariantAttentionBlock(irreps, num_heads=args.heads)
    conv = AttentionBlock(irreps.dim, num_heads=args.heads)
    x = torch.randn(args.batch, args.tokens, irreps.dim)
    # interleave the two measurements so machine noise hits both alike
    t_e, t_c = [], []
    for _ in range(3):
        t_e.append(time_fwd_bwd(equi, x, repeats=args.repeats))
        t_c.append(time_fwd_bwd(conv, x, repeats=args.repeats))
    te, tc = min(t_e), min(t_c)
    n_e = sum(p.numel() for p in equi.parameters())
    n_c = sum(p.numel() for p in conv.parameters())
    print(
        f"irreps {irreps} (dim {irreps.dim}), batch {args.batch} x {args.tokens} tokens, {args.heads} heads, "
        f"{torch.get_num_threads()} threads"
    )
    print(f"equivariant block : {te * 1e3:8.2f} ms fwd+bwd  ({n_e:,} params)")
    print(f"conventional block: {tc * 1e3:8.2f} ms fwd+bwd  ({n_c:,} params)")
    print(f"ratio equivariant/conventional: {te / tc:.2f}x")
    if args.json:
        # report.py beside this script, also under `equiperceiver bench`
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from report import write_results

        columns = ["irreps", "batch x tokens", "heads", "equivariant (ms)", "conventional (ms)", "ratio"]
        row = [
            str(irreps),
            f"{args.batch} x {args.tokens}",
            args.heads,
            round(te * 1e3, 2),
            round(tc * 1e3, 2),
        ]
        write_results(
            args.json,
            title="One equivariant attention block against one conventional transformer block of the same "
            f"feature width, forward and backward ({n_e:,} and {n_c:,} parameters)",
            script=__file__,
            columns=columns,
            rows=[dict(zip(columns, [*row, f"{te / tc:.2f}x"]))],
            threads=torch.get_num_threads(),
        )


if __name__ == "__main__":
    main()

"""The Wigner-D rotation of irreps features as a module: the fused op
(``torch.ops.equiperceiver.rotate_irreps``) on float32 and float64 CPU tensors, else
:func:`equiperceiver.geometry.wigner.rotate_irreps`, the reference."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.geometry import wigner
from equiperceiver.nn import kernels


class IrrepsRotation(nn.Module):
    """``x (B, ..., irreps.dim)``, ``rotation (B, 3, 3)`` -> ``D^l(R) x_l`` per type-``l`` block (``D^l(R)^T``
    with ``transpose=True``), ``(B, ..., irreps.dim)``; no parameters.

    What the op needs is computed once here: the orders the recurrence builds (every ``l > 0`` of ``irreps``
    and their halves, increasing), the halves, the blocks ``(mul, l)`` as int lists, and per dtype
    ``D^1 = F R T``'s ``F, T`` and the couplings ``C_l`` packed into one tensor (each at a 64-byte aligned
    offset, see ``kernels/rotate_irreps.cpp``), the values the reference uses.
    """

    def __init__(self, irreps: o3.Irreps):
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        needed: set[int] = set()

        def add(l: int) -> None:
            if l > 0 and l not in needed:
                needed.add(l)
                if l > 1:
                    for half in wigner.halves(l):
                        add(half)

        for _, ir in self.irreps:
            add(ir.l)
        orders = sorted(needed)
        halves = [h for l in orders for h in (wigner.halves(l) if l > 1 else (0, 0))]
        offsets, total = [], 0
        for l in orders:
            offsets.append(-1 if l == 1 else total)
            total += 0 if l == 1 else kernels.ops.aligned(wigner.coupling(l).numel())
        blocks = [v for mul, ir in self.irreps for v in (mul, ir.l)]
        self.plan = (offsets, blocks, orders, halves)
        a = wigner.l1_cartesian_matrix()
        self.constants: dict[torch.dtype, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        for dtype in (torch.float32, torch.float64):  # CPU only: the op's
            couplings = torch.zeros(total, dtype=dtype)
            for l, offset in zip(orders, offsets):
                if l > 1:
                    c = wigner.coupling(l)
                    couplings[offset : offset + c.numel()] = c.to(dtype).flatten()
            self.constants[dtype] = (torch.linalg.inv(a).to(dtype), a.to(dtype), couplings)

    def forward(self, x: torch.Tensor, rotation: torch.Tensor, *, transpose: bool = False) -> torch.Tensor:
        if x.dim() >= 2 and kernels.fused(x, rotation):
            rows = x.reshape(x.shape[0], -1, x.shape[-1])
            y = kernels.ops.rotate_irreps(rows, rotation, self.constants[x.dtype], self.plan, transpose)
            return y.view(x.shape)
        return wigner.rotate_irreps(x, self.irreps, rotation, transpose=transpose)


_SHARED: dict[o3.Irreps, IrrepsRotation] = {}


def rotate_irreps(
    x: torch.Tensor, irreps: o3.Irreps, rotation: torch.Tensor, *, transpose: bool = False
) -> torch.Tensor:
    """:class:`IrrepsRotation` of ``irreps`` (one shared per irreps): ``x (B, ..., irreps.dim)``, ``rotation
    (B, 3, 3)``; the functional form, for callers without a module to hold one."""
    irreps = o3.Irreps(irreps)
    if irreps not in _SHARED:
        _SHARED[irreps] = IrrepsRotation(irreps)
    return _SHARED[irreps](x, rotation, transpose=transpose)

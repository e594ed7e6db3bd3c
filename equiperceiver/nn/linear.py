"""Equivariant linear layer: one weight matrix per irrep type, bias on scalars only (e3nn ``o3.Linear``)."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.nn.layout import check_irreps


class EquivariantLinear(nn.Module):
    """``(H_0 W_0 + b, H_1 W_1, ..., H_L W_L)``; ``(..., irreps_in.dim) -> (..., irreps_out.dim)``.

    Types present on only one side get no path (their output is 0 / their input is ignored), which
    is how the decoder's ``Q, K`` without type 0 are made (``W_0 = 0``).
    """

    def __init__(self, irreps_in: o3.Irreps, irreps_out: o3.Irreps, *, bias: bool = True):
        super().__init__()
        self.irreps_in = o3.Irreps(irreps_in)
        self.irreps_out = o3.Irreps(irreps_out)
        biases = [bias and ir.l == 0 and ir.p == 1 for _, ir in self.irreps_out]
        self.linear = o3.Linear(self.irreps_in, self.irreps_out, biases=biases)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_irreps(x, self.irreps_in, "EquivariantLinear input")
        return self.linear(x)

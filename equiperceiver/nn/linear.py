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
        # a bias only where a path feeds the block (e3nn 0.6 fails to build a bias-only 0e output)
        has_scalar_in = any(ir == o3.Irrep("0e") for _, ir in self.irreps_in)
        biases = [bias and has_scalar_in and ir == o3.Irrep("0e") for _, ir in self.irreps_out]
        self.linear = o3.Linear(self.irreps_in, self.irreps_out, biases=biases)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_irreps(x, self.irreps_in, "EquivariantLinear input")
        if torch.is_autocast_enabled(x.device.type):
            # e3nn's contractions are not on autocast's list: run them in the autocast dtype explicitly
            dtype = torch.get_autocast_dtype(x.device.type)
            bias = self.linear.bias.to(dtype) if self.linear.bias_numel else self.linear.bias
            return self.linear(x.to(dtype), self.linear.weight.to(dtype), bias)
        return self.linear(x)


class FusedEquivariantLinear(nn.Module):
    """Several equivariant linears of one input, computed as ONE ``o3.Linear`` to merged irreps.

    The merged output has, per irrep type, the summed multiplicities of all parts (a simplified
    irreps, which e3nn runs as one matrix product per type); ``part_index[i]`` gathers part ``i`` in its
    own e3nn layout. About 2x faster than separate layers for Q, K, V.
    """

    def __init__(self, irreps_in: o3.Irreps, parts: list[o3.Irreps], *, bias: bool = True):
        super().__init__()
        self.irreps_in = o3.Irreps(irreps_in)
        self.parts = [o3.Irreps(p) for p in parts]
        order: list[o3.Irrep] = []
        mul_of: dict = {}
        for part in self.parts:
            for mul, ir in part:
                if ir not in mul_of:
                    order.append(ir)
                    mul_of[ir] = 0
                mul_of[ir] += mul
        order.sort()
        self.irreps_out = o3.Irreps([(mul_of[ir], ir) for ir in order])
        self.linear = EquivariantLinear(self.irreps_in, self.irreps_out, bias=bias)
        start_of, offset = {}, 0
        for mul, ir in self.irreps_out:
            start_of[ir] = offset
            offset += mul * ir.dim
        used = {ir: 0 for ir in order}
        for i, part in enumerate(self.parts):
            index = []
            for mul, ir in part:
                s = start_of[ir] + used[ir] * ir.dim
                index.extend(range(s, s + mul * ir.dim))
                used[ir] += mul
            self.register_buffer(f"part_index_{i}", torch.tensor(index, dtype=torch.long), persistent=False)

    def part_index(self, i: int) -> torch.Tensor:
        return getattr(self, f"part_index_{i}")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., irreps_in.dim) -> (..., irreps_out.dim)`` merged; split with ``part_index``."""
        return self.linear(x)

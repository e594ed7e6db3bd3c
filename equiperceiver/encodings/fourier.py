"""Conventional sine/cosine (Fourier) features for invariant coordinates."""

from __future__ import annotations

import math

import torch
from torch import nn


class FourierEncoding(nn.Module):
    """``x (..., D) -> (..., D * (2 * num_bands + include_input))``.

    Frequencies ``f_k`` are spaced linearly (DeFiNe / Perceiver IO: from 1 to ``max_frequency``) or
    log-spaced (NeRF-style, ``2^0 .. 2^(num_bands-1)`` scaled to ``max_frequency``); features are
    ``[x, sin(pi f_k x), cos(pi f_k x)]``, grouped per input coordinate.
    """

    def __init__(
        self, *, num_bands: int, max_frequency: float, include_input: bool = True, spacing: str = "linear"
    ):
        super().__init__()
        if num_bands < 1:
            raise ValueError(f"num_bands: expected >= 1, got {num_bands}")
        if spacing == "linear":
            freqs = torch.linspace(1.0, max_frequency, num_bands)
        elif spacing == "log":
            freqs = torch.logspace(0.0, math.log2(max_frequency), num_bands, base=2.0)
        else:
            raise ValueError(f"spacing: expected 'linear' or 'log', got {spacing!r}")
        self.register_buffer("frequencies", freqs * math.pi, persistent=False)
        self.num_bands = num_bands
        self.include_input = include_input

    def output_dim(self, input_dim: int) -> int:
        return input_dim * (2 * self.num_bands + int(self.include_input))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        phase = x.unsqueeze(-1) * self.frequencies.to(x.dtype)  # (..., D, F)
        parts = [phase.sin(), phase.cos()]
        if self.include_input:
            parts.insert(0, x.unsqueeze(-1))
        return torch.cat(parts, dim=-1).flatten(-2)

"""Conventional sine/cosine (Fourier) features for invariant coordinates."""

from __future__ import annotations

import math

import torch
from torch import nn


class _SinCos(torch.autograd.Function):
    """``phase -> (sin phase, cos phase)``; the backward reuses both instead of evaluating them again (the
    decoder's canonical queries carry the frame's gradient through these features)."""

    @staticmethod
    def forward(ctx, phase: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sin, cos = phase.sin(), phase.cos()
        ctx.save_for_backward(sin, cos)
        return sin, cos

    @staticmethod
    def backward(ctx, grad_sin: torch.Tensor, grad_cos: torch.Tensor) -> torch.Tensor:
        sin, cos = ctx.saved_tensors  # autograd materialises an unused output's gradient as zeros
        return grad_sin * cos - grad_cos * sin


def sin_cos(phase: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sin phase, cos phase)`` with one evaluation of each, forward and backward."""
    if phase.requires_grad:
        return _SinCos.apply(phase)
    return phase.sin(), phase.cos()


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
        parts = list(sin_cos(phase))
        if self.include_input:
            parts.insert(0, x.unsqueeze(-1))
        return torch.cat(parts, dim=-1).flatten(-2)

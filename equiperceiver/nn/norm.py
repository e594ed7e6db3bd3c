"""Equivariant layer norm (paper appendix): LayerNorm on scalars, LayerNorm of per-channel norms for l > 0."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.nn.layout_module import LayoutModule


class EquivariantLayerNorm(LayoutModule):
    """``LN(H) = (ln(H_0), ln(||H_1||) H_1/||H_1||, ..., ln(||H_L||) H_L/||H_L||)``.

    ``ln`` is a conventional LayerNorm; for each ``l > 0`` type it normalises that type's per-channel
    norms across its channels (``vector_mode="layer"``, the paper) or only divides by their RMS
    (``"rms"``, Equiformer-style, which keeps the norms positive and their ratios), or leaves them
    (``"none"``: only the learned per-channel scale). Norms use ``sqrt(|x|^2 + eps)``,
    so a zero channel gives 0 with a finite gradient.

    Shapes: ``(..., irreps.dim) -> (..., irreps.dim)``.
    """

    def __init__(self, irreps: o3.Irreps, *, eps: float = 1e-6, affine: bool = True, vector_mode: str = "layer"):
        super().__init__(irreps)
        if vector_mode not in ("layer", "rms", "none"):
            raise ValueError(f"vector_mode: expected 'layer', 'rms' or 'none', got {vector_mode!r}")
        self.eps = eps
        self.vector_mode = vector_mode
        n_s, n_c = self.layout.num_scalar, self.layout.num_channels
        self.scalar_weight = nn.Parameter(torch.ones(n_s)) if affine and n_s else None
        self.scalar_bias = nn.Parameter(torch.zeros(n_s)) if affine and n_s else None
        self.vector_weight = nn.Parameter(torch.ones(n_c)) if affine and n_c else None
        self.vector_bias = nn.Parameter(torch.zeros(n_c)) if affine and n_c and vector_mode == "layer" else None
        counts = self.layout.group_sum.sum(0).clamp(min=1.0)
        self.register_buffer("group_mean", self.layout.group_sum / counts, persistent=False)  # (n_c, n_groups)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scalars, vectors = self.split(x)
        if self.layout.num_scalar:
            scalars = F.layer_norm(scalars, (self.layout.num_scalar,), self.scalar_weight, self.scalar_bias, self.eps)
        if self.layout.num_channels and self.vector_mode == "none":
            if self.vector_weight is not None:
                vectors = vectors * self.per_entry(self.vector_weight.to(x.dtype))
        elif self.layout.num_channels:
            norms = torch.sqrt(self.channel_dot(vectors, vectors) + self.eps)  # (..., n_c)
            mean_of_group = self.group_mean.to(x.dtype)
            if self.vector_mode == "layer":
                mean = (norms @ mean_of_group).index_select(-1, self.group_of_channel)
                centred = norms - mean
                var = ((centred * centred) @ mean_of_group).index_select(-1, self.group_of_channel)
                new_norms = centred * torch.rsqrt(var + self.eps)
            else:
                ms = ((norms * norms) @ mean_of_group).index_select(-1, self.group_of_channel)
                new_norms = norms * torch.rsqrt(ms + self.eps)
            if self.vector_weight is not None:
                new_norms = new_norms * self.vector_weight
            if self.vector_bias is not None:
                new_norms = new_norms + self.vector_bias
            vectors = vectors * self.per_entry(new_norms / norms)
        return self.merge(scalars, vectors)

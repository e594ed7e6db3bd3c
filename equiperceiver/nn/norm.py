"""Equivariant layer norm (paper appendix): LayerNorm on scalars, LayerNorm of per-channel norms for l > 0."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.nn import kernels
from equiperceiver.nn.layout_module import LayoutModule


class EquivariantLayerNorm(LayoutModule):
    """``LN(H) = (ln(H_0), ln(||H_1||) H_1/||H_1||, ..., ln(||H_L||) H_L/||H_L||)``.

    ``ln`` is a conventional LayerNorm; for each ``l > 0`` type it normalises that type's per-channel
    norms across its channels (``vector_mode="layer"``, the paper) or only divides by their RMS
    (``"rms"``, Equiformer-style, which keeps the norms positive and their ratios), or leaves them
    (``"none"``: only the learned per-channel scale). Norms use ``sqrt(|x|^2 + eps)``,
    so a zero channel gives 0 with a finite gradient.

    Shapes: ``(..., irreps.dim) -> (..., irreps.dim)``, in e3nn's layout or (``component_major``) the
    component-major one (:func:`~equiperceiver.nn.irreps_layout.component_major_order`). On CPU in float32
    and float64 it runs as one fused op forward and one backward (``torch.ops.equiperceiver.layer_norm``,
    :mod:`equiperceiver.nn.kernels`); the code below is the reference.
    """

    def __init__(
        self,
        irreps: o3.Irreps,
        *,
        eps: float = 1e-6,
        affine: bool = True,
        vector_mode: str = "layer",
        component_major: bool = False,
    ):
        super().__init__(irreps, component_major=component_major)
        if vector_mode not in ("layer", "rms", "none"):
            raise ValueError(f"vector_mode: expected 'layer', 'rms' or 'none', got {vector_mode!r}")
        self.eps = eps
        self.vector_mode = vector_mode
        self.kernel_mode = kernels.ops.NORM_MODES[vector_mode]
        n_s, n_c = self.layout.num_scalar, self.layout.num_channels
        self.scalar_weight = nn.Parameter(torch.ones(n_s)) if affine and n_s else None
        self.scalar_bias = nn.Parameter(torch.zeros(n_s)) if affine and n_s else None
        self.vector_weight = nn.Parameter(torch.ones(n_c)) if affine and n_c else None
        self.vector_bias = (
            nn.Parameter(torch.zeros(n_c)) if affine and n_c and vector_mode == "layer" else None
        )
        group_mean = self.layout.group_sum / self.group_count  # (n_c, n_groups)
        # (n_c, n_c): per channel, the mean over its type's channels (mean and broadcast in one product)
        average = group_mean @ self.layout.group_sum.T
        self.register_buffer("group_average", average, persistent=False)
        # (n_c, n_c): per channel, minus that mean (``norms @ group_centre`` centres in one product)
        self.register_buffer("group_centre", torch.eye(n_c) - average, persistent=False)
        self.register_buffer("eps_row", torch.full((n_c,), float(eps)), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        params = (self.scalar_weight, self.scalar_bias, self.vector_weight, self.vector_bias)
        if kernels.fused(x, *params):
            self.check_input(x)
            rows = x.reshape(-1, x.shape[-1])
            y = kernels.ops.layer_norm(rows, self.kernel_layout(), *params, float(self.eps), self.kernel_mode)
            return y.view(*lead, x.shape[-1])
        scalars, vectors = self.split_rows(x)  # eps enters the products as their bias
        if self.layout.num_scalar:
            scalars = F.layer_norm(
                scalars, (self.layout.num_scalar,), self.scalar_weight, self.scalar_bias, self.eps
            )
        if self.layout.num_channels and self.vector_mode == "none":
            if self.vector_weight is not None:
                vectors = vectors * self.per_entry(self.vector_weight.to(x.dtype))
        elif self.layout.num_channels:
            eps, average = self.eps_row.to(x.dtype), self.group_average.to(x.dtype)
            norms = torch.sqrt(self.channel_dot(vectors, vectors, plus=eps))  # (rows, n_c)
            if self.vector_mode == "layer":
                norms_out = norms @ self.group_centre.to(x.dtype)
            else:
                norms_out = norms
            norms_out = norms_out * torch.rsqrt(torch.addmm(eps, norms_out * norms_out, average))
            if self.vector_bias is not None:
                norms_out = torch.addcmul(self.vector_bias, norms_out, self.vector_weight)
            elif self.vector_weight is not None:
                norms_out = norms_out * self.vector_weight
            vectors = vectors * self.per_entry(norms_out / norms)
        return self.merge(scalars, vectors).view(*lead, x.shape[-1])

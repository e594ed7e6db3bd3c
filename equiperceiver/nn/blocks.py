"""Equivariant transformer blocks: pre-norm attention + equivariant MLP, with residuals."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.nn.activation import build_activation
from equiperceiver.nn.attention import EquivariantAttention
from equiperceiver.nn.linear import EquivariantLinear
from equiperceiver.nn.norm import EquivariantLayerNorm


def scale_irreps(irreps: o3.Irreps, factor: int) -> o3.Irreps:
    return o3.Irreps([(mul * factor, ir) for mul, ir in o3.Irreps(irreps)])


class EquivariantMLP(nn.Module):
    """``Lin -> nonlinearity -> Lin`` with hidden irreps ``mlp_ratio x irreps``; ``(..., irreps.dim)`` in and
    out, in e3nn's layout or (``component_major``) the component-major one, throughout."""

    def __init__(
        self,
        irreps: o3.Irreps,
        *,
        mlp_ratio: int = 1,
        nonlinearity: str = "vector_neuron",
        activation: str = "gelu",
        irreps_out: o3.Irreps | None = None,
        component_major: bool = False,
    ):
        super().__init__()
        self.irreps_in = o3.Irreps(irreps)
        self.irreps_out = o3.Irreps(irreps_out) if irreps_out is not None else self.irreps_in
        hidden = scale_irreps(self.irreps_in, mlp_ratio)
        self.fc1 = EquivariantLinear(self.irreps_in, hidden)
        self.act = build_activation(
            hidden, kind=nonlinearity, activation=activation, component_major=component_major
        )
        self.fc2 = EquivariantLinear(hidden, self.irreps_out)
        self.layout = "component" if component_major else "e3nn"
        if component_major:
            self.fc1.add_component_major_layout()
            self.fc2.add_component_major_layout()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x, self.layout)), self.layout)


class EquivariantAttentionBlock(nn.Module):
    """``x = x + Attn(LN(x), LN(ctx)); x = x + MLP(LN(x))`` on irrep-typed tokens.

    Self-attention when ``irreps_context`` is None, else cross-attention from ``x`` (queries,
    ``irreps``) to ``context`` (``irreps_context``). ``irreps_qk`` defaults to the types both sides
    share, with the query side's multiplicities. ``context_norm_mode`` (default ``norm_mode``) is the
    context tokens' vector norm mode. Shapes: ``x (B, N, irreps.dim)``,
    ``context (B, M, irreps_context.dim)`` -> ``(B, N, irreps.dim)``; ``x`` and the result in the
    component-major layout with ``component_major`` (the context in e3nn's).
    """

    def __init__(
        self,
        irreps: o3.Irreps,
        *,
        num_heads: int,
        irreps_context: o3.Irreps | None = None,
        irreps_qk: o3.Irreps | None = None,
        mlp_ratio: int = 1,
        nonlinearity: str = "vector_neuron",
        activation: str = "gelu",
        norm_mode: str = "layer",
        context_norm_mode: str | None = None,
        component_major: bool = False,
    ):
        super().__init__()
        self.irreps_in = self.irreps_out = o3.Irreps(irreps)
        self.irreps_context = o3.Irreps(irreps_context) if irreps_context is not None else None
        if irreps_qk is None:
            ctx_types = {ir for _, ir in (self.irreps_context or self.irreps_in)}
            irreps_qk = o3.Irreps([(m, ir) for m, ir in self.irreps_in if ir in ctx_types])
        self.norm_q = EquivariantLayerNorm(
            self.irreps_in, vector_mode=norm_mode, component_major=component_major
        )
        self.norm_kv = (
            EquivariantLayerNorm(self.irreps_context, vector_mode=context_norm_mode or norm_mode)
            if self.irreps_context is not None
            else None
        )
        self.attn = EquivariantAttention(
            irreps_query=self.irreps_in,
            irreps_key=self.irreps_context,
            irreps_qk=irreps_qk,
            irreps_out=self.irreps_in,
            num_heads=num_heads,
            component_major=component_major,
        )
        self.norm_mlp = EquivariantLayerNorm(
            self.irreps_in, vector_mode=norm_mode, component_major=component_major
        )
        self.mlp = EquivariantMLP(
            self.irreps_in,
            mlp_ratio=mlp_ratio,
            nonlinearity=nonlinearity,
            activation=activation,
            component_major=component_major,
        )

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        q = self.norm_q(x)
        kv = None if self.norm_kv is None else self.norm_kv(context)
        x = x + self.attn(q, kv, key_mask)
        return x + self.mlp(self.norm_mlp(x))

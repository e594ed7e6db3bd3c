"""Equivariant nonlinearities: the paper's vector-neuron-style layer, and e3nn's ``Gate``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from e3nn import nn as e3nn_nn
from e3nn import o3
from torch import nn

from equiperceiver.nn import kernels
from equiperceiver.nn.irreps_layout import ComponentMajor
from equiperceiver.nn.layout_module import LayoutModule
from equiperceiver.nn.linear import EquivariantLinear

ACTIVATIONS = {"relu": F.relu, "gelu": F.gelu, "silu": F.silu, "leaky_relu": F.leaky_relu, "tanh": torch.tanh}


def activation_fn(name: str):
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"activation: expected one of {sorted(ACTIVATIONS)}, got {name!r}") from None


class EquivariantActivation(LayoutModule):
    """Paper appendix, "Equivariant Nonlinear Layer" (vector-neuron style).

    A direction ``H' = Linear(H)`` is learned for every ``l > 0`` channel; with ``p`` the per-channel
    inner product and ``d = H'/||H'||``:  ``H_0 -> a(H_0)`` and ``H_l -> H_l + (a(p) - p) d``.

    ``projection="unit"`` (default) uses ``p = <H, d>`` (the component of ``H`` along ``d``, as in
    Vector Neurons: with ReLU it removes a negative component and keeps the layer positively
    homogeneous); ``projection="paper"`` uses ``p = <H, H'>`` exactly as the appendix writes it.
    Shapes: ``(..., irreps.dim) -> (..., irreps.dim)``, in e3nn's layout or (``component_major``) the
    component-major one. On CPU in float32 and float64 everything after the direction's linear runs as one
    fused op forward and one backward (``torch.ops.equiperceiver.vector_neuron``,
    :mod:`equiperceiver.nn.kernels`); the code below is the reference.
    """

    def __init__(
        self,
        irreps: o3.Irreps,
        *,
        activation: str = "gelu",
        projection: str = "unit",
        eps: float = 1e-6,
        component_major: bool = False,
    ):
        super().__init__(irreps, component_major=component_major)
        if projection not in ("unit", "paper"):
            raise ValueError(f"projection: expected 'unit' or 'paper', got {projection!r}")
        self.act = activation_fn(activation)
        self.activation, self.projection, self.eps = activation, projection, eps
        self.kernel_kind = kernels.ops.ACTIVATIONS.get(activation)  # (every ACTIVATIONS entry has one)
        self.direction = (
            EquivariantLinear(self.layout.irreps_vector, self.layout.irreps_vector, bias=False)
            if self.layout.num_channels
            else None
        )
        self.direction_layout = "component" if component_major else "e3nn"
        if component_major and self.direction is not None:
            self.direction.add_component_major_layout()
        self.register_buffer("eps_row", torch.full((self.layout.num_channels,), float(eps)), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        scalars, vectors = self.split_rows(x)  # eps enters the products as their bias
        direction = None if self.direction is None else self.direction(vectors, self.direction_layout)
        if direction is not None and self.kernel_kind is not None and kernels.fused(x, direction):
            rows = x.reshape(-1, x.shape[-1])
            unit = self.projection == "unit"
            y = kernels.ops.vector_neuron(
                rows, direction, self.kernel_layout(), float(self.eps), self.kernel_kind, unit
            )
            return y.view(*lead, x.shape[-1])
        if self.layout.num_scalar:
            scalars = self.act(scalars)
        if direction is not None:
            inv_norm = torch.rsqrt(self.channel_dot(direction, direction, plus=self.eps_row))
            p = self.channel_dot(vectors, direction)
            if self.projection == "unit":
                p = p * inv_norm
            vectors = torch.addcmul(vectors, self.per_entry((self.act(p) - p) * inv_norm), direction)
        return self.merge(scalars, vectors).view(*lead, x.shape[-1])


class GateActivation(nn.Module):
    """e3nn ``Gate``: scalars through ``a``, each ``l > 0`` channel scaled by ``sigmoid`` of a learned scalar
    gate.

    A linear map first produces the gate scalars from the input, so ``irreps_out == irreps_in``.
    ``component_major``: inputs and outputs in the component-major layout (converted around e3nn's layer).
    """

    def __init__(self, irreps: o3.Irreps, *, activation: str = "gelu", component_major: bool = False):
        super().__init__()
        self.irreps_in = self.irreps_out = o3.Irreps(irreps)
        scalars = o3.Irreps([(m, ir) for m, ir in self.irreps_in if ir.l == 0])
        gated = o3.Irreps([(m, ir) for m, ir in self.irreps_in if ir.l > 0])
        gates = o3.Irreps([(gated.num_irreps, "0e")]) if gated.num_irreps else o3.Irreps("")
        act = activation_fn(activation)
        self.gate = e3nn_nn.Gate(scalars, [act] * len(scalars), gates, [torch.sigmoid] * len(gates), gated)
        self.pre = EquivariantLinear(self.irreps_in, self.gate.irreps_in)
        self.convert = ComponentMajor(self.irreps_in) if component_major else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.convert is None:
            return self.gate(self.pre(x))
        return self.convert.to_component_major(self.gate(self.pre(self.convert.to_e3nn(x))))


def build_activation(
    irreps: o3.Irreps, *, kind: str = "vector_neuron", activation: str = "gelu", component_major: bool = False
) -> nn.Module:
    """``kind``: ``"vector_neuron"`` (the paper's layer) or ``"gate"`` (e3nn ``Gate``)."""
    if kind == "vector_neuron":
        return EquivariantActivation(irreps, activation=activation, component_major=component_major)
    if kind == "gate":
        return GateActivation(irreps, activation=activation, component_major=component_major)
    raise ValueError(f"nonlinearity kind: expected 'vector_neuron' or 'gate', got {kind!r}")

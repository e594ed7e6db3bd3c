"""Rotation-equivariant layers on irrep-typed features ``(..., irreps.dim)`` (e3nn layout).

Every module exposes ``irreps_in`` / ``irreps_out``.
"""

from equiperceiver.nn.activation import EquivariantActivation, GateActivation, build_activation
from equiperceiver.nn.attention import EquivariantAttention
from equiperceiver.nn.blocks import EquivariantAttentionBlock, EquivariantMLP
from equiperceiver.nn.conventional import AttentionBlock
from equiperceiver.nn.irreps_layout import IrrepsLayout, check_irreps, head_major_permutation
from equiperceiver.nn.linear import EquivariantLinear
from equiperceiver.nn.norm import EquivariantLayerNorm

__all__ = [
    "AttentionBlock",
    "EquivariantActivation",
    "EquivariantAttention",
    "EquivariantAttentionBlock",
    "EquivariantLayerNorm",
    "EquivariantLinear",
    "EquivariantMLP",
    "GateActivation",
    "IrrepsLayout",
    "build_activation",
    "check_irreps",
    "head_major_permutation",
]

"""Features whose last dimension does not match their irreps are rejected with a clear message."""

import pytest
import torch

from equiperceiver.nn import EquivariantAttention, EquivariantLayerNorm, EquivariantLinear


def test_wrong_feature_dim_is_a_value_error():
    ln = EquivariantLayerNorm("8x0e+2x1o")
    with pytest.raises(
        ValueError, match=r"expected last dimension 14 for irreps 8x0e\+2x1o, got shape \(3, 13\)"
    ):
        ln(torch.randn(3, 13))
    lin = EquivariantLinear("8x0e+2x1o", "4x0e")
    with pytest.raises(ValueError, match="EquivariantLinear input"):
        lin(torch.randn(3, 15))
    attn = EquivariantAttention(
        irreps_query="8x0e+2x1o", irreps_qk="8x0e+2x1o", irreps_out="8x0e+2x1o", num_heads=2
    )
    with pytest.raises(ValueError, match="attention query input"):
        attn(torch.randn(1, 3, 12))

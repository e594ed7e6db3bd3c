"""The component-major layout (each irreps block stored ``(2l+1, mul)``): same layers, same function."""

import pytest
import torch
from e3nn import o3

from equiperceiver.nn import EquivariantAttentionBlock, EquivariantLinear
from equiperceiver.nn.irreps_layout import ComponentMajor, component_major_order
from equiperceiver.nn.linear import BlockOrder

IRREPS = o3.Irreps("8x0e+4x1o+4x2e+4x4e")
TOKENS = o3.Irreps("6x0e+2x1o+2x2e+2x4e")


def test_conversion_is_the_component_major_permutation_and_round_trips(float64):
    irreps = o3.Irreps("3x0e+2x1o+1x2e+4x2e+0x1o")
    convert, order = ComponentMajor(irreps), component_major_order(irreps)
    x = irreps.randn(2, 5, -1)
    assert torch.equal(convert.to_component_major(x), x[..., order])
    assert torch.equal(convert.to_e3nn(x[..., order]), x)
    assert not torch.equal(order, torch.arange(irreps.dim))


@pytest.mark.parametrize("mode", ["dense", "per_type"])
def test_linear_in_component_major_layout_equals_e3nn(mode, float64):
    lin = EquivariantLinear(IRREPS, "4x0e+6x1o+2x2e+3x4e", mode=mode)
    p_in, p_out = component_major_order(lin.irreps_in), component_major_order(lin.irreps_out)
    lin.add_component_major_layout()
    assert lin.block_orders["component"] == (
        BlockOrder(1, [0, 1, 2, 3], True),
        BlockOrder(1, [0, 1, 2, 3], True),
    )
    x = lin.irreps_in.randn(3, -1, requires_grad=True)
    out, ref = lin(x[:, p_in], "component"), lin.linear(x)[:, p_out]
    assert (out - ref).abs().max() <= 1e-12
    g = torch.randn_like(out)
    params = [x, lin.linear.weight, lin.linear.bias]
    for a, b in zip(torch.autograd.grad(out, params, g), torch.autograd.grad(ref, params, g)):
        assert (a - b).abs().max() <= 1e-12


@pytest.mark.parametrize("nonlinearity, mlp_ratio", [("vector_neuron", 1), ("vector_neuron", 2), ("gate", 1)])
@pytest.mark.parametrize("cross", [False, True])
def test_attention_block_in_component_major_layout_is_the_same_function(
    cross, nonlinearity, mlp_ratio, float64
):
    """Built with ``component_major`` and given the same parameters, a block maps component-major latents to
    exactly the component-major result of the e3nn-layout block (values and every gradient)."""
    kw = dict(
        num_heads=2, nonlinearity=nonlinearity, mlp_ratio=mlp_ratio, irreps_context=TOKENS if cross else None
    )
    torch.manual_seed(0)
    e3nn_block = EquivariantAttentionBlock(IRREPS, **kw)
    block = EquivariantAttentionBlock(IRREPS, component_major=True, **kw)
    block.load_state_dict(e3nn_block.state_dict())
    with torch.no_grad():  # away from the identity initialisation of the norms
        for p in block.parameters():
            p.add_(0.3 * torch.randn_like(p))
    e3nn_block.load_state_dict(block.state_dict())
    convert = ComponentMajor(IRREPS)
    x = IRREPS.randn(2, 5, -1, requires_grad=True)
    context = TOKENS.randn(2, 7, -1, requires_grad=True) if cross else None
    out = convert.to_e3nn(block(convert.to_component_major(x), context))
    ref = e3nn_block(x, context)
    assert (out - ref).abs().max() <= 1e-12
    g = torch.randn_like(out)
    inputs = [x] + ([context] if cross else [])
    grads = torch.autograd.grad(out, inputs + list(block.parameters()), g)
    refs = torch.autograd.grad(ref, inputs + list(e3nn_block.parameters()), g)
    for a, b in zip(grads, refs):
        assert (a - b).abs().max() <= 1e-10

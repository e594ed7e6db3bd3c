"""EquivariantLinear layers of one shape share e3nn's generated contraction but nothing else; their
parameters are drawn exactly as ``o3.Linear``'s constructor draws them."""

import copy

import torch
from e3nn import o3

from equiperceiver.nn.linear import EquivariantLinear, e3nn_linear

IRREPS = o3.Irreps("8x0e+4x1o+2x2e")


def test_parameters_and_random_stream_match_e3nn():
    biases = [True, False, False]
    torch.manual_seed(3)
    ours = [e3nn_linear(IRREPS, IRREPS, biases) for _ in range(2)]
    after_ours = torch.randn(4)
    torch.manual_seed(3)
    theirs = [o3.Linear(IRREPS, IRREPS, biases=biases) for _ in range(2)]
    after_theirs = torch.randn(4)
    assert torch.equal(after_ours, after_theirs)
    x = torch.randn(5, IRREPS.dim)
    for a, b in zip(ours, theirs):
        assert a.state_dict().keys() == b.state_dict().keys()
        assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())
        torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)


def test_layers_share_only_the_generated_code():
    first, second = (
        EquivariantLinear(IRREPS, IRREPS, mode="per_type"),
        EquivariantLinear(IRREPS, IRREPS, mode="per_type"),
    )
    assert first.linear._compiled_main is second.linear._compiled_main
    assert first.linear.weight.data_ptr() != second.linear.weight.data_ptr()
    x = torch.randn(3, IRREPS.dim)
    first(x).square().sum().backward()
    assert first.linear.weight.grad is not None and second.linear.weight.grad is None
    with torch.no_grad():
        second.linear.weight.zero_()
    assert first(x).abs().sum() > 0 and second(x)[..., 8:].abs().sum() == 0
    # e3nn's pickling path still works on a shared layer: a copy computes what the layer does, bit for bit,
    # and in float64 what e3nn's own contraction of the same weights gives, at float64's tolerances
    torch.testing.assert_close(copy.deepcopy(first)(x), first(x), rtol=0, atol=0)
    clone = copy.deepcopy(first).double()
    torch.testing.assert_close(clone(x.double()), clone.linear(x.double()))


def test_layers_follow_the_default_dtype(float64):
    layer = EquivariantLinear(IRREPS, IRREPS)
    assert layer.linear.weight.dtype == torch.float64 and layer.linear.output_mask.dtype == torch.float64

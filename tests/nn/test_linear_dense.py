"""The dense block-diagonal EquivariantLinear equals e3nn's o3.Linear and stays equivariant."""

import pytest
import torch
from e3nn import o3

from equiperceiver.nn import EquivariantAttention, EquivariantLinear
from equiperceiver.nn.irreps_layout import ColumnPermutation, head_major_permutation
from equiperceiver.nn.linear import BlockOrder, block_order
from equiperceiver.testing import rotation_equivariance_error

# (irreps_in, irreps_out): types missing on either side, repeated (unsimplified) types, no path at all
PAIRS = {
    "missing_types_both_sides": ("8x0e+4x1o+3x2e+2x8e", "5x0e+4x1o+2x3o+3x8e"),
    "no_scalar_in": ("4x1o+2x2e", "6x0e+3x1o+2x2e"),
    "no_scalar_out": ("6x0e+3x1o+2x4e", "2x1o+5x4e"),
    "unsimplified": ("3x0e+2x1o+1x0e+1x1o", "2x1o+4x0e+1x1o"),
    "no_path": ("5x0e+1x4e", "2x1o"),
}


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_dense_equals_e3nn_linear(name, float64):
    irreps_in, irreps_out = PAIRS[name]
    lin = EquivariantLinear(irreps_in, irreps_out, mode="dense")
    with torch.no_grad():
        lin.linear.weight.normal_()
        if lin.linear.bias_numel:
            lin.linear.bias.normal_()
    x = lin.irreps_in.randn(3, 7, -1)
    ref = lin.linear(x)  # e3nn's own contraction, same parameters
    assert (lin(x) - ref).abs().max() <= 1e-12
    lin.mode = "per_type"
    assert (lin(x) - ref).abs().max() <= 1e-12


@pytest.mark.parametrize("mode", ["dense", "per_type"])
@pytest.mark.parametrize("name", ["missing_types_both_sides", "unsimplified"])
def test_gradients_equal_e3nn(mode, name, float64):
    irreps_in, irreps_out = PAIRS[name]
    lin = EquivariantLinear(irreps_in, irreps_out, mode=mode)
    x = lin.irreps_in.randn(5, -1, requires_grad=True)
    grads = torch.autograd.grad(lin(x).square().sum(), [x, lin.linear.weight, lin.linear.bias])
    refs = torch.autograd.grad(lin.linear(x).square().sum(), [x, lin.linear.weight, lin.linear.bias])
    for g, r in zip(grads, refs):
        assert (g - r).abs().max() <= 1e-12


@pytest.mark.parametrize("mode", ["dense", "per_type"])
def test_permuted_layouts_equal_permuted_e3nn(mode, float64):
    lin = EquivariantLinear("8x0e+4x1o+2x2e", "6x0e+2x1o+4x2e", mode=mode)
    p_in, p_out = torch.randperm(lin.irreps_in.dim), torch.randperm(lin.irreps_out.dim)
    lin.add_layout("shuffled", input_order=p_in, output_order=p_out)
    x = lin.irreps_in.randn(4, -1)
    assert (lin(x[:, p_in], "shuffled") - lin.linear(x)[:, p_out]).abs().max() <= 1e-12
    with pytest.raises(ValueError, match="unknown layout"):
        lin(x, "missing")
    with pytest.raises(ValueError, match="permutation"):
        lin.add_layout("bad", input_order=torch.zeros(lin.irreps_in.dim, dtype=torch.long))


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_dense_linear_is_equivariant(name, float64):
    lin = EquivariantLinear(*PAIRS[name], mode="dense")
    err = rotation_equivariance_error(
        lin, lin.irreps_in, lin.irreps_out, batch_shape=(9,), dtype=torch.float64
    )
    assert err <= 1e-10


def _head_major_layouts(lin: EquivariantLinear, heads: int) -> None:
    lin.add_layout("heads_out", output_order=head_major_permutation(lin.irreps_out, heads))
    lin.add_layout("heads_in", input_order=head_major_permutation(lin.irreps_in, heads))
    lin.add_layout(
        "heads_both",
        input_order=head_major_permutation(lin.irreps_in, heads),
        output_order=head_major_permutation(lin.irreps_out, heads),
    )


@pytest.mark.parametrize("layout", ["heads_out", "heads_in", "heads_both"])
def test_per_type_reads_and_writes_head_major_layouts_directly(layout, float64):
    """Grouped (head-major) orders are read and written by the per-type products themselves (no reordering
    pass); values and gradients equal e3nn's contraction with the columns permuted."""
    lin = EquivariantLinear("8x0e+4x1o+4x2e+4x0e", "4x1o+8x0e+8x4e", mode="per_type")
    _head_major_layouts(lin, 4)
    p_in = (
        head_major_permutation(lin.irreps_in, 4) if layout != "heads_out" else torch.arange(lin.irreps_in.dim)
    )
    p_out = (
        head_major_permutation(lin.irreps_out, 4)
        if layout != "heads_in"
        else torch.arange(lin.irreps_out.dim)
    )
    assert all(side is not None for side in lin.block_orders[layout])
    with torch.no_grad():
        lin.linear.bias.normal_()
    x = lin.irreps_in.randn(2, 3, -1, requires_grad=True)
    out = lin(x[..., p_in], layout)
    ref = lin.linear(x)[..., p_out]
    assert (out - ref).abs().max() <= 1e-12
    g = torch.randn_like(out)
    params = [x, lin.linear.weight, lin.linear.bias]
    for a, b in zip(torch.autograd.grad(out, params, g), torch.autograd.grad(ref, params, g)):
        assert (a - b).abs().max() <= 1e-12


def test_per_type_falls_back_to_reordering_for_other_permutations():
    lin = EquivariantLinear("8x0e+4x1o", "4x0e+4x1o", mode="per_type")
    lin.add_layout("shuffled", output_order=torch.randperm(lin.irreps_out.dim))
    assert lin.block_orders["shuffled"] == (BlockOrder(1, [0, 1]), None)
    assert block_order(head_major_permutation(lin.irreps_out, 4), lin.irreps_out) == BlockOrder(4, [0, 1])


@pytest.mark.parametrize("mode", ["dense", "per_type"])
def test_autocast_runs_both_modes_in_bfloat16(mode):
    lin = EquivariantLinear("16x0e+8x1o+4x2e", "16x0e+8x1o+4x2e", mode=mode)
    x = lin.irreps_in.randn(32, -1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = lin(x)
    assert out.dtype == torch.bfloat16
    ref = lin(x)
    assert (out.float() - ref).abs().max() <= 0.05 * ref.abs().max()


def test_auto_mode_picks_dense_for_few_rows_and_per_type_for_many():
    lin = EquivariantLinear("64x0e+16x1o+8x2e+8x4e+8x8e", "64x0e+16x1o+8x2e+8x4e+8x8e")
    # e3nn's layout: with the fused per-type products the crossover is at about 75 rows
    assert lin.use_dense(16) and not lin.use_dense(128) and not lin.use_dense(100_000)


def test_attention_is_the_same_in_both_modes(float64):
    kw = dict(
        irreps_query="16x0e+8x1o+4x2e", irreps_qk="16x0e+8x1o+4x2e", irreps_out="16x0e+8x1o+4x2e", num_heads=4
    )
    attn = EquivariantAttention(**kw)
    x = attn.irreps_query.randn(2, 6, -1)
    dense = attn(x)
    for module in attn.modules():
        if isinstance(module, EquivariantLinear):
            module.mode = "per_type"
    assert (attn(x) - dense).abs().max() <= 1e-12


def test_bad_mode_is_an_error():
    with pytest.raises(ValueError, match="mode"):
        EquivariantLinear("2x0e", "2x0e", mode="fast")


def _fused_qkv_heads() -> torch.Tensor:
    """The output order of a self-attention's fused Q/K/V projection in head-major layout."""
    irreps = o3.Irreps("8x0e+4x1o+4x2e")
    attn = EquivariantAttention(irreps_query=irreps, irreps_qk=irreps, irreps_out=irreps, num_heads=4)
    heads = head_major_permutation(irreps, 4)
    return torch.cat([attn.qkv.part_index(i)[heads] for i in range(3)])


PERMUTATIONS = {  # name: (permutation, whether it is T blocks of interleaved rows)
    "head_major": (head_major_permutation(o3.Irreps("64x0e+16x1o+8x2e+8x4e+8x8e"), 8), True),
    "head_major_unsorted_types": (head_major_permutation(o3.Irreps("4x1o+4x0e"), 4), True),
    "fused_qkv_heads": (_fused_qkv_heads(), True),
    "two_swapped_runs": (torch.tensor([2, 3, 0, 1, 4, 5]), False),
    "random": (torch.randperm(40, generator=torch.Generator().manual_seed(0)), False),
}


@pytest.mark.parametrize("name", sorted(PERMUTATIONS))
def test_column_permutation_equals_indexing(name, float64):
    """Interleaved blocks (head-major orders) take the views-and-one-cat path; other permutations split into
    runs; both equal indexing, forward and backward, exactly."""
    perm, interleaved = PERMUTATIONS[name]
    cp = ColumnPermutation(perm)
    assert (cp.blocks is not None) == interleaved
    x = torch.randn(3, 2, perm.numel(), requires_grad=True)
    out = cp(x)
    assert torch.equal(out, x[..., perm])
    g = torch.randn_like(out)
    assert torch.equal(torch.autograd.grad(out, x, g)[0], torch.autograd.grad(x[..., perm], x, g)[0])

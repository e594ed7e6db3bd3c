"""Every equivariant layer commutes with rotations; plain layers on the same flat features do not."""

import pytest
import torch
from e3nn import o3
from e3nn.util.test import assert_equivariant

from equiperceiver.nn import (
    AttentionBlock,
    EquivariantActivation,
    EquivariantAttention,
    EquivariantAttentionBlock,
    EquivariantLayerNorm,
    EquivariantLinear,
    EquivariantMLP,
    GateActivation,
)
from equiperceiver.testing import rotation_equivariance_error

HIDDEN = o3.Irreps("32x0e+16x1o+8x2e+8x3o+4x4e")
TOKENS = o3.Irreps("24x0e+2x1o+2x2e+2x4e+2x8e")

LAYERS = {
    "linear": lambda: EquivariantLinear(HIDDEN, o3.Irreps("8x0e+4x1o+4x2e+4x4e")),
    "linear_mixed_types": lambda: EquivariantLinear(TOKENS, HIDDEN),
    "layer_norm": lambda: EquivariantLayerNorm(HIDDEN),
    "layer_norm_rms": lambda: EquivariantLayerNorm(HIDDEN, vector_mode="rms"),
    "vector_neuron": lambda: EquivariantActivation(HIDDEN),
    "vector_neuron_paper": lambda: EquivariantActivation(HIDDEN, projection="paper", activation="relu"),
    "gate": lambda: GateActivation(HIDDEN),
    "mlp": lambda: EquivariantMLP(HIDDEN, mlp_ratio=2),
    "self_attention": lambda: EquivariantAttention(
        irreps_query=HIDDEN, irreps_qk=HIDDEN, irreps_out=HIDDEN, num_heads=4
    ),
    "self_attention_block": lambda: EquivariantAttentionBlock(HIDDEN, num_heads=4),
    "self_attention_block_gate": lambda: EquivariantAttentionBlock(HIDDEN, num_heads=4, nonlinearity="gate"),
}


def _as_func(module, irreps_in):
    if isinstance(module, (EquivariantAttention, EquivariantAttentionBlock)):
        return lambda x: module(x.reshape(4, 7, irreps_in.dim)).reshape(28, -1)
    return module


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_layer_is_rotation_equivariant(name, dtype, tol):
    module = LAYERS[name]().to(dtype)
    err = rotation_equivariance_error(
        _as_func(module, module.irreps_in),
        module.irreps_in,
        module.irreps_out,
        batch_shape=(28,),
        dtype=dtype,
    )
    assert err <= tol, f"{name}: relative equivariance error {err:.3g} > {tol:g}"


@pytest.mark.parametrize("name", ["linear", "layer_norm", "vector_neuron", "gate", "mlp"])
def test_layer_passes_e3nn_assert_equivariant(name, float64):
    module = LAYERS[name]()
    errors = assert_equivariant(
        module, irreps_in=[module.irreps_in], irreps_out=[module.irreps_out], tolerance=1e-10
    )
    assert max(float(e.abs().max()) for e in errors.values()) <= 1e-10


def test_cross_attention_between_different_irreps(dtype, tol):
    block = EquivariantAttentionBlock(HIDDEN, num_heads=1, irreps_context=TOKENS).to(dtype)
    assert block.attn.irreps_qk == o3.Irreps("32x0e+16x1o+8x2e+4x4e")  # the types both sides share
    worst = 0.0
    for _ in range(3):
        x, ctx = HIDDEN.randn(2, 5, -1), TOKENS.randn(2, 11, -1)
        g = o3.rand_matrix()
        dh, dt = HIDDEN.D_from_matrix(g), TOKENS.D_from_matrix(g)
        ref = block(x, ctx) @ dh.T
        out = block(x @ dh.T, ctx @ dt.T)
        worst = max(worst, float((ref - out).abs().max().detach() / ref.abs().max().detach()))
    assert worst <= tol


def test_decoder_variant_attention_without_scalar_qk(dtype, tol):
    """Q and K without type 0 (the paper's EquiDecoder): logits from l >= 1 only, V keeps every type."""
    queries = o3.Irreps("2x1o+2x2e+2x4e+2x8e")
    attn = EquivariantAttention(
        irreps_query=queries,
        irreps_key=HIDDEN,
        irreps_qk=o3.Irreps("4x1o+4x2e+4x4e"),
        irreps_out=HIDDEN,
        num_heads=1,
    ).to(dtype)
    g = o3.rand_matrix()
    dq, dh = queries.D_from_matrix(g), HIDDEN.D_from_matrix(g)
    xq, xk = queries.randn(2, 9, -1), HIDDEN.randn(2, 6, -1)
    ref = attn(xq, xk) @ dh.T
    with torch.no_grad():
        assert float((attn(xq @ dq.T, xk @ dh.T) - ref).abs().max() / ref.abs().max()) <= tol


# ---- negative controls: the same check fails for layers that mix the components of a vector -----

NON_EQUIVARIANT = {
    "nn.Linear": lambda: torch.nn.Linear(HIDDEN.dim, HIDDEN.dim),
    "nn.LayerNorm": lambda: torch.nn.LayerNorm(HIDDEN.dim),
    "elementwise_gelu": lambda: torch.nn.GELU(),
    "conventional_attention_block": lambda: AttentionBlock(HIDDEN.dim, num_heads=1),
}


@pytest.mark.parametrize("name", sorted(NON_EQUIVARIANT))
def test_negative_control_fails_the_same_check(name, dtype):
    module = NON_EQUIVARIANT[name]().to(dtype)
    func = (
        (lambda x: module(x.reshape(4, 7, -1)).reshape(28, -1)) if name.startswith("conventional") else module
    )
    err = rotation_equivariance_error(func, HIDDEN, HIDDEN, batch_shape=(28,), dtype=dtype)
    assert err > 1e-2, f"{name} unexpectedly passed the equivariance check (error {err:.3g})"


def test_layer_norm_is_safe_at_zero_norm(float64):
    ln = EquivariantLayerNorm(HIDDEN)
    act = EquivariantActivation(HIDDEN)
    x = torch.zeros(3, HIDDEN.dim, requires_grad=True)
    y = act(ln(x))
    y.sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(x.grad).all()
    for p in list(ln.parameters()) + list(act.parameters()):
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_layer_norm_matches_the_paper_formula(float64):
    """Scalars: LayerNorm; each l > 0 type: LayerNorm of its per-channel norms times the unit directions."""
    irreps = o3.Irreps("6x0e+5x1o+3x2e")
    ln = EquivariantLayerNorm(irreps, eps=0.0 + 1e-12)
    x = irreps.randn(4, -1)
    out = ln(x)
    s = torch.nn.functional.layer_norm(x[:, :6], (6,), eps=1e-12)
    assert torch.allclose(out[:, :6], s)
    for start, mul, d in [(6, 5, 3), (21, 3, 5)]:
        block = x[:, start : start + mul * d].reshape(4, mul, d)
        norms = block.norm(dim=-1)
        expect = (
            torch.nn.functional.layer_norm(norms, (mul,), eps=1e-12).unsqueeze(-1)
            * block
            / norms.unsqueeze(-1)
        )
        assert torch.allclose(out[:, start : start + mul * d].reshape(4, mul, d), expect, atol=1e-9)


def test_fused_projection_parts_are_independent_equivariant_linears(float64):
    """Each part of a fused projection is an equivariant linear map of the input (checked part by part)."""
    from equiperceiver.nn.linear import FusedEquivariantLinear

    parts = [o3.Irreps("8x0e+4x1o"), o3.Irreps("8x0e+4x1o"), HIDDEN]
    fused = FusedEquivariantLinear(HIDDEN, parts)
    assert fused.irreps_out == o3.Irreps("48x0e+24x1o+8x2e+8x3o+4x4e")
    for i, part in enumerate(parts):
        func = lambda x, i=i: fused(x).index_select(-1, fused.part_index(i))  # noqa: E731
        assert rotation_equivariance_error(func, HIDDEN, part, batch_shape=(9,)) <= 1e-10
    # parts use disjoint output channels
    idx = torch.cat([fused.part_index(i) for i in range(3)])
    assert idx.unique().numel() == idx.numel() == fused.irreps_out.dim


def _per_channel(x: torch.Tensor, irreps: o3.Irreps) -> list[tuple[slice, torch.Tensor]]:
    """Per ``l > 0`` block: its columns and the ``(rows, mul, 2l+1)`` channels."""
    out = []
    for (mul, ir), sl in zip(irreps, irreps.slices()):
        if ir.l > 0:
            out.append((sl, x[:, sl].reshape(x.shape[0], mul, ir.dim)))
    return out


def _assert_same_function(module, reference, x: torch.Tensor) -> None:
    """Values to 1e-12 and gradients (input and every parameter) to 1e-10."""
    out, ref = module(x), reference(x)
    assert (out - ref).abs().max() <= 1e-12
    params = [x] + list(module.parameters())
    g = torch.randn_like(out)
    for a, b in zip(torch.autograd.grad(out, params, g), torch.autograd.grad(ref, params, g)):
        assert (a - b).abs().max() <= 1e-10


@pytest.mark.parametrize("mode", ["layer", "rms", "none"])
def test_layer_norm_modes_match_a_per_block_reference(mode, float64):
    """Every vector mode, with random affine parameters: values and gradients equal a per-block loop."""
    irreps = o3.Irreps("6x0e+5x1o+3x2e+2x4e")
    ln = EquivariantLayerNorm(irreps, eps=1e-3, vector_mode=mode)
    with torch.no_grad():
        for p in ln.parameters():
            p.normal_()
    x = irreps.randn(4, -1, requires_grad=True)

    def reference(x):
        parts = [torch.nn.functional.layer_norm(x[:, :6], (6,), ln.scalar_weight, ln.scalar_bias, 1e-3)]
        first = 0
        for _, block in _per_channel(x, irreps):
            mul = block.shape[1]
            w = ln.vector_weight[first : first + mul]
            norms = torch.sqrt(block.square().sum(-1) + 1e-3)
            if mode == "layer":
                c = norms - norms.mean(-1, keepdim=True)
                new = c / torch.sqrt(c.square().mean(-1, keepdim=True) + 1e-3) * w
                new = new + ln.vector_bias[first : first + mul]
            elif mode == "rms":
                new = norms / torch.sqrt(norms.square().mean(-1, keepdim=True) + 1e-3) * w
            else:
                new = norms * w
            parts.append((block * (new / norms).unsqueeze(-1)).reshape(4, -1))
            first += mul
        return torch.cat(parts, -1)

    _assert_same_function(ln, reference, x)


@pytest.mark.parametrize("projection", ["unit", "paper"])
def test_vector_neuron_matches_a_per_block_reference(projection, float64):
    """``H_l + (a(p) - p) d`` per channel: ``d = H'/|H'|``, ``p = <H, d>`` (unit) or ``<H, H'>`` (paper)."""
    irreps = o3.Irreps("6x0e+5x1o+3x2e+2x4e")
    act = EquivariantActivation(irreps, projection=projection, eps=1e-3)
    x = irreps.randn(4, -1, requires_grad=True)

    def reference(x):
        parts = [torch.nn.functional.gelu(x[:, :6])]
        direction = act.direction(x[:, 6:])
        blocks = zip(_per_channel(x, irreps), _per_channel(direction, act.direction.irreps_out))
        for (_, block), (_, d) in blocks:
            dnorm = torch.sqrt(d.square().sum(-1, keepdim=True) + 1e-3)
            p = (block * d).sum(-1, keepdim=True)
            if projection == "unit":
                p = p / dnorm
            parts.append((block + (torch.nn.functional.gelu(p) - p) / dnorm * d).reshape(4, -1))
        return torch.cat(parts, -1)

    _assert_same_function(act, reference, x)

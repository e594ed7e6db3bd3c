"""Every equivariant layer commutes with rotations; plain layers on the same flat features do not."""

import pytest
import torch
from e3nn import o3
from e3nn.util.test import assert_equivariant, equivariance_error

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
from equiperceiver.testing import float32_rotation_check, relative_change, rotation_equivariance_error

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


# a control must fail the check it shares with its layer by far more than that check's tolerance: 1e3x the
# float32 one (1e8x the float64 one)
CONTROL_ERROR = 1e-2
# and every layer's output must move when its input rotates (a constant or invariant output passes the
# equivariance check trivially)
OUTPUT_CHANGE = 1e-2


def _as_func(module, irreps_in):
    if isinstance(module, (EquivariantAttention, EquivariantAttentionBlock, AttentionBlock)):
        return lambda x: module(x.reshape(4, 7, -1)).reshape(28, -1)
    return module


def _rotation_change(func, irreps_in, dtype) -> float:
    """Relative change of ``func``'s output when its input is rotated by a random ``D(g)``."""
    x = torch.randn(28, irreps_in.dim, dtype=dtype)
    d = irreps_in.D_from_matrix(o3.rand_matrix(dtype=dtype)).to(dtype)
    with torch.no_grad():
        return relative_change(func(x), func(x @ d.T))


@pytest.mark.parametrize("name", sorted(LAYERS))
def test_layer_is_rotation_equivariant(name, dtype, tol):
    module = LAYERS[name]().to(dtype)
    func = _as_func(module, module.irreps_in)
    if dtype == torch.float32:  # the bound float32 rounding explains on these inputs (derived, not fixed)
        call = lambda m, x: _as_func(m, m.irreps_in)(x)  # noqa: E731
        err, tol = float32_rotation_check(
            module, module.irreps_in, module.irreps_out, call=call, batch_shape=(28,)
        )
    else:
        err = rotation_equivariance_error(
            func, module.irreps_in, module.irreps_out, batch_shape=(28,), dtype=dtype
        )
    assert err <= tol, f"{name}: relative equivariance error {err:.3g} > {tol:g}"
    change = _rotation_change(func, module.irreps_in, dtype)
    assert change > OUTPUT_CHANGE, f"{name}: output does not move under rotations ({change:.3g})"


def _e3nn_error(module, irreps_in, irreps_out) -> float:
    """e3nn's own check (rotations, parity and translations of ``equivariance_error``): the largest error."""
    errors = equivariance_error(module, [irreps_in.randn(1, -1)], [irreps_in], [irreps_out], ntrials=1)
    return max(float(e.abs().max()) for e in errors.values())


@pytest.mark.parametrize("name", ["linear", "layer_norm", "vector_neuron", "gate", "mlp"])
def test_layer_passes_e3nn_assert_equivariant(name, float64):
    module = LAYERS[name]()
    errors = assert_equivariant(
        module, irreps_in=[module.irreps_in], irreps_out=[module.irreps_out], tolerance=1e-10
    )
    assert max(float(e.abs().max()) for e in errors.values()) <= 1e-10
    assert _e3nn_error(module, module.irreps_in, module.irreps_out) <= 1e-10
    assert _rotation_change(module, module.irreps_in, torch.float64) > OUTPUT_CHANGE


def _plain_query(attn: EquivariantAttention) -> EquivariantAttention:
    """``attn`` with its query projection replaced by a plain ``torch.nn.Linear``, which mixes the components
    of each vector: the negative control of the attention checks below."""

    class PlainLinear(torch.nn.Linear):
        def forward(self, x, layout=None):  # the layout name the attention passes is ignored
            return super().forward(x)

    w = next(attn.parameters())
    attn.query = PlainLinear(attn.irreps_query.dim, attn.irreps_qk.dim).to(w.dtype)
    return attn


def _cross_equivariance_error(func, irreps_x, irreps_ctx, irreps_out, *, trials=3, nx=5, nctx=11) -> float:
    """Largest relative ``|f(D x, D ctx) - D f(x, ctx)|`` over ``trials`` random rotations."""
    worst = 0.0
    with torch.no_grad():
        for _ in range(trials):
            x, ctx = irreps_x.randn(2, nx, -1), irreps_ctx.randn(2, nctx, -1)
            g = o3.rand_matrix()
            dx, dc, do = (irreps.D_from_matrix(g) for irreps in (irreps_x, irreps_ctx, irreps_out))
            worst = max(worst, relative_change(func(x, ctx) @ do.T, func(x @ dx.T, ctx @ dc.T)))
    return worst


def _cross_output_changes(func, irreps_x, irreps_ctx, *, nx=5, nctx=11) -> tuple[float, float]:
    """Relative output changes when (x, ctx) rotate together, and when only the context is redrawn."""
    x, ctx = irreps_x.randn(2, nx, -1), irreps_ctx.randn(2, nctx, -1)
    g = o3.rand_matrix()
    with torch.no_grad():
        ref = func(x, ctx)
        rotated = func(x @ irreps_x.D_from_matrix(g).T, ctx @ irreps_ctx.D_from_matrix(g).T)
        other_context = func(x, irreps_ctx.randn(2, nctx, -1))
    return relative_change(ref, rotated), relative_change(ref, other_context)


def _cross_block(dtype, plain_query=False):
    block = EquivariantAttentionBlock(HIDDEN, num_heads=1, irreps_context=TOKENS).to(dtype)
    if plain_query:
        _plain_query(block.attn)
    return block


def test_cross_attention_between_different_irreps(dtype, tol):
    block = _cross_block(dtype)
    assert block.attn.irreps_qk == o3.Irreps("32x0e+16x1o+8x2e+4x4e")  # the types both sides share
    assert _cross_equivariance_error(block, HIDDEN, TOKENS, HIDDEN) <= tol
    rotated, other_context = _cross_output_changes(block, HIDDEN, TOKENS)
    assert rotated > OUTPUT_CHANGE and other_context > OUTPUT_CHANGE, (rotated, other_context)


def test_cross_attention_with_a_plain_query_fails_the_same_check(dtype):
    err = _cross_equivariance_error(_cross_block(dtype, plain_query=True), HIDDEN, TOKENS, HIDDEN)
    assert err > CONTROL_ERROR, err


DECODER_QUERIES = o3.Irreps("2x1o+2x2e+2x4e+2x8e")


def _decoder_attention(dtype, plain_query=False):
    """Q and K without type 0 (the paper's EquiDecoder): logits from l >= 1 only, V keeps every type."""
    attn = EquivariantAttention(
        irreps_query=DECODER_QUERIES,
        irreps_key=HIDDEN,
        irreps_qk=o3.Irreps("4x1o+4x2e+4x4e"),
        irreps_out=HIDDEN,
        num_heads=1,
    ).to(dtype)
    return _plain_query(attn) if plain_query else attn


def test_decoder_variant_attention_without_scalar_qk(dtype, tol):
    attn = _decoder_attention(dtype)
    assert _cross_equivariance_error(attn, DECODER_QUERIES, HIDDEN, HIDDEN, nx=9, nctx=6) <= tol
    rotated, other_keys = _cross_output_changes(attn, DECODER_QUERIES, HIDDEN, nx=9, nctx=6)
    assert rotated > OUTPUT_CHANGE and other_keys > OUTPUT_CHANGE, (rotated, other_keys)


def test_decoder_variant_with_a_plain_query_fails_the_same_check(dtype):
    attn = _decoder_attention(dtype, plain_query=True)
    err = _cross_equivariance_error(attn, DECODER_QUERIES, HIDDEN, HIDDEN, nx=9, nctx=6)
    assert err > CONTROL_ERROR, err


# ---- negative controls: the same check fails for layers that mix the components of a vector -----

NON_EQUIVARIANT = {  # name: (layer, irreps in)
    "nn.Linear": (lambda: torch.nn.Linear(HIDDEN.dim, HIDDEN.dim), HIDDEN),
    "nn.Linear_mixed_types": (lambda: torch.nn.Linear(TOKENS.dim, HIDDEN.dim), TOKENS),
    "nn.LayerNorm": (lambda: torch.nn.LayerNorm(HIDDEN.dim), HIDDEN),
    "elementwise_gelu": (lambda: torch.nn.GELU(), HIDDEN),
    "plain_mlp": (
        lambda: torch.nn.Sequential(
            torch.nn.Linear(HIDDEN.dim, 2 * HIDDEN.dim),
            torch.nn.GELU(),
            torch.nn.Linear(2 * HIDDEN.dim, HIDDEN.dim),
        ),
        HIDDEN,
    ),
    "conventional_attention_block": (lambda: AttentionBlock(HIDDEN.dim, num_heads=1), HIDDEN),
}
# the control of each equivariant layer above
CONTROL_OF = {
    "linear": "nn.Linear",
    "linear_mixed_types": "nn.Linear_mixed_types",
    "layer_norm": "nn.LayerNorm",
    "layer_norm_rms": "nn.LayerNorm",
    "vector_neuron": "elementwise_gelu",
    "vector_neuron_paper": "elementwise_gelu",
    "gate": "elementwise_gelu",
    "mlp": "plain_mlp",
    "self_attention": "conventional_attention_block",
    "self_attention_block": "conventional_attention_block",
    "self_attention_block_gate": "conventional_attention_block",
}


def test_every_layer_has_a_control():
    assert set(CONTROL_OF) == set(LAYERS) and set(CONTROL_OF.values()) == set(NON_EQUIVARIANT)


@pytest.mark.parametrize("name", sorted(NON_EQUIVARIANT))
def test_negative_control_fails_the_same_check(name, dtype):
    factory, irreps_in = NON_EQUIVARIANT[name]
    module = factory().to(dtype)
    err = rotation_equivariance_error(
        _as_func(module, irreps_in), irreps_in, HIDDEN, batch_shape=(28,), dtype=dtype
    )
    assert err > CONTROL_ERROR, f"{name} unexpectedly passed the equivariance check (error {err:.3g})"


@pytest.mark.parametrize("name", ["nn.Linear", "nn.LayerNorm", "elementwise_gelu", "plain_mlp"])
def test_negative_control_fails_e3nn_check(name, float64):
    factory, irreps_in = NON_EQUIVARIANT[name]
    assert _e3nn_error(factory(), irreps_in, HIDDEN) > CONTROL_ERROR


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
        assert _rotation_change(func, HIDDEN, torch.float64) > OUTPUT_CHANGE
        # negative control: the part's columns in reverse order mix the components of its vectors
        wrong = lambda x, i=i: fused(x).index_select(-1, fused.part_index(i).flip(0))  # noqa: E731
        assert rotation_equivariance_error(wrong, HIDDEN, part, batch_shape=(9,)) > CONTROL_ERROR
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

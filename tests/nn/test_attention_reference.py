"""The fast head-major SDPA attention equals an obviously-correct per-head, per-type loop."""

import math

import pytest
import torch

from equiperceiver.nn import EquivariantAttention
from equiperceiver.testing import outputs_and_gradients_per_key_path


def reference_attention(attn: EquivariantAttention, x_q, x_kv, key_mask=None):
    """Loops over heads and types exactly as the paper's appendix writes the inner product."""
    q_all, k_all, v_all = attn.project(x_q, None if attn.is_self else x_kv)
    heads = attn.num_heads

    def split(x, irreps):
        """-> {block index: (B, N, mul, 2l+1)}"""
        out, offset = [], 0
        for mul, ir in irreps:
            out.append(x[..., offset : offset + mul * ir.dim].reshape(*x.shape[:-1], mul, ir.dim))
            offset += mul * ir.dim
        return out

    qs, ks, vs = split(q_all, attn.irreps_qk), split(k_all, attn.irreps_qk), split(v_all, attn.irreps_value)
    d_head = sum((mul // heads) * ir.dim for mul, ir in attn.irreps_qk)
    b, nq, nk = x_q.shape[0], x_q.shape[1], x_kv.shape[1]
    out_blocks = [v.new_zeros(b, nq, *v.shape[2:]) for v in vs]
    for h in range(heads):
        logits = torch.zeros(b, nq, nk, dtype=x_q.dtype)
        for (mul, ir), q, k in zip(attn.irreps_qk, qs, ks):
            c = mul // heads
            qh, kh = q[:, :, h * c : (h + 1) * c], k[:, :, h * c : (h + 1) * c]
            for ch in range(c):
                logits += torch.einsum("bim,bjm->bij", qh[:, :, ch], kh[:, :, ch])
        logits = logits / math.sqrt(d_head)
        if key_mask is not None:
            logits = logits.masked_fill(~key_mask[:, None, :], float("-inf"))
        weights = logits.softmax(dim=-1)
        for (mul, ir), v, o in zip(attn.irreps_value, vs, out_blocks):
            c = mul // heads
            o[:, :, h * c : (h + 1) * c] = torch.einsum(
                "bij,bjcm->bicm", weights, v[:, :, h * c : (h + 1) * c]
            )
    merged = torch.cat([o.flatten(-2) for o in out_blocks], dim=-1)
    return attn.output(merged)


CASES = {
    "self_8_heads": dict(
        irreps_query="64x0e+16x1o+8x2e+8x3o",
        irreps_qk="64x0e+16x1o+8x2e+8x3o",
        irreps_out="64x0e+16x1o+8x2e+8x3o",
        num_heads=8,
    ),
    "cross_1_head": dict(
        irreps_query="16x0e+4x1o+4x2e",
        irreps_key="20x0e+2x1o+2x2e+2x8e",
        irreps_qk="16x0e+4x1o+4x2e",
        irreps_out="16x0e+4x1o+4x2e",
        num_heads=1,
    ),
    "decoder_no_scalar_qk": dict(
        irreps_query="2x1o+2x2e",
        irreps_key="16x0e+4x1o+4x2e",
        irreps_qk="4x1o+4x2e",
        irreps_out="16x0e+4x1o+4x2e",
        num_heads=2,
    ),
}


@pytest.mark.parametrize("key_path", ["project", "reassociate"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_fast_attention_matches_reference(float64, case, key_path):
    attn = EquivariantAttention(**CASES[case])
    attn.key_path = key_path
    x_q = attn.irreps_query.randn(2, 5, -1)
    x_kv = attn.irreps_key.randn(2, 9, -1) if "irreps_key" in CASES[case] else x_q
    fast = attn(x_q, None if attn.is_self else x_kv)
    ref = reference_attention(attn, x_q, x_kv)
    assert (fast - ref).abs().max() <= 1e-6 * max(1.0, ref.abs().max())
    assert (fast - ref).abs().max() <= 1e-12


@pytest.mark.parametrize("key_path", ["project", "reassociate"])
def test_key_mask_matches_reference(float64, key_path):
    attn = EquivariantAttention(**CASES["cross_1_head"])
    attn.key_path = key_path
    x_q, x_kv = attn.irreps_query.randn(2, 5, -1), attn.irreps_key.randn(2, 9, -1)
    mask = torch.rand(2, 9) > 0.4
    mask[:, 0] = True
    assert torch.allclose(attn(x_q, x_kv, mask), reference_attention(attn, x_q, x_kv, mask), atol=1e-12)
    assert (attn(x_q, x_kv, mask) - attn(x_q, x_kv)).abs().max() > 1e-3  # the mask matters


def test_heads_must_divide_every_multiplicity():
    with pytest.raises(ValueError, match="not divisible by 8 heads"):
        EquivariantAttention(
            irreps_query="64x0e+4x1o", irreps_qk="64x0e+4x1o", irreps_out="64x0e+4x1o", num_heads=8
        )


@pytest.mark.parametrize("case", ["cross_1_head", "decoder_no_scalar_qk"])
def test_reassociated_cross_attention_has_the_same_gradients(float64, case):
    """Attending to the tokens themselves (queries mapped into token space, ``W_V`` after the softmax) is
    the same function of the same parameters: outputs and every gradient agree, biases included."""
    attn = EquivariantAttention(**CASES[case])
    for p in attn.parameters():
        torch.nn.init.normal_(p)
    x_q = attn.irreps_query.randn(2, 5, -1, requires_grad=True)
    x_kv = attn.irreps_key.randn(2, 9, -1, requires_grad=True)
    mask = torch.rand(2, 9) > 0.3
    mask[:, 0] = True
    results = outputs_and_gradients_per_key_path(attn, [x_q, x_kv], lambda: attn(x_q, x_kv, mask))
    with torch.no_grad():  # the mask both paths get matters
        assert (attn(x_q, x_kv, mask) - attn(x_q, x_kv)).abs().max() > 1e-3
    for a, b in zip(results["project"], results["reassociate"], strict=True):
        assert (a - b).abs().max() <= 1e-12


def test_auto_key_path_reassociates_only_where_it_saves_work():
    encoder_like = EquivariantAttention(
        irreps_query="64x0e+16x1o+8x2e+8x4e+8x8e",
        irreps_key="160x0e+2x1o+2x2e+2x4e+2x8e",
        irreps_qk="64x0e+16x1o+8x2e+8x4e+8x8e",
        irreps_out="64x0e+16x1o+8x2e+8x4e+8x8e",
        num_heads=1,
    )
    assert encoder_like.reassociates(num_queries=64, num_keys=1024)  # few latents, many narrow tokens
    assert not encoder_like.reassociates(num_queries=4096, num_keys=64)  # many queries, few keys
    self_attention = EquivariantAttention(**CASES["self_8_heads"])
    self_attention.key_path = "reassociate"
    assert not self_attention.reassociates(64, 64)  # self-attention always projects
    encoder_like.key_path = "fast"
    with pytest.raises(ValueError, match="key_path"):
        encoder_like.reassociates(64, 1024)

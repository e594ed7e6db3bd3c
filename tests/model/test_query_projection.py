"""The decoder's query projection computes the origins' part once per distinct origin: the same values
and gradients as projecting every query's full feature vector."""

import pytest
import torch

from equiperceiver.containers import RayQueries
from equiperceiver.model.config import DecoderConfig, ModelConfig
from equiperceiver.model.decoder import PerceiverDecoder, repeated_rows


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_repeated_rows_groups_equal_rows_within_a_batch_element(dtype):
    gen = torch.Generator().manual_seed(0)
    centres = torch.randn(5, 3, generator=gen, dtype=dtype)
    which = torch.randint(0, 5, (2, 150), generator=gen)
    x = centres[which]  # the same five rows in both batch elements
    first, inverse = repeated_rows(x)
    flat = x.reshape(-1, 3)
    assert first.numel() == sum(len(set(w.tolist())) for w in which)
    assert torch.equal(flat[first][inverse], flat)
    assert torch.equal(first[inverse] // 150, torch.arange(300) // 150)  # never across batch elements


def test_repeated_rows_declines_mostly_distinct_rows():
    x = torch.randn(1, 100, 3, generator=torch.Generator().manual_seed(1))
    assert repeated_rows(x) is None
    assert repeated_rows(x[:, :10].repeat(1, 10, 1)) is not None  # 10 distinct of 100
    assert repeated_rows(torch.cat([x, x[:, :10]], dim=1)) is None  # 100 distinct of 110


def _decoder(extra_dim: int) -> PerceiverDecoder:
    decoder = PerceiverDecoder(ModelConfig(decoder=DecoderConfig(width=16)), latent_dim=8, query_kind="rays")
    if extra_dim:  # as if a matching feature of extra_dim channels followed the ray features
        decoder.query_proj = torch.nn.Linear(decoder.query_proj.in_features + extra_dim, 16)
    return decoder


def _world_queries(gen, shared: bool, batch=2, n=64):
    directions = torch.nn.functional.normalize(torch.randn(batch, n, 3, generator=gen), dim=-1)
    if shared:
        origins = torch.randn(batch, 3, 3, generator=gen)[:, torch.randint(0, 3, (n,), generator=gen)]
    else:
        origins = torch.randn(batch, n, 3, generator=gen)
    return RayQueries(origins, directions)


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("extra_dim", [0, 5])
def test_projection_of_canonical_queries_matches_full_features(float64, shared, extra_dim):
    """EPIO's case: the decoder sees ``R^T (o - c)``, a row-wise function of constant world origins; the
    gradients reaching ``R``, ``c``, the extra features and the weights are those of the full features."""
    gen = torch.Generator().manual_seed(2)
    decoder = _decoder(extra_dim)
    world = _world_queries(gen, shared)
    assert (repeated_rows(world.origins) is not None) == shared
    rotation = torch.linalg.qr(torch.randn(2, 3, 3, generator=gen)).Q.requires_grad_()
    centre = torch.randn(2, 3, generator=gen, requires_grad=True)
    extra = [torch.randn(2, 64, extra_dim, generator=gen, requires_grad=True)] if extra_dim else []
    grad_out = torch.randn(2, 64, 16, generator=gen)
    inputs = [rotation, centre, *extra, *decoder.query_proj.parameters()]
    results = []
    for path in ("project", "reference"):
        canonical = world.canonical(centre, rotation)
        if path == "project":
            y = decoder.project(canonical, extra, world)
        else:
            y = decoder.query_proj(torch.cat([decoder.embed(canonical), *extra], dim=-1))
        results.append((y, torch.autograd.grad(y, inputs, grad_out)))
    (y0, g0), (y1, g1) = results
    torch.testing.assert_close(y0, y1, rtol=0, atol=1e-12)
    for a, b in zip(g0, g1):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10)


def test_origins_that_need_their_own_gradient_are_not_shared(float64):
    """Equal origins that are separate leaves each get their own gradient (no sharing)."""
    gen = torch.Generator().manual_seed(3)
    decoder = _decoder(0)
    world = _world_queries(gen, shared=True)
    origins = world.origins.clone().requires_grad_()
    grad_out = torch.randn(2, 64, 16, generator=gen)
    q = RayQueries(origins, world.directions)
    g0 = torch.autograd.grad(decoder.project(q, []), origins, grad_out)[0]
    g1 = torch.autograd.grad(decoder.query_proj(decoder.embed(q)), origins, grad_out)[0]
    torch.testing.assert_close(g0, g1, rtol=0, atol=1e-10)
    assert g0.abs().min() > 0  # every row, not one per distinct origin

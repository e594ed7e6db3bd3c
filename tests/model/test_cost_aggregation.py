"""The per-view cost aggregation: rays read their own pixel, a fine-tune starts at the model it loads, the
aggregated model stays invariant to the world frame (a world-anchored read, the negative control, does
not), and its parameters learn."""

import pytest
import torch

from equiperceiver.containers import ImageQueries, RayQueries, Views
from equiperceiver.model import RAY_DEPTH, ModelContract, build_model
from equiperceiver.model.aggregation import CostAggregation
from equiperceiver.model.matching import MatchingContext
from equiperceiver.model.presets import load_model_config
from equiperceiver.testing import TINY_MODEL, random_views_and_queries, relative_change, world_frame_check

TINY = [*TINY_MODEL, "matching.hypotheses=8", "matching.channels=8"]
TOL = {torch.float32: 1e-4, torch.float64: 1e-8}  # as tests/model/test_model_invariance.py
CONTROL = {torch.float32: 1e-2, torch.float64: 1e-3}


def _model(aggregation: int, dtype=torch.float64, *, preset="epio_small", seed=0):
    torch.manual_seed(seed)
    cfg = load_model_config(preset, TINY + [f"matching.aggregation={aggregation}"])
    return build_model(cfg, RAY_DEPTH).to(dtype).eval()


def _inputs(dtype, seed=1):
    gen = torch.Generator().manual_seed(seed)
    views, queries = random_views_and_queries(height=32, width=32, query_stride=4, dtype=dtype, generator=gen)
    return views, queries, gen


def _switch_on(model) -> None:
    """Random weights where a fresh model has zeros: the aggregation then changes the output."""
    proj = model.decoder.decoder.aggregation_proj
    torch.nn.init.normal_(proj.weight, std=1.0, generator=torch.Generator().manual_seed(5))


def test_rays_read_their_own_pixel_and_virtual_rays_read_nothing(float64):
    views, queries, _ = _inputs(torch.float64)
    h = w = 8  # the 32x32 images at stride 4
    ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    maps = torch.stack([4 * xs, 4 * ys])[None, None].repeat(1, 2, 1, 1, 1)  # (1, V, 2, h, w) pixel centres
    maps[:, 1] += 100.0  # tells the views apart
    context = MatchingContext(torch.zeros(1, 2, 1, h, w), views.intrinsics, views.cam_from_world, (32, 32))
    agg = CostAggregation(appearance=1, cost_dim=2, width=4, out_channels=2)
    read = agg.read(maps, context, queries.origins, queries.directions)  # (1, 2*64, 3)
    grid = torch.stack(torch.meshgrid(torch.arange(8) * 4 + 2.0, torch.arange(8) * 4 + 2.0, indexing="ij"))
    expected = grid.flip(0).reshape(2, -1).T  # queries_for_cameras' pixel order: (u, v) row-major
    assert torch.allclose(read[0, :64, :2], expected, atol=1e-9)
    assert torch.allclose(read[0, 64:, :2], expected + 100.0, atol=1e-9)
    assert torch.equal(read[0, :, 2], torch.ones(128, dtype=torch.float64))
    virtual = RayQueries(queries.origins + 0.3, queries.directions)
    assert torch.equal(agg.read(maps, context, virtual.origins, virtual.directions), torch.zeros_like(read))


def test_a_fine_tune_starts_at_the_model_it_loads(float64):
    views, queries, _ = _inputs(torch.float64)
    plain, aggregated = _model(0, seed=0), _model(16, seed=3)
    copied = aggregated.load_state_dict(plain.state_dict(), strict=False)
    assert not copied.unexpected_keys and all(
        "aggregation" in k or "appearance" in k for k in copied.missing_keys
    ), copied
    with torch.no_grad():
        before, after = plain(views, queries).prediction, aggregated(views, queries).prediction
    assert torch.equal(before, after)
    _switch_on(aggregated)
    with torch.no_grad():
        assert relative_change(before, aggregated(views, queries).prediction) > 1e-2


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_aggregated_model_is_invariant(dtype):
    model = _model(16, dtype)
    _switch_on(model)
    views, queries, gen = _inputs(dtype)
    res = world_frame_check(model, views, queries, trials=3, generator=gen)
    assert res["max_rel_change"] <= TOL[dtype] and res["frame_error"] <= TOL[dtype], res


class _WorldAnchoredRead(CostAggregation):
    """Negative control: each ray's read scaled by a world coordinate of its origin (absolute, as DeFiNe's
    inputs are): the read then depends on the world frame."""

    def read(self, maps, context, origins, directions):
        return super().read(maps, context, origins, directions) * (1.0 + origins[..., :1].to(maps))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_a_world_anchored_read_is_not_invariant(dtype):
    model = _model(16, dtype)
    _switch_on(model)
    model.decoder.decoder.aggregation.__class__ = _WorldAnchoredRead
    views, queries, gen = _inputs(dtype)
    res = world_frame_check(model, views, queries, trials=3, generator=gen)
    assert res["max_rel_change"] > CONTROL[dtype], res


def test_the_aggregation_learns():
    model = _model(16, torch.float32).train()
    _switch_on(model)
    views, queries, _ = _inputs(torch.float32)
    model(views, queries).prediction.log().mean().backward()
    params = {n: p for n, p in model.named_parameters() if "aggregation" in n or "appearance" in n}
    assert any(n.startswith("decoder.") for n in params) and any(n.startswith("encoder.") for n in params)
    dead = [n for n, p in params.items() if p.grad is None or p.grad.abs().max() == 0]
    assert not dead, f"parameters without gradient: {dead}"


def test_aggregation_needs_plane_sweep_costs_and_ray_queries():
    with pytest.raises(ValueError, match="matching.aggregation.*hypotheses"):
        load_model_config("epio_small", TINY + ["matching.hypotheses=0", "matching.aggregation=16"])
    cfg = load_model_config("epio_small", TINY + ["matching.aggregation=16"])
    image_queries = ModelContract(Views, ImageQueries, lambda width: torch.nn.Linear(width, 7))
    with pytest.raises(ValueError, match=r"plane-sweep costs need posed views as inputs and ray queries"):
        build_model(cfg, image_queries)

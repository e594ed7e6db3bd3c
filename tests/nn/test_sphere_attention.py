"""The spherical-grid attention (appendix "Alternative Equivariant Attention"): exact transforms for
band-limited functions, equivariance up to sampling that improves with the grid, a per-sample (non-shared)
layer as the negative control, and the model built with it."""

import pytest
import torch
from e3nn import o3
from torch import nn

from equiperceiver.geometry.se3 import random_rotation
from equiperceiver.model import RAY_DEPTH, build_model
from equiperceiver.model.config import ModelConfig, SphereGridConfig
from equiperceiver.model.presets import load_model_config
from equiperceiver.nn.sphere_attention import SphereAttentionBlock
from equiperceiver.nn.sphere_grid import SphereGrid, irreps_on_sphere
from equiperceiver.testing import random_views_and_queries, relative_change, world_frame_check

IRREPS = o3.Irreps("16x0e+8x1o+8x2e+8x4e+8x8e")
TOKENS = o3.Irreps("24x0e+2x1o+2x2e+2x4e+2x8e")


def block_error(block: nn.Module, *, trials: int = 2, seed: int = 0) -> float:
    """Largest relative ``|f(D(g) x, D(g) c) - D(g) f(x, c)|`` of a block over random rotations ``g``."""
    gen = torch.Generator().manual_seed(seed)
    worst = 0.0
    with torch.no_grad():
        for _ in range(trials):
            x = torch.randn(2, 6, IRREPS.dim, generator=gen)
            g = random_rotation(generator=gen)
            d = IRREPS.D_from_matrix(g)
            if block.irreps_context is None:
                out, moved = block(x), block(x @ d.T)
            else:
                c = torch.randn(2, 30, TOKENS.dim, generator=gen)
                out, moved = block(x, c), block(x @ d.T, c @ TOKENS.D_from_matrix(g).T)
            worst = max(worst, relative_change(out @ d.T, moved))
    return worst


def test_grid_transforms_are_exact_for_band_limited_functions(float64):
    grid = SphereGrid(IRREPS, resolution=18)  # the smallest grid for l_max 8
    x = torch.randn(3, 5, IRREPS.dim)
    samples = grid.to_grid(x)
    assert samples.shape == (3, 5, 18 * 17, IRREPS.num_irreps)
    assert (grid.from_grid(samples) - x).abs().max() < 1e-11
    points = grid.grid_tensor("points", x)
    assert torch.allclose(samples, irreps_on_sphere(x, IRREPS, points).transpose(-1, -2), atol=1e-12)
    weights = grid.grid_tensor("weights", x)
    assert abs(float(weights.sum()) - 1.0) < 1e-12
    # e3nn's own quadrature (FromS2Grid, "integral": its l = 0 row is sqrt(4 pi) w_s)
    e3nn = o3.FromS2Grid((18, 17), 8, normalization="integral")(torch.eye(18 * 17).view(-1, 18, 17))
    assert torch.allclose(e3nn[:, 0] / (4 * torch.pi) ** 0.5, weights, atol=1e-15)


def test_rotated_coefficients_give_the_rotated_function(float64):
    """``S_{D(g) H}(x) = S_H(g^-1 x)``: the sphere rotates with the features."""
    x = torch.randn(4, IRREPS.dim)
    g = o3.rand_matrix()
    points = torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)
    moved = irreps_on_sphere(x @ IRREPS.D_from_matrix(g).T, IRREPS, points)
    assert torch.allclose(moved, irreps_on_sphere(x, IRREPS, points @ g), atol=1e-12)  # rows g^T p


@pytest.mark.parametrize("kind", ["self", "cross"])
def test_equivariance_error_falls_as_the_grid_gets_finer(kind, float64):
    errors = {}
    for resolution in (18, 36):
        torch.manual_seed(0)
        context = TOKENS if kind == "cross" else None
        block = SphereAttentionBlock(
            IRREPS, num_heads=8 if context is None else 1, resolution=resolution, irreps_context=context
        )
        errors[resolution] = block_error(block)
    # measured: self 1.2e-2 -> 1.5e-4, cross 1.1e-2 -> 9.8e-5 (the broken layer of the next test: 0.14)
    assert errors[36] < errors[18] / 20 and errors[36] < 1e-3, errors
    assert errors[18] > 1e-6, f"sampling error should be visible on the coarsest grid: {errors}"


class DirectionDependent(nn.Module):
    """Negative control: a layer whose weight varies per sample (``1 + z`` of the sample's direction)."""

    def __init__(self, layer: nn.Module, points: torch.Tensor):
        super().__init__()
        self.layer, self.gain = layer, 1.0 + points[:, 2:3]

    def forward(self, x):
        return self.layer(x) * self.gain.to(x)


def test_a_layer_not_shared_over_the_samples_breaks_equivariance(float64):
    torch.manual_seed(0)
    block = SphereAttentionBlock(IRREPS, num_heads=8, resolution=36)
    shared = block_error(block)
    block.mlp[2] = DirectionDependent(block.mlp[2], block.grid.grid_tensor("points", torch.zeros(())))
    broken = block_error(block)
    assert broken > 1e-2 and broken > 50 * shared, (shared, broken)


def test_block_shapes_gradients_and_float32():
    torch.manual_seed(0)
    block = SphereAttentionBlock(IRREPS, num_heads=1, resolution=18, irreps_context=TOKENS)
    x, c = torch.randn(2, 4, IRREPS.dim), torch.randn(2, 9, TOKENS.dim)
    mask = torch.ones(2, 9, dtype=torch.bool)
    mask[1, 5:] = False
    out = block(x, c, key_mask=mask)
    assert out.shape == x.shape and out.dtype == torch.float32
    out.square().sum().backward()
    # a key bias adds the same logit to every key of a query: the softmax ignores it (gradient 0 to rounding)
    params = dict(block.named_parameters())
    key_bias = params.pop("to_k.linear.bias")
    assert key_bias.grad is not None and key_bias.grad.abs().max() < 1e-5
    dead = [n for n, p in params.items() if p.grad is None or p.grad.abs().max() == 0]
    assert not dead, dead
    masked = block(x, torch.cat([c[:, :5], 100 * torch.randn(2, 4, TOKENS.dim)], dim=1), key_mask=mask)
    assert torch.allclose(masked[1], out[1], atol=1e-5)  # masked keys do not matter


def test_bad_irreps_and_grids_are_refused():
    with pytest.raises(ValueError, match=r"parity \(-1\)\^l.*1e"):
        SphereAttentionBlock(o3.Irreps("8x0e+4x1e"), num_heads=4, resolution=4)
    with pytest.raises(ValueError, match="sphere_grid.resolution"):
        SphereAttentionBlock(IRREPS, num_heads=8, resolution=16)  # l_max 8 needs >= 18
    with pytest.raises(ValueError, match="num_heads"):
        SphereAttentionBlock(IRREPS, num_heads=5, resolution=18)
    base = dict(kind="epio", attention="spherical_grid")
    with pytest.raises(ValueError, match="hidden_irreps.*2o"):
        ModelConfig(**base, hidden_irreps="16x0e+8x1o+8x2o")
    with pytest.raises(ValueError, match="sphere_grid.resolution.*18"):
        ModelConfig(**base, hidden_irreps="16x0e+8x1o", sphere_grid=SphereGridConfig(resolution=10))
    with pytest.raises(ValueError, match="sphere_grid.resolution"):
        load_model_config("epio_small_s2grid", ["sphere_grid.resolution=25"])
    with pytest.raises(ValueError, match="self_heads"):
        ModelConfig(**base, hidden_irreps="16x0e+8x1o+8x2e+8x4e+8x8e", self_heads=5)


TINY = [
    "backbone.widths=[8,8,8,8]",
    "num_latents=8",
    "hidden_irreps=16x0e+8x1o+8x2e+8x4e+8x8e",
    "num_self_attention=1",
    "decoder.width=32",
    "max_tokens=0",
]


def test_model_world_frame_error_falls_as_the_grid_gets_finer(float64):
    errors = {}
    for resolution in (18, 36):
        torch.manual_seed(0)
        cfg = load_model_config("epio_small_s2grid", TINY + [f"sphere_grid.resolution={resolution}"])
        model = build_model(cfg, RAY_DEPTH)
        gen = torch.Generator().manual_seed(1)
        v, q = random_views_and_queries(height=32, width=32, query_stride=8, generator=gen)
        errors[resolution] = world_frame_check(model, v, q, trials=2, generator=gen)
    coarse, fine = errors[18], errors[36]  # measured: outputs 5.9e-2 -> 2.8e-3, frame 7.2e-2 -> 1.9e-3
    assert fine["max_rel_change"] < coarse["max_rel_change"] / 10, errors
    assert fine["frame_error"] < coarse["frame_error"] / 10, errors
    assert coarse["max_rel_change"] > 1e-6, errors  # not exact: equivariant up to sampling


def test_the_s2grid_preset_trains_with_the_stereo_smoke_preset(tmp_path):
    """``equiperceiver run tasks/stereo_depth --preset smoke model.preset=epio_small_s2grid``: it trains (its
    steps with a finite loss), evaluates and saves a checkpoint that loads with its attention."""
    import json
    from pathlib import Path

    import equiperceiver
    from equiperceiver.train.runner import run_task

    task = Path(__file__).resolve().parents[2] / "tasks" / "stereo_depth"
    run = run_task(
        str(task), preset="smoke", overrides=["model.preset=epio_small_s2grid"], out_dir=tmp_path / "run"
    )
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["steps"] > 0 and torch.isfinite(torch.tensor(metrics["final_loss"]))
    assert 0 < metrics["dataset"]["abs_rel"] < 10
    model = equiperceiver.load(str(run), device="cpu").model
    assert any(isinstance(m, SphereAttentionBlock) for m in model.modules())

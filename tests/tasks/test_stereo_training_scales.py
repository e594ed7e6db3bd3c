"""Multi-resolution stereo training (``task.train_scales``): each step's batch at one drawn size, its
geometry kept, and a run that trains at two sizes."""

import pytest
import torch

from equiperceiver.config import ConfigError, from_dict
from equiperceiver.containers import Views
from equiperceiver.geometry import invert_se3, pixel_rays, random_se3
from tasks.stereo_depth.config import StereoDepthConfig
from tasks.stereo_depth.task import training_size


def _views(batch=2, h=48, w=64):
    gen = torch.Generator().manual_seed(0)
    k = torch.tensor([[40.0, 0, 32.0], [0, 40.0, 24.0], [0, 0, 1]])
    depth = torch.rand(batch, 2, h, w, generator=gen) + 1
    return Views(
        images=torch.rand(batch, 2, 3, h, w, generator=gen),
        intrinsics=k.expand(batch, 2, 3, 3).clone(),
        cam_from_world=invert_se3(random_se3(batch * 2, dtype=torch.float32)).reshape(batch, 2, 4, 4),
        depth=depth,
        mask=depth > 1.2,
    )


@pytest.mark.parametrize("scales", [[], [0.0], [1.5], [-0.5]])
def test_bad_train_scales_are_refused_naming_the_key(scales):
    with pytest.raises(ConfigError, match=r"task\.train_scales: expected one or more numbers in \(0, 1\]"):
        from_dict(StereoDepthConfig, {"train_scales": scales}, path="task")


def test_each_step_draws_one_size_deterministically_and_keeps_the_rays():
    cfg = from_dict(StereoDepthConfig, {"train_scales": [1.0, 0.5]}, path="task")
    views = _views()
    sizes = {step: training_size(views, cfg, step).image_size for step in range(40)}
    assert set(sizes.values()) == {(48, 64), (24, 32)}, "both sizes are drawn"
    for step in (3, 17):
        again = training_size(views, cfg, step)
        assert again.image_size == sizes[step]
    small = next(training_size(views, cfg, s) for s, size in sizes.items() if size == (24, 32))
    assert small.depth.shape == (2, 2, 24, 32) and small.mask.shape == (2, 2, 24, 32)
    # a small pixel's ray is the ray through the centre of the 2x2 block it covers
    big_rays, _ = pixel_rays(views.intrinsics.double(), views.cam_from_world.double(), 48, 64, stride=2)
    small_rays, _ = pixel_rays(small.intrinsics.double(), small.cam_from_world.double(), 24, 32)
    torch.testing.assert_close(big_rays, small_rays, rtol=0, atol=1e-6)
    # the default trains at the rendered size only
    assert training_size(views, StereoDepthConfig(), 5) is views


def test_a_run_trains_at_two_sizes(tmp_path):
    """The smoke run with scales 1 and 0.5 trains (finite losses) and evaluates at the rendered size."""
    import json
    import math
    from pathlib import Path

    from equiperceiver.train.runner import run_task

    root = Path(__file__).resolve().parents[2]
    out = run_task(
        root / "tasks/stereo_depth",
        preset="smoke",
        overrides=["task.train_scales=[1.0,0.5]", "train.steps=4", "train.log_every=1"],
        out_dir=tmp_path / "run",
        progress=False,
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 4 and metrics["num_images"] == 4
    assert all(math.isfinite(metrics["dataset"][k]) for k in ("abs_rel", "rmse"))

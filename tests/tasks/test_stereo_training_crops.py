"""Stereo training on windows (``task.train_crop``): cut windows keep every pixel's ray, view 1's window
follows view 0's content, the draws are deterministic, bad sizes are refused, and a run trains on them."""

import pytest
import torch

from equiperceiver.config import ConfigError, from_dict
from equiperceiver.containers import Views
from equiperceiver.data.transforms import crop_views
from equiperceiver.geometry import invert_se3, pixel_rays, random_se3
from tasks.stereo_depth.config import StereoDepthConfig
from tasks.stereo_depth.task import training_crop

FOCAL, DEPTH = 60.0, 2.0


def _pair(batch=3, h=96, w=128, baseline=0.4):
    """Two views of a fronto-parallel wall at z = 2 m, view 1 ``baseline`` to the right of view 0 (so the
    wall's pixels sit ``FOCAL * baseline / DEPTH`` = 12 px further left in it), in a random world frame."""
    gen = torch.Generator().manual_seed(1)
    k = torch.tensor([[FOCAL, 0, w / 2], [0, FOCAL, h / 2], [0, 0, 1]], dtype=torch.float64)
    world_from_0 = random_se3(batch, dtype=torch.float64, generator=gen)
    one_from_0 = torch.eye(4, dtype=torch.float64)
    one_from_0[0, 3] = -baseline
    cam_from_world = torch.stack([invert_se3(world_from_0), one_from_0 @ invert_se3(world_from_0)], dim=1)
    depth = torch.full((batch, 2, h, w), DEPTH, dtype=torch.float64)
    return Views(
        images=torch.rand(batch, 2, 3, h, w, generator=gen, dtype=torch.float64),
        intrinsics=k.expand(batch, 2, 3, 3).clone(),
        cam_from_world=cam_from_world,
        depth=depth,
        mask=torch.ones(batch, 2, h, w, dtype=torch.bool),
    )


def test_crop_views_keeps_each_pixels_ray_depth_and_colour():
    views = _pair()
    views.depth.uniform_(1.0, 3.0)
    offsets = torch.tensor([[[5, 7], [30, 0]], [[0, 0], [64, 48]], [[64, 48], [1, 2]]])
    cut = crop_views(views, offsets, (48, 64))
    assert cut.images.shape == (3, 2, 3, 48, 64) and cut.mask.dtype == torch.bool
    full_rays, _ = pixel_rays(views.intrinsics, views.cam_from_world, 96, 128)  # (B, V, H, W, 3)
    cut_rays, _ = pixel_rays(cut.intrinsics, cut.cam_from_world, 48, 64)
    for b in range(3):
        for v in range(2):
            x0, y0 = offsets[b, v].tolist()
            window = (slice(y0, y0 + 48), slice(x0, x0 + 64))
            assert torch.equal(cut.images[b, v], views.images[b, v][(slice(None), *window)])
            assert torch.equal(cut.depth[b, v], views.depth[b, v][window])
            torch.testing.assert_close(cut_rays[b, v], full_rays[b, v][window], rtol=0, atol=1e-12)


@pytest.mark.parametrize("offset", [(-1, 0), (65, 0), (0, 49)])
def test_crop_views_refuses_windows_outside_the_image(offset):
    views = _pair(batch=1)
    with pytest.raises(ValueError, match=r"crop_views: windows of 48x64 at .* do not fit 96x128 images"):
        crop_views(views, torch.tensor([[offset, (0, 0)]]), (48, 64))


def test_view_1s_window_follows_view_0s_content():
    """On the wall, view 1's window is view 0's moved 12 px left (clamped at the image's left edge), so
    both windows' centres see the same point; draws depend on the step and the sample only."""
    cfg = from_dict(StereoDepthConfig, {"train_crop": [48, 64]}, path="task")
    views = _pair()
    shift = round(FOCAL * 0.4 / DEPTH)
    seen = set()
    for step in range(6):
        cut = training_crop(views, cfg, step, [10, 11, 12])
        assert cut.image_size == (48, 64)
        x0 = -cut.intrinsics[:, :, 0, 2] + 64  # principal point moved by -x0 from w / 2 = 64
        y0 = -cut.intrinsics[:, :, 1, 2] + 48
        torch.testing.assert_close(x0[:, 1], (x0[:, 0] - shift).clamp_min(0), rtol=0, atol=1e-9)
        torch.testing.assert_close(y0[:, 1], y0[:, 0], rtol=0, atol=1e-9)
        seen.update(int(x) for x in x0[:, 0])
        again = training_crop(views, cfg, step, [10, 11, 12])
        assert torch.equal(again.images, cut.images)
    assert len(seen) > 3, "windows are drawn at different places"
    assert training_crop(views, StereoDepthConfig(), 0, [0, 1, 2]) is views  # no crop by default
    small = from_dict(StereoDepthConfig, {"train_crop": [96, 256]}, path="task")
    assert training_crop(views, small, 0, [0, 1, 2]) is views  # a side the batch is smaller than is whole


@pytest.mark.parametrize(
    "crop, message",
    [
        ([30, 64], r"expected \(height, width\), multiples of 8 of at least 32, got \(30, 64\)"),
        ([48, 60], r"expected \(height, width\), multiples of 8 of at least 32, got \(48, 60\)"),
        ([48], r"expected 2 items, got 1"),
        ([48.0, 64], r"expected an integer, got 48\.0"),
    ],
)
def test_bad_train_crops_are_refused_naming_the_key(crop, message):
    with pytest.raises(ConfigError, match=r"task\.train_crop.*" + message):
        from_dict(StereoDepthConfig, {"train_crop": crop}, path="task")


def test_a_run_trains_on_windows_and_evaluates_whole_images(tmp_path):
    import json
    import math
    from pathlib import Path

    from equiperceiver.train.runner import run_task

    root = Path(__file__).resolve().parents[2]
    out = run_task(
        root / "tasks/stereo_depth",
        preset="smoke",
        overrides=["task.data.height=48", "task.data.width=64", "task.train_crop=[32,32]", "train.steps=3"],
        out_dir=tmp_path / "run",
        progress=False,
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 3
    assert all(math.isfinite(metrics["dataset"][k]) for k in ("abs_rel", "rmse"))

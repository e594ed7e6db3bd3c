"""The pose task's correspondence supervision: GT cell positions are exact when the query is one of the
inputs, land on matching colours in the other views, and the whole training loss (pose + correspondences)
is invariant under a change of world frame for EPIO (float64), while DeFiNe's is not."""

import dataclasses
from pathlib import Path

import pytest
import torch

from equiperceiver.geometry.se3 import make_se3, random_se3
from equiperceiver.tasks import load_task
from equiperceiver.tasks.toolkit.correspondence_loss import cell_centres, correspondence_targets
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]
CELLS, GRID = 6, (8, 8)  # the smoke preset: 32x32 images, 1/4-resolution features


def _setup(kind="epio", *overrides):
    spec = load_task(ROOT / "tasks" / "pose")
    run_cfg, _ = load_run_config(
        spec.default_config, preset="smoke", overrides=["task.correspondence_weight=1.0", *overrides]
    )
    torch.manual_seed(0)
    built = build_task_and_model(
        spec, run_cfg, model_cfg=dataclasses.replace(run_cfg.model_config(), kind=kind)
    )
    dataset = built.task.build_dataset("train")
    batch = built.task.collate([dataset[i] for i in range(len(dataset))])
    return built.task, built.model, batch


def test_a_query_that_is_an_input_lands_on_its_own_cells():
    _, _, batch = _setup()
    views, query = batch["views"], batch["target"]
    same = views.select([0])
    target, visible, _ = correspondence_targets(same, views, CELLS, GRID)
    h, w = GRID
    pixels = cell_centres(32, 32, h, w, CELLS, target)
    fx, fy = pixels[:, 0] / 4 - 0.5, pixels[:, 1] / 4 - 0.5
    expected_x = (target[:, 0] * torch.arange(h * w).remainder(w)).sum(-1)
    expected_y = (target[:, 0] * torch.arange(h * w).div(w, rounding_mode="floor")).sum(-1)
    seen = visible[:, 0]
    assert seen.float().mean() > 0.9
    torch.testing.assert_close(expected_x[seen], fx.expand_as(expected_x)[seen])
    torch.testing.assert_close(expected_y[seen], fy.expand_as(expected_y)[seen])
    # bilinear weights sum to one where visible, zero elsewhere
    torch.testing.assert_close(target.sum(-1), visible.to(target))
    # the real unposed image is seen in part of the inputs
    _, visible, _ = correspondence_targets(query, views, CELLS, GRID)
    assert 0.2 < visible.float().mean() <= 1.0


def test_targets_land_on_the_same_colours():
    _, _, batch = _setup(
        "epio", "task.data.height=64", "task.data.width=80", "task.data.train_sets_per_scene=4"
    )
    views, query = batch["views"], batch["target"]
    grid = (16, 20)
    target, visible, _ = correspondence_targets(query, views, CELLS, grid)
    pixels = cell_centres(64, 80, *grid, CELLS, target).long()
    colour_q = query.images[:, 0][:, :, pixels[:, 1], pixels[:, 0]]  # (B, 3, P²)
    best = target.argmax(-1)  # (B, V, P²)
    rows, cols = best // grid[1] * 4 + 2, best % grid[1] * 4 + 2
    matched, shuffled = [], []
    for v in range(views.num_views):
        images = views.images[:, v]
        colour_v = torch.stack([images[b][:, rows[b, v], cols[b, v]] for b in range(images.shape[0])])
        seen = visible[:, v]
        matched.append((colour_v - colour_q).abs().mean(1)[seen])
        shuffled.append((colour_v.roll(1, dims=-1) - colour_q).abs().mean(1)[seen])
    assert torch.cat(matched).median() < 0.5 * torch.cat(shuffled).median()


def _float64(batch):
    out = dict(batch)
    for key in ("views", "target"):
        v = batch[key].to(torch.float64)
        u, _, vh = torch.linalg.svd(v.cam_from_world[..., :3, :3])
        out[key] = dataclasses.replace(v, cam_from_world=make_se3(u @ vh, v.cam_from_world[..., :3, 3]))
    return out


def _loss_change(kind):
    task, model, batch = _setup(kind)
    model = model.double().eval()
    batch = _float64(batch)
    g = random_se3(translation_scale=3.0, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    views, target = batch["views"].with_world_change(g), batch["target"].with_world_change(g)
    moved = dict(batch, views=views, target=target)
    with torch.no_grad():
        before, logs = task.training_loss(model, batch, step=0)
        after, _ = task.training_loss(model, moved, step=0)
    assert logs["correspondence_visible"] > 0
    return float(before), float(after)


def test_training_loss_with_correspondences_is_invariant(float64):
    before, after = _loss_change("epio")
    assert after == pytest.approx(before, rel=1e-9, abs=1e-9)


def test_define_training_loss_changes_with_the_world(float64):
    before, after = _loss_change("define")
    assert abs(after - before) > 1e-4


def test_correspondence_loss_without_depth_says_what_is_missing():
    task, model, batch = _setup()
    batch = dict(batch, target=dataclasses.replace(batch["target"], depth=None, mask=None))
    with pytest.raises(ValueError, match="query views carry no depth"):
        task.training_loss(model, batch, step=0)

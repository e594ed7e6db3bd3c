"""The pose task's output is SE(3)-equivariant: a world change g moves the predicted pose by exactly g
(float64, tight tolerance); the DeFiNe baseline's does not (negative control)."""

import dataclasses
from pathlib import Path

import pytest
import torch

from equiperceiver.containers import ImageQueries
from equiperceiver.geometry.se3 import make_se3, random_rotation, random_se3
from equiperceiver.metrics import pose_errors, rotation_error_deg, summarize_pose_errors
from equiperceiver.model import pose_from_output
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.loop import move_to
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]


def _float64(batch):
    """Views in float64 with exactly orthonormal rotations (float32-rounded ones are 5e-8 off, which
    float64 exactness would see: inverting a pose transposes its rotation)."""
    out = {}
    for k, v in batch.items():
        if hasattr(v, "images"):
            v = v.to(torch.float64)
            u, _, vh = torch.linalg.svd(v.cam_from_world[..., :3, :3])
            v = dataclasses.replace(v, cam_from_world=make_se3(u @ vh, v.cam_from_world[..., :3, 3]))
        out[k] = v
    return out


def _setup(kind):
    spec = load_task(ROOT / "tasks" / "pose")
    run_cfg, _ = load_run_config(spec.default_config, preset="smoke")
    torch.manual_seed(0)
    built = build_task_and_model(
        spec, run_cfg, model_cfg=dataclasses.replace(run_cfg.model_config(), kind=kind)
    )
    task, model = built.task, built.model.double().eval()
    dataset = task.build_dataset("eval")
    batch = _float64(move_to(task.collate([dataset[i] for i in range(2)]), torch.device("cpu")))
    return task, model, batch


def _pose_change(task, model, batch, g, key="world_from_cam"):
    """``max |P(g x) - g P(x)|`` of the predicted pose ``key``, and both predictions."""
    with torch.no_grad():
        ref = task.predict(model, batch)
        moved = task.predict(model, batch, new_from_old=g)
    expected = task.apply_world_change(ref, g)[key]
    return float((expected - moved[key]).abs().max()), ref, moved


def _head_pose(model, views, query_images):
    """The head's ``world_from_cam (B, 4, 4)`` of the query images (no refinement)."""
    with torch.no_grad():
        out = model(views, ImageQueries(query_images))
    return pose_from_output(out.prediction, out.frame, out.centre)[:, 0]


def test_predicted_pose_moves_exactly_with_the_world(float64):
    task, model, batch = _setup("epio")
    for seed in range(3):
        g = random_se3(
            translation_scale=3.0, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
        )
        err, ref, moved = _pose_change(task, model, batch, g)
        assert err < 1e-9, err
        # the default refines the head's pose photometrically: both move with the world
        assert "head_world_from_cam" in ref
        head = task.apply_world_change(ref, g)["head_world_from_cam"]
        assert float((head - moved["head_world_from_cam"]).abs().max()) < 1e-9
        # and the errors against GT (moved with g too) are the same numbers
        before = pose_errors(ref["world_from_cam"], ref["gt_world_from_cam"])
        after = pose_errors(moved["world_from_cam"], moved["gt_world_from_cam"])
        for a, b in zip(before, after):
            assert a == pytest.approx(b, rel=1e-7, abs=1e-7)
    # not a function of the input cameras alone: other query images give another head pose
    views, query = batch["views"], batch["target"]
    assert float((_head_pose(model, views, query.images) - ref["head_world_from_cam"]).abs().max()) < 1e-12
    other = torch.rand(query.images.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(7))
    change = float((_head_pose(model, views, other) - ref["head_world_from_cam"]).abs().max())
    assert change > 1e-3, change


def test_define_pose_does_not_follow_the_world(float64):
    task, model, batch = _setup("define")
    g = random_se3(translation_scale=3.0, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    err, ref, moved = _pose_change(task, model, batch, g)
    assert err > 1e-3
    head = task.apply_world_change(ref, g)["head_world_from_cam"]  # the head's pose neither
    assert float((head - moved["head_world_from_cam"]).abs().max()) > 1e-3


def test_pose_from_output_maps_the_canonical_pose(float64):
    frame, centre = random_rotation(2, dtype=torch.float64), torch.randn(2, 3)
    rot_c, t_c = random_rotation(2, dtype=torch.float64), torch.randn(2, 3)
    pred = torch.cat([rot_c[..., :, 0], rot_c[..., :, 1], t_c], dim=-1)[
        :, None
    ]  # (B, 1, 9): two columns + centre
    pose = pose_from_output(pred, frame, centre)[:, 0]
    torch.testing.assert_close(pose, make_se3(frame @ rot_c, (frame @ t_c[..., None])[..., 0] + centre))
    torch.testing.assert_close(pose_from_output(pred, None, centre)[:, 0], make_se3(rot_c, t_c + centre))


def test_pose_metrics(float64):
    rot = random_rotation(4, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    axis_z = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90 degrees about z
    assert rotation_error_deg(rot, rot @ axis_z).tolist() == pytest.approx([90.0] * 4)
    assert rotation_error_deg(rot, rot).abs().max() < 1e-6
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # 180 degrees: still exact
    assert rotation_error_deg(rot, rot @ flip).tolist() == pytest.approx([180.0] * 4)
    gt = make_se3(rot, torch.zeros(4, 3))
    pred = make_se3(rot @ axis_z, torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]]))
    summary = summarize_pose_errors(pose_errors(pred, gt))
    assert summary["rotation_error_deg"] == pytest.approx(90) and summary[
        "translation_error"
    ] == pytest.approx(1.5)
    assert summary["translation_error_median"] == pytest.approx(1.5)

"""Point-cloud field: rotating and translating the input cloud and the query points together leaves the
predicted occupancy unchanged (EPIO, float64 to 1e-9); DeFiNe's changes (negative control). Also the
shape generator's GT and the IoU / marching-cubes / Chamfer pipeline on a shape with a known answer."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from equiperceiver.geometry.fields import grid_points, marching_cubes
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.metrics.surface import chamfer_l1, occupancy_iou, sample_surface
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]


def _setup(kind):
    spec = load_task(ROOT / "tasks" / "pointcloud_field")
    run_cfg, _ = load_run_config(spec.default_config, preset="smoke")
    torch.manual_seed(0)
    built = build_task_and_model(
        spec, run_cfg, model_cfg=dataclasses.replace(run_cfg.model_config(), kind=kind)
    )
    task, model = built.task, built.model.double().eval()
    dataset = task.build_dataset("eval")
    batch = task.collate([dataset[i] for i in range(2)])
    batch = {k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v for k, v in batch.items()}
    batch["cloud"] = batch["cloud"].to(torch.float64)
    return task, model, batch


def _worst_change(task, model, batch, seeds=(0, 1, 2)):
    worst = 0.0
    with torch.no_grad():
        ref = task.predict(model, batch)["logits"]
        for seed in seeds:
            g = random_se3(
                translation_scale=3.0, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
            )
            moved = task.predict(model, batch, new_from_old=g)["logits"]
            worst = max(worst, float((moved - ref).abs().max() / ref.abs().max()))
    return worst


def test_occupancy_is_invariant_to_moving_cloud_and_queries_together(float64):
    task, model, batch = _setup("epio")
    assert _worst_change(task, model, batch) < 1e-9


def test_define_occupancy_changes(float64):
    task, model, batch = _setup("define")
    assert _worst_change(task, model, batch, seeds=(0,)) > 1e-3


def test_moving_only_the_queries_changes_the_prediction(float64):
    """The invariance is not a constant field: queries moved without the cloud give other values."""
    task, model, batch = _setup("epio")
    with torch.no_grad():
        ref = task.predict(model, batch)["logits"]
        moved = dict(batch, queries=batch["queries"] + 0.2)
        assert (
            float(
                (task.predict(model, moved)["logits"][:, : ref.shape[1] // 2] - ref[:, : ref.shape[1] // 2])
                .abs()
                .max()
            )
            > 1e-3
        )


def test_generated_shapes_have_consistent_ground_truth():
    spec = load_task(ROOT / "tasks" / "pointcloud_field")
    task = spec.build(spec.config_class())
    shapes = __import__(f"{type(task).__module__.rsplit('.', 1)[0]}.shapes", fromlist=["make_shape"])
    for i in range(6):
        rng = np.random.default_rng([7, i])
        shape = shapes.make_shape(task.cfg.data, rng)
        points, normals = shapes.surface_cloud(shape, 256, rng)
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
        # just outside along the normal is empty, just inside is occupied
        outside = shapes.occupancy(shape, points + 0.01 * normals)
        inside = shapes.occupancy(shape, points - 0.01 * normals)
        assert outside.mean() < 0.05 and inside.mean() > 0.9, shape.kind


def test_marching_cubes_iou_and_chamfer_recover_a_ball():
    lower, upper = torch.tensor([[-1.0, -1.0, -1.0]]), torch.tensor([[1.0, 1.0, 1.0]])
    grid = grid_points(lower, upper, 24)[0]
    field = 0.6 - grid.norm(dim=-1)  # signed distance of a ball of radius 0.6
    verts, faces = marching_cubes(
        field.reshape(24, 24, 24).numpy(), level=0.0, lower=lower[0].numpy(), upper=upper[0].numpy()
    )
    assert np.abs(np.linalg.norm(verts, axis=1) - 0.6).max() < 0.02
    sphere = np.random.default_rng(0).standard_normal((4000, 3))
    sphere = 0.6 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    assert chamfer_l1(sample_surface(verts, faces, 4000), sphere) < 0.02
    assert chamfer_l1(sample_surface(verts, faces, 4000) * 1.2, sphere) > 0.05
    assert marching_cubes(np.zeros((8, 8, 8)), level=0.5, lower=np.zeros(3), upper=np.ones(3)) is None
    assert occupancy_iou(torch.tensor([1, 1, 0, 0]), torch.tensor([1, 0, 1, 0])) == pytest.approx(1 / 3)

"""The novel-view depth, pose and point-cloud field tasks end to end on their smoke presets through the
CLI (``equiperceiver run``, in process): every run-folder artefact, and metrics that mean what they say."""

import json
from pathlib import Path

import pytest
from PIL import Image

from equiperceiver.cli import main

ROOT = Path(__file__).resolve().parents[2]
COMMON = [
    "config.yaml",
    "metrics.json",
    "summary.txt",
    "checkpoint/model.safetensors",
    "checkpoint/config.yaml",
    "checkpoint/trainer.pt",
]


def _run(task: str, out: Path, *overrides: str) -> dict:
    assert (
        main(
            ["run", str(ROOT / "tasks" / task), "--preset", "smoke", "--out", str(out), "--quiet", *overrides]
        )
        == 0
    )
    for rel in COMMON:
        assert (out / rel).is_file(), rel
    assert list((out / "tb").glob("events.out.tfevents.*"))
    return json.loads((out / "metrics.json").read_text())


def _previews(out: Path, metrics: dict, suffix: str, count: int) -> list[Path]:
    """``previews/*{suffix}`` of a run: ``count`` files (checked before any is read), exactly those
    metrics.json lists."""
    found = sorted((out / "previews").glob(f"*{suffix}"))
    listed = sorted(Path(p).name for p in metrics["previews"] if p.endswith(suffix))
    assert len(found) == count and [p.name for p in found] == listed, (found, listed)
    return found


def test_novel_view_depth_smoke(tmp_path):
    metrics = _run("novel_view_depth", tmp_path / "run")
    assert metrics["steps"] == 3 and metrics["num_images"] == 2  # one query camera per camera set
    for section in ("dataset", "random_se3", "reference"):
        assert {"abs_rel", "rmse", "a1", "abs_rel_median_scaled"} <= set(metrics[section])
    assert metrics["dataset"]["abs_rel"] == pytest.approx(metrics["random_se3"]["abs_rel"], rel=1e-4)
    for png in _previews(tmp_path / "run", metrics, ".png", 2):  # one per camera set of the previewed batch
        with Image.open(png) as im:
            assert im.size == (4 * 32, 32)  # query camera: image | GT | prediction | error


def test_pose_smoke(tmp_path):
    metrics = _run("pose", tmp_path / "run")
    names = {
        "rotation_error_deg",
        "rotation_error_deg_median",
        "translation_error",
        "translation_error_median",
    }
    for section in ("dataset", "random_se3", "reference"):
        assert names <= set(metrics[section]), section
    # errors are frame-independent and EPIO's pose moves with the frame: the same numbers in random frames
    for k in names:
        assert metrics["dataset"][k] == pytest.approx(metrics["random_se3"][k], rel=1e-3, abs=1e-3)
    _previews(tmp_path / "run", metrics, ".png", 2)  # one per camera set of the previewed batch


def test_pointcloud_field_smoke(tmp_path):
    metrics = _run("pointcloud_field", tmp_path / "run", "train.steps=4")
    for section in ("dataset", "random_se3", "reference"):
        assert {"iou", "chamfer_l1", "accuracy", "mesh_empty"} <= set(metrics[section])
    assert metrics["dataset"]["iou"] == pytest.approx(
        metrics["random_se3"]["iou"], abs=0.02
    )  # float32 flips at the threshold
    # the ball reference is a real shape guess: positive IoU, finite Chamfer
    assert metrics["reference"]["iou"] > 0.2 and metrics["reference"]["chamfer_l1"] < 0.5
    _previews(tmp_path / "run", metrics, ".png", 2)  # one per shape of the previewed (only) batch
    # a mesh per shape whose marching cubes found a surface: the eval set is that one batch of 2 shapes
    meshes = round(2 * (1 - metrics["dataset"]["mesh_empty"]))
    assert meshes >= 1  # so the mesh check below reads a file
    import open3d as o3d

    for ply in _previews(tmp_path / "run", metrics, ".ply", meshes):
        assert len(o3d.io.read_triangle_mesh(str(ply)).triangles) > 0

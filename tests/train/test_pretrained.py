"""`pretrained:NAME` checkpoints: name resolution, its errors, and `eval` defaulting to the shipped model."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from equiperceiver.cli import main
from equiperceiver.pretrained import SHIPPED, pretrained_folder
from equiperceiver.train.checkpoint import find_checkpoint, read_checkpoint_config
from equiperceiver.train.runner import run_task

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    return run_task(
        ROOT / "tasks" / "stereo_depth",
        preset="smoke",
        out_dir=tmp_path_factory.mktemp("p") / "run",
        progress=False,
    )


@pytest.fixture
def weights(tmp_path, monkeypatch, smoke_run):
    """A weights folder holding the smoke checkpoint as `stereo-epio` (and nothing as `stereo-define-ccj`)."""
    root = tmp_path / "weights"
    shutil.copytree(smoke_run / "checkpoint", root / "stereo-epio")
    monkeypatch.setenv("EQUIPERCEIVER_WEIGHTS", str(root))
    return root


def test_names_resolve_to_the_weights_folder(weights):
    assert set(SHIPPED) == {
        "stereo-epio",
        "stereo-define-ccj",
        "novel-view-epio",
        "pose-epio",
        "pointcloud-field-epio",
    }
    assert find_checkpoint("pretrained:stereo-epio") == weights / "stereo-epio"
    assert read_checkpoint_config("pretrained:stereo-epio")["task"] == "stereo_depth"


def test_tasks_lists_the_shipped_checkpoints_present(weights, capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert "pretrained:stereo-epio" in out
    assert "pretrained:stereo-define-ccj" not in out  # not in this weights folder


def test_name_errors(weights, monkeypatch):
    with pytest.raises(
        FileNotFoundError,
        match=r"^pretrained:stereo: unknown shipped model; known names: pretrained:novel-view-epio, "
        r"pretrained:pointcloud-field-epio, pretrained:pose-epio, pretrained:stereo-define-ccj, "
        r"pretrained:stereo-epio$",
    ):
        find_checkpoint("pretrained:stereo")
    with pytest.raises(
        FileNotFoundError,
        match=r"^pretrained:stereo-define-ccj: not shipped in this install "
        r"\(expected model.safetensors and config.yaml in "
        r".*stereo-define-ccj\)",
    ):
        find_checkpoint("pretrained:stereo-define-ccj")
    (weights / "stereo-define-ccj").mkdir()
    (weights / "stereo-define-ccj" / "config.yaml").write_text("task: stereo_depth\n")  # weights missing
    with pytest.raises(FileNotFoundError, match="stereo-define-ccj: not shipped in this install"):
        pretrained_folder("pretrained:stereo-define-ccj")
    monkeypatch.delenv("EQUIPERCEIVER_WEIGHTS")  # the package's own folder: a path inside equiperceiver/
    try:
        folder = pretrained_folder("pretrained:stereo-epio")
    except FileNotFoundError as exc:
        assert "not shipped in this install" in str(exc) and "equiperceiver/weights/stereo-epio" in str(exc)
    else:
        assert folder.parts[-3:] == ("equiperceiver", "weights", "stereo-epio")


def test_eval_defaults_to_the_shipped_model_and_reports_sparse_agreement(weights, tmp_path, capsys):
    from equiperceiver.reconstruct.synthetic import (
        write_capture_colmap_model,
        write_synthetic_capture,
    )

    with pytest.raises(SystemExit, match="needs --data SOURCE"):
        main(["eval"])
    cap = write_synthetic_capture(tmp_path / "scene", num_views=4, height=48, width=64, seed=3)
    model = write_capture_colmap_model(
        cap, tmp_path / "scene" / "colmap" / "sparse" / "0", units_per_metre=3.0
    )
    code = main(
        [
            "eval",
            "--data",
            f"colmap:{model}",
            "--out",
            str(tmp_path / "eval"),
            "--quiet",
            "eval.random_frames=1",
        ]
    )
    assert code == 0
    printed = capsys.readouterr()
    assert "evaluating the shipped model pretrained:stereo-epio" in printed.out
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["checkpoint"] == str(weights / "stereo-epio")
    # GT depth is metric and the model is in units of 1/3 m: the sparse points measure that
    assert metrics["colmap_scale"]["metres_per_unit"] == pytest.approx(1 / 3.0, rel=0.01)
    views = metrics["sparse_agreement"]["views"]
    assert len(views) == metrics["num_images"] and all(v["points"] >= 5 for v in views.values())
    assert all(f"  {name}: " in printed.out for name in views)
    # the raw agreement and the GT metrics measure the same (metric) error of the same predictions
    mean_abs_rel = sum(v["abs_rel"] for v in views.values()) / len(views)
    assert mean_abs_rel == pytest.approx(metrics["dataset"]["abs_rel"], rel=0.1)


def test_eval_of_a_shipped_model_writes_to_the_working_folder_not_the_install(weights, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["eval", "pretrained:stereo-epio", "--quiet", "eval.random_frames=1"]) == 0
    assert (tmp_path / "eval" / "stereo-epio" / "metrics.json").is_file()
    assert sorted(p.name for p in weights.iterdir()) == ["stereo-epio"]  # nothing beside the checkpoint
    assert not (weights / "stereo-epio" / "eval").exists()


def test_eval_on_colmap_without_depth_reports_only_the_agreement(smoke_run, tmp_path):
    from equiperceiver.reconstruct.synthetic import (
        write_capture_colmap_model,
        write_synthetic_capture,
    )
    from equiperceiver.train.runner import evaluate_checkpoint

    cap = write_synthetic_capture(tmp_path / "scene", num_views=4, height=48, width=64, seed=3)
    shutil.rmtree(tmp_path / "scene" / "depth")
    model = write_capture_colmap_model(
        cap, tmp_path / "scene" / "colmap" / "sparse" / "0", units_per_metre=3.0
    )
    with pytest.warns(UserWarning, match="no depth to evaluate against"):
        metrics = evaluate_checkpoint(
            smoke_run,
            source=f"colmap:{model}",
            out_dir=tmp_path / "eval",
            progress=False,
            overrides=["eval.random_frames=1"],
        )
    assert metrics["dataset"] == {} and metrics["colmap_scale"]["method"] == "scene-depth"
    scale = metrics["colmap_scale"]
    assert scale["median_sparse_depth_units"] * scale["metres_per_unit"] == pytest.approx(2.5)
    assert len(metrics["sparse_agreement"]["views"]) >= 4

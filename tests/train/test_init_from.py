"""``train.init_from``: a run starts from another checkpoint's weights where names and shapes match
(fine-tuning a task from the shipped stereo model), and refuses a checkpoint of another architecture."""

from __future__ import annotations

import shutil

import pytest
import torch

from equiperceiver.tasks.registry import load_task
from equiperceiver.train.checkpoint import CheckpointError, find_checkpoint, init_weights
from equiperceiver.train.config import load_run_config
from equiperceiver.train.runner import run_task
from equiperceiver.train.trained import build_task_and_model, load_trained


def _model(task: str):
    spec = load_task(task)
    cfg, _ = load_run_config(spec.default_config)
    return build_task_and_model(spec, cfg).model


def test_novel_view_model_starts_from_the_shipped_stereo_model():
    model = _model("novel_view_depth")
    stereo = load_trained("pretrained:stereo-epio").model
    copied, kept = init_weights(model, "pretrained:stereo-epio")
    assert copied > 100
    assert kept == ["head.mlp.2.bias", "head.mlp.2.weight"]  # stereo's head also predicts a confidence
    theirs = stereo.state_dict()
    for name, value in model.state_dict().items():
        if name not in kept:
            assert torch.equal(value, theirs[name].to(value.dtype)), name


def test_a_checkpoint_of_another_architecture_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="init_from: no tensor fits this model"):
        init_weights(torch.nn.Sequential(torch.nn.Linear(3, 5)), "pretrained:stereo-epio")
    broken = tmp_path / "broken"
    shutil.copytree(find_checkpoint("pretrained:stereo-epio"), broken)
    (broken / "model.safetensors").write_bytes(b"not safetensors")
    (broken / "manifest.json").unlink()
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        init_weights(torch.nn.Sequential(torch.nn.Linear(3, 5)), broken)


def test_a_run_reports_what_it_copied(tmp_path, capsys):
    first = run_task("tasks/stereo_depth", preset="smoke", out_dir=tmp_path / "a", progress=False)
    run_task(
        "tasks/stereo_depth",
        preset="smoke",
        overrides=[f"train.init_from={first}", "train.steps=0"],
        out_dir=tmp_path / "b",
    )
    assert "tensors copied, 0 keep their initialisation" in capsys.readouterr().out
    a, b = (load_trained(tmp_path / name).model.state_dict() for name in ("a", "b"))
    assert all(torch.equal(a[k], b[k]) for k in a)

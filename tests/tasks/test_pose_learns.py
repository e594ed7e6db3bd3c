"""The pose task's default model learns: on a fixed tiny problem (6 generated camera sets, the smoke
preset's sizes with the default's frame, features and correspondences), a few dozen seeded training
steps bring the median rotation and centre errors to at most half the mean-input-camera reference's.
Untrained, the model is close to the reference (its head starts near the identity in the mean camera's
axes). The evaluation-time refinement is off here (tests/geometry/test_photometric_alignment.py checks it)."""

from pathlib import Path

import torch

from equiperceiver.metrics import summarize_pose_errors
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]
STEPS = 40


def _errors(task, model, batch, predict) -> tuple[dict, dict]:
    prediction = predict(task, model, batch)
    return (
        summarize_pose_errors(task.metrics(prediction, batch)),
        summarize_pose_errors(task.reference_metrics(batch, {})),
    )


def test_pose_training_beats_the_mean_camera(fit, predict):
    spec = load_task(ROOT / "tasks" / "pose")
    run_cfg, _ = load_run_config(
        spec.default_config,
        preset="smoke",
        # the head's learning is what this checks: no photometric refinement after it
        overrides=["task.data.train_scenes=2", "task.data.train_sets_per_scene=3", "task.refine.depth=none"],
    )
    torch.manual_seed(0)
    built = build_task_and_model(spec, run_cfg)
    task, model = built.task, built.model
    dataset = task.build_dataset("train")
    batch = task.collate([dataset[i] for i in range(len(dataset))])

    untrained, reference = _errors(task, model, batch, predict)
    for key in ("rotation_error_deg_median", "translation_error_median"):
        assert abs(untrained[key] - reference[key]) < 0.1 * reference[key], (key, untrained, reference)

    fit(task, model, batch, steps=STEPS, lr=2e-3)
    trained, reference = _errors(task, model, batch, predict)
    assert trained["rotation_error_deg_median"] <= 0.5 * reference["rotation_error_deg_median"], (
        trained,
        reference,
    )
    assert trained["translation_error_median"] <= 0.5 * reference["translation_error_median"], (
        trained,
        reference,
    )

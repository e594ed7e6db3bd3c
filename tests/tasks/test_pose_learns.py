"""The pose task learns.

From scratch: on a fixed tiny problem (6 generated camera sets, the smoke preset's sizes with the default's
frame, features and correspondences), a few dozen seeded training steps fit those sets' median rotation and
centre errors to at most half the mean-input-camera reference's. Untrained, the model is close to the
reference (its head starts near the identity in the mean camera's axes). This is a fit, not generalisation:
on held-out scenes that model's rotation error is 2.1x the reference's (measured; with 24 training
sets and 60 steps still 1.4x-1.9x).

Held out: a fresh pose head on the shipped model's features (`pretrained:pose-epio`, its head replaced),
trained on scenes of another seed, is scored on scenes of a third seed against the reference and the untrained
head. The evaluation-time refinement is off here (tests/geometry/test_photometric_alignment.py checks it)."""

from pathlib import Path

import torch

from equiperceiver.metrics import summarize_pose_errors
from equiperceiver.model.heads import PoseHead
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model, load_trained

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


HEAD_STEPS = 30


def test_a_fresh_pose_head_learns_what_carries_to_unseen_scenes(predict):
    """24 training sets (seed 660000) and 12 held-out sets (seed 770000), neither seen by the shipped model;
    30 AdamW steps of batch 6 on the head only. MEASURED
    """
    trained = load_trained(
        "pretrained:pose-epio",
        overrides=[
            "task.data.train_scenes=12",
            "task.data.train_sets_per_scene=2",
            "task.data.seed=660000",
            "task.data.eval_scenes=6",
            "task.data.eval_sets_per_scene=2",
            "task.data.eval_seed=770000",
            "task.refine.depth=none",
        ],
    )
    task, model = trained.task, trained.model.float()
    torch.manual_seed(0)
    model.head = PoseHead(model.head.mlp[0].in_features)
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith("head."))
    train, held_out = task.build_dataset("train"), task.build_dataset("eval")
    unseen = task.collate([held_out[i] for i in range(len(held_out))])
    key = "translation_error_median"
    untrained, reference = _errors(task, model, unseen, predict)

    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=2e-3)
    order = torch.randperm(len(train), generator=torch.Generator().manual_seed(0)).tolist() * 8
    model.train()
    for step in range(HEAD_STEPS):
        batch = task.collate([train[i] for i in order[6 * step : 6 * step + 6]])
        loss, _ = task.training_loss(model, batch, step=step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    ours, _ = _errors(task, model, unseen, predict)
    print(
        "held-out centre error: trained", ours[key], "untrained", untrained[key], "reference", reference[key]
    )
    assert ours[key] <= 0.8 * reference[key], (ours, reference)
    assert ours[key] <= 0.8 * untrained[key], (ours, untrained)

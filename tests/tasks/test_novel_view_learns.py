"""The novel-view depth task's default model learns: on a fixed tiny problem (4 generated camera sets, the
smoke preset's sizes with the default's plane-sweep costs), 100 seeded training steps bring the target
view's abs_rel on those sets to at most 0.7x the constant (training-median) predictor's (measured 0.12 vs
0.247 for three initialisation seeds; after 60 steps it was still 0.29-0.39), and on 8 target views of 4
held-out scenes (the evaluation seed, not trained on) to at most 0.75x the untrained model's (MEASURED).

What carries over to unseen scenes at this budget is the depth range, not more: held out, the trained model
is at the constant's level (0.89x-1.04x between steps 50 and 100; median-scaled 0.91x-0.98x the best
constant's; the same at 64x64 and with 24 training sets, measured). Beating the constant on
unseen scenes is checked on the shipped model (tests/tasks/test_shipped_task_models.py)."""

from pathlib import Path

import torch

from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]
STEPS = 100


def _abs_rel(task, model, batch, stats, predict) -> tuple[float, float]:
    prediction = predict(task, model, batch)
    ours = task.aggregate_metrics(task.metrics(prediction, batch))["abs_rel"]
    reference = task.aggregate_metrics(task.reference_metrics(batch, stats))["abs_rel"]
    return ours, reference


def test_novel_view_training_beats_the_constant_depth(fit, predict):
    spec = load_task(ROOT / "tasks" / "novel_view_depth")
    run_cfg, _ = load_run_config(
        spec.default_config,
        preset="smoke",
        overrides=[
            "model.matching.hypotheses=32",
            "task.data.train_scenes=2",
            "task.data.train_sets_per_scene=2",
            "task.data.eval_scenes=4",
            "task.data.eval_sets_per_scene=2",
        ],
    )
    torch.manual_seed(0)
    built = build_task_and_model(spec, run_cfg)
    task, model = built.task, built.model
    dataset = task.build_dataset("train")
    stats = task.train_statistics(dataset)
    batch = task.collate([dataset[i] for i in range(len(dataset))])
    held_out = task.build_dataset("eval")
    unseen = task.collate([held_out[i] for i in range(len(held_out))])
    untrained, constant = _abs_rel(task, model, unseen, stats, predict)

    fit(task, model, batch, steps=STEPS, lr=1e-3)
    ours, reference = _abs_rel(task, model, batch, stats, predict)
    assert ours <= 0.7 * reference, (ours, reference)
    ours_unseen, _ = _abs_rel(task, model, unseen, stats, predict)
    print(
        "abs_rel: trained views", ours, reference, "held out", ours_unseen, "untrained", untrained, constant
    )
    assert ours_unseen <= 0.75 * untrained, (ours_unseen, untrained, constant)

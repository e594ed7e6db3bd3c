"""One world-frame test for every registered task: invariant outputs stay, equivariant ones move with g.

A new plugin is covered without new test code: it only needs a ``smoke`` preset (whose eval set has 2
samples: their outputs must differ, or a constant-output model would pass). The DeFiNe baseline on the
same task is the negative control (its outputs change).
"""

import dataclasses

import pytest
import torch

from equiperceiver.geometry.se3 import random_se3
from equiperceiver.tasks import discover_tasks
from equiperceiver.train.config import load_run_config
from equiperceiver.train.loop import move_to
from equiperceiver.train.trained import build_task_and_model

TASKS, ERRORS = discover_tasks()


def test_every_builtin_task_loads():
    assert not ERRORS, ERRORS


def _setup(name, kind):
    spec = TASKS[name]
    run_cfg, _ = load_run_config(spec.default_config, preset="smoke")
    torch.manual_seed(0)
    built = build_task_and_model(
        spec, run_cfg, model_cfg=dataclasses.replace(run_cfg.model_config(), kind=kind)
    )
    task, model = built.task, built.model.eval()
    dataset = task.build_dataset("eval")
    batch = move_to(task.collate([dataset[i] for i in range(min(2, len(dataset)))]), torch.device("cpu"))
    return task, model, batch


def _change(task, pred_a, pred_b, g):
    keys = list(task.invariant_outputs)
    if task.equivariant_outputs:
        pred_a = task.apply_world_change(pred_a, g)
        keys = list(task.equivariant_outputs)
    worst = 0.0
    for k in keys:
        a, b = pred_a[k], pred_b[k]
        worst = max(worst, float((a - b).abs().max() / a.abs().max().clamp_min(1e-12)))
    return worst


# the float32 bound of the check, and 100x it: what a baseline's change and the difference between the
# outputs of two samples must exceed (a constant-output model passes the check trivially)
TOL = 1e-4
CHANGE = 1e-2


def _sample_difference(task, pred):
    """Relative difference of the checked outputs between the batch's first two samples."""
    keys = list(task.equivariant_outputs or task.invariant_outputs)
    assert pred[keys[0]].shape[0] >= 2, "the smoke preset's eval set needs 2 samples"
    return max(float((pred[k][0] - pred[k][1]).abs().max() / pred[k].abs().max()) for k in keys)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_task_outputs_follow_the_world_frame(name):
    task, model, batch = _setup(name, "epio")
    with torch.no_grad():
        ref = task.predict(model, batch)
        for seed in range(2):
            g = random_se3(
                translation_scale=2.0, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
            )
            assert _change(task, ref, task.predict(model, batch, new_from_old=g), g) <= TOL
    assert _sample_difference(task, ref) > CHANGE


@pytest.mark.parametrize("name", sorted(TASKS))
def test_baseline_on_the_task_is_not_invariant(name):
    task, model, batch = _setup(name, "define")
    g = random_se3(translation_scale=2.0, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        change = _change(task, task.predict(model, batch), task.predict(model, batch, new_from_old=g), g)
    assert change > CHANGE, change

"""``task.train_num_inputs`` of novel-view depth: each training step draws its input count from the list, the
training data carries the largest count, evaluation uses ``num_inputs``; a count the camera sets cannot give
is refused naming the key."""

from pathlib import Path

import pytest
import torch

from equiperceiver.config import ConfigError
from equiperceiver.tasks import load_task
from equiperceiver.train.config import load_run_config
from equiperceiver.train.trained import build_task_and_model

ROOT = Path(__file__).resolve().parents[2]
SMOKE_SETS = ["task.data.num_extra_views=3", "task.data.train_scenes=1", "task.data.train_sets_per_scene=2"]


def _built(*overrides: str):
    spec = load_task(ROOT / "tasks" / "novel_view_depth")
    run_cfg, _ = load_run_config(spec.default_config, preset="smoke", overrides=[*SMOKE_SETS, *overrides])
    torch.manual_seed(0)
    return build_task_and_model(spec, run_cfg)


class _CountingModel(torch.nn.Module):
    """Delegates to the real model and records how many input views each call got."""

    def __init__(self, model):
        super().__init__()
        self.model, self.counts = model, []

    def forward(self, views, queries):
        self.counts.append(views.num_views)
        return self.model(views, queries)


def test_each_step_trains_on_a_drawn_input_count():
    built = _built("task.train_num_inputs=[2,3,4]", "task.num_inputs=3")
    task = built.task
    train, evaluation = task.build_dataset("train"), task.build_dataset("eval")
    assert train[0]["views"].num_views == 4 and evaluation[0]["views"].num_views == 3
    assert train[0]["target"].cam_from_world.shape[0] == 1

    drawn = [task.step_num_inputs(step) for step in range(60)]
    assert set(drawn) == {2, 3, 4} and drawn == [task.step_num_inputs(step) for step in range(60)]

    batch = task.collate([train[0], train[1]])
    model = _CountingModel(built.model)
    steps = [drawn.index(n) for n in (2, 3, 4)]
    for step in steps:
        loss, _ = task.training_loss(model, batch, step=step)
        assert torch.isfinite(loss)
    assert model.counts == [2, 3, 4]


def test_without_the_list_every_step_uses_num_inputs():
    built = _built("task.num_inputs=3")
    task = built.task
    assert task.step_num_inputs(0) is None and task.build_dataset("train")[0]["views"].num_views == 3
    model = _CountingModel(built.model)
    batch = task.collate([task.build_dataset("train")[0]])
    task.training_loss(model, batch, step=0)
    assert model.counts == [3]


@pytest.mark.parametrize("counts", ["[2,5]", "[0]"])
def test_a_count_the_sets_cannot_give_is_refused(counts):
    with pytest.raises((ConfigError, ValueError), match="train_num_inputs"):
        _built(f"task.train_num_inputs={counts}")

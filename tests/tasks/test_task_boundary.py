"""The task boundary (#11): the registry rejects a task class that lacks a method, naming it; two task
folders of one name stay two tasks; older model keys that the task's contract now states are checked."""

import pytest
import torch

from equiperceiver.config import ConfigError
from equiperceiver.containers import PointCloud, PointQueries, RayQueries, Views
from equiperceiver.model import DepthHead, ModelContract
from equiperceiver.model.contract import drop_legacy_model_keys
from equiperceiver.tasks import TaskLoadError, discover_tasks, load_task
from equiperceiver.tasks.interface import Task
from equiperceiver.tasks.registry import load_task_folder

TASK_FILE = """
from dataclasses import dataclass
from torch import nn
from equiperceiver.tasks import Task, TaskSpec

@dataclass
class Cfg:
    size: int = {size}

class MyTask(Task):
{methods}

TASK = TaskSpec(name="{name}", description="{name} at {size}", config_class=Cfg, build=MyTask)
"""
ALL = {
    "build_dataset": "def build_dataset(self, split, source=None): return [1, 2]",
    "head_factory": "def head_factory(self, width): return nn.Linear(width, 1)",
    "training_loss": "def training_loss(self, model, batch, *, step): return 0.0, {}",
    "predict": "def predict(self, model, batch, *, new_from_old=None): return {}",
    "metrics": "def metrics(self, prediction, batch): return []",
}


def _task_folder(root, folder, *, name="mini", size=1, skip=(), extra=""):
    methods = ["def __init__(self, cfg): self.cfg = cfg"] + [
        code for key, code in ALL.items() if key not in skip
    ]
    body = "\n".join(f"    {code}" for code in methods) + extra
    path = root / folder
    path.mkdir(parents=True)
    (path / "task.py").write_text(TASK_FILE.format(name=name, size=size, methods=body))
    return path


def test_a_complete_task_writes_five_methods_and_gets_the_rest(tmp_path):
    spec = load_task_folder(_task_folder(tmp_path, "mini"))
    task = spec.build(spec.config_class())
    assert task.collate([{"x": torch.ones(2)}])["x"].shape == (1, 2)
    assert task.train_statistics([]) == {} and task.reference_metrics({}, {}) == []
    assert task.export({}, {}, tmp_path, prefix="p") == []
    assert task.aggregate_metrics([{"a": 1.0}, {"a": 3.0}, {"a": float("nan")}]) == {"a": 2.0}
    contract = task.model_contract()
    assert (contract.inputs, contract.queries, contract.point_normals) == (Views, RayQueries, False)


@pytest.mark.parametrize("missing", ["metrics", "predict", "training_loss"])
def test_a_task_missing_a_method_is_rejected_at_discovery_with_its_name(tmp_path, missing):
    _task_folder(tmp_path, "good", name="good")
    _task_folder(tmp_path, "bad", name="bad", skip=(missing,))
    found, errors = discover_tasks([tmp_path])
    assert "good" in found and "bad" not in found
    assert len(errors) == 1 and errors[0].plugin.endswith("bad")
    assert f"does not implement {missing}" in str(errors[0]) and "MyTask" in str(errors[0])
    with pytest.raises(TaskLoadError, match=f"does not implement {missing}"):
        load_task(tmp_path / "bad")


def test_an_equivariant_task_must_say_how_its_outputs_move(tmp_path):
    folder = _task_folder(tmp_path, "eq", extra='\n    equivariant_outputs = ("pose",)\n')
    with pytest.raises(TaskLoadError, match="does not implement apply_world_change"):
        load_task_folder(folder)


def test_a_task_with_an_unknown_query_type_is_rejected(tmp_path):
    folder = _task_folder(tmp_path, "q", extra="\n    queries = int\n")
    with pytest.raises(TaskLoadError, match="queries"):
        load_task_folder(folder)


def test_two_task_folders_of_one_name_stay_distinct(tmp_path):
    a = load_task_folder(_task_folder(tmp_path / "first", "same_name", name="alpha", size=1))
    b = load_task_folder(_task_folder(tmp_path / "second", "same_name", name="beta", size=2))
    assert (a.name, b.name) == ("alpha", "beta")
    assert a.config_class().size == 1 and b.config_class().size == 2
    assert a.build is not b.build


def test_legacy_model_keys_are_checked_against_the_contract_and_dropped():
    views = ModelContract(Views, RayQueries, DepthHead)
    saved = {
        "kind": "epio",
        "inputs": "views",
        "decoder": {"query": "rays", "width": 8},
        "points": {"normals": True},
    }
    assert drop_legacy_model_keys(saved, views) == {"kind": "epio", "decoder": {"width": 8}, "points": {}}
    assert saved["decoder"] == {"query": "rays", "width": 8}  # the input is not changed
    clouds = ModelContract(PointCloud, PointQueries, DepthHead, point_normals=False)
    with pytest.raises(ValueError, match="model.points.normals: True contradicts the task"):
        drop_legacy_model_keys({"inputs": "points", "points": {"normals": True}}, clouds)
    with pytest.raises(
        ValueError, match="model.inputs: 'points' contradicts the task, which declares 'views'"
    ):
        drop_legacy_model_keys({"inputs": "points"}, views)


def test_a_run_config_naming_other_inputs_than_the_task_is_a_config_error():
    from equiperceiver.train.config import RunConfig
    from equiperceiver.train.trained import build_task_and_model

    spec = load_task("stereo_depth")
    run = RunConfig(model={"preset": "epio_small", "inputs": "points"}, task={})
    with pytest.raises(ConfigError, match="model.inputs"):
        build_task_and_model(spec, run)


def test_the_task_base_class_lists_exactly_five_abstract_methods():
    assert sorted(Task.__abstractmethods__) == sorted(ALL)

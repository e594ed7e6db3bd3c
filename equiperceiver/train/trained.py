"""A task and its model: :func:`build_task_and_model` (fresh weights, for training and tests) and
:func:`load_trained`, a trained model rebuilt from its checkpoint: the task (by its registered name), the
typed run config and the model with its weights. The one place that turns a checkpoint folder into a model.

Trust: loading a checkpoint never imports code the checkpoint names. Its ``task`` is looked up among the
registered tasks (built-in folders of this install, installed entry points); its ``task_source`` is
ignored. A task folder is imported only when the user passes it (``task=PATH``, the CLI's ``--task``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch


@dataclass
class TaskAndModel:
    """A task built from its typed config and the model built for its contract (fresh weights)."""

    task: object
    task_config: object
    model: torch.nn.Module
    model_config: object


def build_task_and_model(spec, run_cfg, *, model_cfg=None) -> TaskAndModel:
    """Build the task of ``spec`` from ``run_cfg.task`` and the model of ``run_cfg.model`` (or ``model_cfg``)
    for the task's model contract. The one place a task meets its model: training, loading and tests.

    Raises ConfigError naming the key for a task or model config that does not fit, TaskLoadError when the
    built task lacks a method the run loop calls."""
    from equiperceiver.config import ConfigError, from_dict
    from equiperceiver.model import build_model
    from equiperceiver.model.contract import drop_legacy_model_keys
    from equiperceiver.tasks.interface import missing_members
    from equiperceiver.tasks.registry import TaskLoadError

    task_cfg = from_dict(spec.config_class, run_cfg.task, path="task")
    task = spec.build(task_cfg)
    missing = missing_members(type(task))
    if missing:
        raise TaskLoadError(
            spec.source or spec.name,
            f"task class {type(task).__name__} does not implement "
            f"{', '.join(missing)} (see equiperceiver.tasks.Task)",
        )
    contract = task.model_contract()
    if model_cfg is None:
        model_cfg = run_cfg.model_config(contract)
    elif isinstance(model_cfg, dict):
        from equiperceiver.model.config import ModelConfig
        from equiperceiver.train.config import check_model_sizes

        try:
            model_cfg = from_dict(ModelConfig, drop_legacy_model_keys(model_cfg, contract), path="model")
        except ValueError as err:
            raise ConfigError(f"model: {err}") from None
        check_model_sizes(model_cfg)  # before any module is built: a non-positive size names its key
    try:
        model = build_model(model_cfg, contract)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return TaskAndModel(task=task, task_config=task_cfg, model=model, model_config=model_cfg)


@dataclass
class Trained:
    """``path`` the checkpoint folder; ``saved`` its config.yaml; ``spec``/``task``/``run`` the task and
    typed run config; ``model`` in eval mode on the CPU."""

    path: Path
    saved: dict
    spec: object
    task: object
    run: object
    model: torch.nn.Module


def load_trained(
    path: str | Path, *, task: str | Path | None = None, overrides: list[str] | None = None
) -> Trained:
    """Rebuild the model of checkpoint ``path`` (run folder, checkpoint folder or ``pretrained:NAME``): the
    one loader (``eval``, ``export``, ``reconstruct``, tests). Model keys of older checkpoints that the task's
    contract now states (``inputs``, ``decoder.query``, ``points.normals``) are checked against it and
    dropped.

    ``task``: a task folder (or name) chosen by the user instead of the checkpoint's registered task name;
    it must define the task the checkpoint was trained on. ``overrides``: ``key=value`` over the saved
    run config. Every mismatch is a CheckpointError naming the checkpoint's file.
    """
    from equiperceiver.config import ConfigError, from_dict, merge, parse_overrides
    from equiperceiver.tasks import TaskLoadError, load_registered_task, load_task
    from equiperceiver.train.checkpoint import (
        CONFIG_FILE,
        CheckpointError,
        find_checkpoint,
        load_weights,
        read_checkpoint_config,
    )
    from equiperceiver.train.config import RunConfig, check_model_sizes

    ckpt = find_checkpoint(path)
    saved = read_checkpoint_config(ckpt)
    if task is not None:
        spec = load_task(task)
        if spec.name != saved["task"]:
            raise TaskLoadError(
                str(task),
                f"defines task {spec.name!r}, but {ckpt / CONFIG_FILE} was trained on {saved['task']!r}",
            )
    else:
        spec = load_registered_task(saved["task"])
    run_data = merge(saved["run"], parse_overrides(overrides)) if overrides else saved["run"]
    try:
        run_cfg = from_dict(RunConfig, run_data)
        from_dict(
            spec.config_class, run_cfg.task, path="task"
        )  # checked here: a bad task section names the run config
    except ConfigError as err:
        if overrides:
            raise  # most likely the user's override: exit 2, named by its key
        raise CheckpointError(
            f"{ckpt / CONFIG_FILE}: run config does not fit task {spec.name}: {err}"
        ) from None
    try:
        built = build_task_and_model(spec, run_cfg, model_cfg=saved["model"])
        check_model_sizes(built.model_config)
    except (ConfigError, ValueError) as err:
        raise CheckpointError(f"{ckpt / CONFIG_FILE}: model config is not valid: {err}") from None
    load_weights(built.model, ckpt)
    return Trained(path=ckpt, saved=saved, spec=spec, task=built.task, run=run_cfg, model=built.model.eval())

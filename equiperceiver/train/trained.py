"""A trained model rebuilt from its checkpoint: the task (by its registered name), the typed run config
and the model with its weights. The one place that turns a checkpoint folder into a model.

Trust: loading a checkpoint never imports code the checkpoint names. Its ``task`` is looked up among the
registered tasks (built-in folders of this install, installed entry points); its ``task_source`` is
ignored. A task folder is imported only when the user passes it (``task=PATH``, the CLI's ``--task``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch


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


def load_trained(path: str | Path, *, task: str | Path | None = None, overrides: list[str] | None = None) -> Trained:
    """Rebuild the model of checkpoint ``path`` (run folder, checkpoint folder or ``pretrained:NAME``).

    ``task``: a task folder (or name) chosen by the user instead of the checkpoint's registered task name;
    it must define the task the checkpoint was trained on. ``overrides``: ``key=value`` over the saved
    run config. Every mismatch is a CheckpointError naming the checkpoint's file.
    """
    from equiperceiver.config import ConfigError, from_dict, merge, parse_overrides
    from equiperceiver.model import build_model
    from equiperceiver.model.config import ModelConfig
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
            raise TaskLoadError(str(task), f"defines task {spec.name!r}, but {ckpt / CONFIG_FILE} was trained on "
                                           f"{saved['task']!r}")
    else:
        spec = load_registered_task(saved["task"])
    run_data = merge(saved["run"], parse_overrides(overrides)) if overrides else saved["run"]
    try:
        run_cfg = from_dict(RunConfig, run_data)
        task_cfg = from_dict(spec.config_class, run_cfg.task, path="task")
    except ConfigError as err:
        if overrides:
            raise  # most likely the user's override: exit 2, named by its key
        raise CheckpointError(f"{ckpt / CONFIG_FILE}: run config does not fit task {spec.name}: {err}") from None
    try:
        model_cfg = from_dict(ModelConfig, saved["model"], path="model")
        check_model_sizes(model_cfg)
    except (ConfigError, ValueError) as err:
        raise CheckpointError(f"{ckpt / CONFIG_FILE}: model config is not valid: {err}") from None
    built = spec.build(task_cfg)
    model = build_model(model_cfg, head_factory=built.head_factory)
    load_weights(model, ckpt)
    return Trained(path=ckpt, saved=saved, spec=spec, task=built, run=run_cfg, model=model.eval())

"""A trained model rebuilt from its checkpoint: the task (by its registered name), the typed run config
and the model with its weights."""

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


def load_trained(path: str | Path) -> Trained:
    from equiperceiver.config import from_dict
    from equiperceiver.model import build_model
    from equiperceiver.model.config import ModelConfig
    from equiperceiver.plugins import load_task
    from equiperceiver.train.checkpoint import find_checkpoint, load_weights, read_checkpoint_config
    from equiperceiver.train.config import RunConfig

    ckpt = find_checkpoint(path)
    saved = read_checkpoint_config(ckpt)
    source = saved.get("task_source", "")
    spec = load_task(source if source and Path(source).is_dir() else saved["task"])
    run_cfg = from_dict(RunConfig, saved["run"])
    task = spec.build(from_dict(spec.config_class, run_cfg.task, path="task"))
    model = build_model(from_dict(ModelConfig, saved["model"]), head_factory=task.head_factory)
    load_weights(model, ckpt)
    return Trained(path=ckpt, saved=saved, spec=spec, task=task, run=run_cfg, model=model.eval())

"""What a task plugin provides. A task is composition: data, queries, head, loss, metrics, exports."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Protocol, runtime_checkable

import torch
from torch import nn
from torch.utils.data import Dataset


@runtime_checkable
class Task(Protocol):
    """The object a :class:`TaskSpec` builds from its config. The run loop only calls these.

    ``batch`` is whatever :meth:`collate` returns (image tasks carry their input views as
    ``batch["views"]``, a batched :class:`~equiperceiver.data.Views`); the task itself moves inputs and
    queries to another world frame in :meth:`predict`.

    Optional members the run loop uses when present:

    * ``apply_world_change(prediction, g) -> prediction`` (required for ``output_kind = "equivariant"``):
      the prediction as it must read after the world frame changes by ``g (4, 4)``;
    * ``aggregate_metrics(rows) -> dict``: how per-image metrics become one number each (default:
      the mean; e.g. a pose task adds medians).
    """

    #: how the task's main outputs respond to a world-frame change ``g``: ``"invariant"`` (depth,
    #: occupancy: unchanged) or ``"equivariant"`` (poses: move with ``g``).
    output_kind: Literal["invariant", "equivariant"]
    #: keys of :meth:`predict`'s result that must not change under a world-frame change
    invariant_outputs: tuple[str, ...]
    #: for equivariant tasks: keys that move with ``g``, mapped by ``apply_world_change(prediction, g)``
    equivariant_outputs: tuple[str, ...] = ()

    def build_dataset(self, split: Literal["train", "eval"], source: str | None = None) -> Dataset:
        """``source`` overrides the configured data (``equiperceiver eval --data``)."""
        ...

    def collate(self, samples: list) -> dict: ...

    def head_factory(self, width: int) -> nn.Module:
        """The head on the decoder features ``(B, Q, width)``."""
        ...

    def training_loss(self, model: nn.Module, batch: dict, *, step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """Build the step's queries and targets (augmentations included), run the model, return the loss."""
        ...

    def predict(self, model: nn.Module, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Evaluation forward pass. With ``new_from_old (4, 4)`` every input and query camera is first
        moved to that world frame; returned predictions are in the task's own output convention."""
        ...

    def metrics(self, prediction: dict, batch: dict) -> list[dict[str, float]]:
        """Per-image metrics (one dict per image; the run averages them)."""
        ...

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict[str, float]]:
        """Metrics of a trivial reference predictor (e.g. constant depth), to show learning happened."""
        ...

    def train_statistics(self, dataset: Dataset) -> dict[str, float]:
        """Statistics of the training data a reference predictor needs (e.g. the median depth)."""
        ...

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
        """Write what a person wants to look at (PNG previews, meshes); return the paths."""
        ...


@dataclass(frozen=True)
class TaskSpec:
    """A registered task: ``build(task_config) -> Task``, with ``config_class`` the task's typed config.

    ``default_config`` is the YAML holding the task's default run config (sections ``model``,
    ``train``, ``eval``, ``task`` and optional ``presets``).
    """

    name: str
    description: str
    config_class: type
    build: Callable[[Any], Task]
    default_config: Path | None = None
    source: str = field(default="", compare=False)  # where it was found (folder path or entry point)

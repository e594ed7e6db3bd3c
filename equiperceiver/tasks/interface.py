"""What a task plugin provides: a :class:`TaskSpec` naming a :class:`Task` class and its typed config.

The contract is :class:`Task` itself: its abstract methods are what a task writes (:data:`REQUIRED_METHODS`),
the methods it implements are the defaults the run loop may also call (:data:`DEFAULT_METHODS`), and its
class attributes ``inputs`` and ``queries`` (plus ``head_factory``) declare the model contract. The batch
keys tasks and the core share are :class:`Batch`.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Literal, TypedDict

import torch
from torch import nn
from torch.utils.data import Dataset

from equiperceiver.containers import RayQueries, Views
from equiperceiver.metrics.averages import mean_metrics
from equiperceiver.model.contract import ModelContract


class Batch(TypedDict, total=False):
    """What :meth:`Task.collate` returns and ``training_loss`` / ``predict`` / ``metrics`` / ``export``
    read: a plain dict. These keys mean the same in every task and in the core (``predict``,
    ``visualize`` and the shipped tasks build or read them); a task adds its own beside them (the
    point-cloud task: ``cloud``, ``queries``, ``occupancy``, ...).

    * ``views``: the model's input :class:`~equiperceiver.containers.Views`, batched ``(B, V, ...)``
      (image tasks);
    * ``target``: the query camera of a task that predicts for another view, ``Views (B, 1, ...)`` with its
      GT (novel-view depth, pose); never a model input;
    * ``index``: ``(B,)`` dataset indices of the samples, the key of per-sample randomness
      (:func:`~equiperceiver.tasks.toolkit.seeding.keyed_generator`).

    What ``predict`` returns is the task's own (``invariant_outputs`` / ``equivariant_outputs`` name the
    keys that a world-frame change keeps or moves); the depth tasks' keys are
    :class:`~equiperceiver.tasks.toolkit.depth_evaluation.DepthPrediction`.
    """

    views: Views
    target: Views
    index: torch.Tensor


class Task(ABC):
    """The object a :class:`TaskSpec` builds from its config; the run loop only calls these methods.

    ``batch`` is whatever :meth:`collate` returns (keys: :class:`Batch`); the task itself moves inputs and
    queries to another world frame in :meth:`predict`.
    """

    #: the model contract: the input container the task feeds the model (``Views`` or ``PointCloud``)
    inputs: ClassVar[type] = Views
    #: ... and its query container (``RayQueries``, ``PointQueries`` or ``ImageQueries``); the head is
    #: :meth:`head_factory`
    queries: ClassVar[type] = RayQueries
    #: point-cloud inputs only: the clouds carry normals (sizes the model's point tokens)
    point_normals: bool = False
    #: keys of :meth:`predict`'s result that must not change under a world-frame change (depth, occupancy)
    invariant_outputs: tuple[str, ...] = ()
    #: keys that move with a world-frame change ``g`` (poses), mapped by :meth:`apply_world_change`
    equivariant_outputs: tuple[str, ...] = ()
    #: metric columns of the printed summaries (default: the first six metric names)
    summary_metrics: tuple[str, ...] = ()

    # --- what a task writes ---------------------------------------------------------------------
    @abstractmethod
    def build_dataset(self, split: Literal["train", "eval"], source: str | None = None) -> Dataset:
        """``source`` overrides the configured data (``equiperceiver eval --data``)."""

    @abstractmethod
    def head_factory(self, width: int) -> nn.Module:
        """The head on the decoder features ``(B, Q, width)``."""

    @abstractmethod
    def training_loss(
        self, model: nn.Module, batch: Batch, *, step: int
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Build the step's queries and targets (augmentations included), run the model, return the loss."""

    @abstractmethod
    def predict(
        self, model: nn.Module, batch: Batch, *, new_from_old: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Evaluation forward pass. With ``new_from_old (4, 4)`` every input and query camera is first
        moved to that world frame; returned predictions are in the task's own output convention."""

    @abstractmethod
    def metrics(self, prediction: dict, batch: Batch) -> list[dict[str, float]]:
        """Per-image metrics (one dict per image; :meth:`aggregate_metrics` makes one number each)."""

    # --- defaults -------------------------------------------------------------------------------
    def model_contract(self) -> ModelContract:
        """What the model is built for: ``inputs``, ``queries``, ``head_factory`` and ``point_normals``."""
        return ModelContract(
            inputs=self.inputs, queries=self.queries, head=self.head_factory, point_normals=self.point_normals
        )

    def collate(self, samples: list) -> Batch:
        """Stack samples; :class:`Views` values become batched views (``collate_views``)."""
        from equiperceiver.data.collate import collate_views

        return collate_views(samples)

    def train_statistics(self, dataset: Dataset) -> dict[str, float]:
        """Statistics of the training data a reference predictor needs (e.g. the median depth); none by
        default."""
        return {}

    def reference_metrics(self, batch: Batch, train_statistics: dict) -> list[dict[str, float]]:
        """Metrics of a trivial reference predictor (e.g. constant depth), to show learning happened; none by
        default."""
        return []

    def export(self, prediction: dict, batch: Batch, out_dir: Path, *, prefix: str) -> list[Path]:
        """Write what a person wants to look at (PNG previews, meshes); return the paths. Nothing by
        default."""
        return []

    def aggregate_metrics(self, rows: list[dict[str, float]]) -> dict[str, float]:
        """Per-image metrics -> one number each: the mean (NaN skipped) by default; e.g. a pose task adds
        medians."""
        return mean_metrics(rows)

    def apply_world_change(self, prediction: dict, g: torch.Tensor) -> dict:
        """The prediction as it must read after the world frame changes by ``g (4, 4)``: needed (and
        checked at discovery) when ``equivariant_outputs`` is not empty."""
        if self.equivariant_outputs:
            raise NotImplementedError(
                f"{type(self).__name__}: equivariant_outputs {self.equivariant_outputs} need "
                "apply_world_change"
            )
        return prediction

    def dataset_report(self, model: nn.Module, dataset: Dataset, *, device: torch.device) -> dict:
        """Extra entries for ``metrics.json`` after evaluating ``dataset`` (e.g. stereo depth: the agreement
        of a ``colmap:`` source's predictions with its sparse points); none by default."""
        return {}


def _is_abstract(member) -> bool:
    return getattr(member, "__isabstractmethod__", False)


#: the methods every task writes: :class:`Task`'s abstract methods, in declaration order
REQUIRED_METHODS = tuple(
    name for name, member in vars(Task).items() if inspect.isfunction(member) and _is_abstract(member)
)
#: the methods the run loop also calls, with defaults in :class:`Task`: every other public method it defines
DEFAULT_METHODS = tuple(
    name
    for name, member in vars(Task).items()
    if inspect.isfunction(member) and not name.startswith("_") and not _is_abstract(member)
)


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


def missing_members(cls: type) -> list[str]:
    """What task class ``cls`` lacks, by name: abstract methods it did not write (a :class:`Task`
    subclass) or, for a class that does not derive from :class:`Task`, every method the run loop calls
    that it does not have; plus ``apply_world_change`` when it declares ``equivariant_outputs``."""
    if isinstance(cls, type) and issubclass(cls, Task):
        missing = [m for m in REQUIRED_METHODS if m in getattr(cls, "__abstractmethods__", ())]
        if getattr(cls, "equivariant_outputs", ()) and cls.apply_world_change is Task.apply_world_change:
            missing.append("apply_world_change")
        return missing
    return [m for m in REQUIRED_METHODS + DEFAULT_METHODS if not callable(getattr(cls, m, None))]

"""What depth-predicting task plugins share (stereo depth, novel-view depth): :class:`DepthTask`, the task
base whose prediction, metrics, statistics, reference and previews come from its
:class:`~equiperceiver.tasks.toolkit.depth_evaluation.DepthEvaluation`.

The helpers live by job and are re-exported here (``from equiperceiver.tasks.toolkit.depth_task import
...`` keeps working): :mod:`~equiperceiver.tasks.toolkit.depth_rays` (training rays from posed depth maps),
:mod:`~equiperceiver.tasks.toolkit.depth_losses` (log-L1, Laplace NLL),
:mod:`~equiperceiver.tasks.toolkit.depth_evaluation` (dense prediction, metrics, reference) and
:mod:`~equiperceiver.tasks.toolkit.depth_previews` (PNGs).
"""

from __future__ import annotations

from pathlib import Path

import torch

from equiperceiver.containers import RayQueries, Views
from equiperceiver.tasks.interface import Batch, Task
from equiperceiver.tasks.toolkit.depth_evaluation import (
    DepthEvaluation,
    DepthPrediction,
    constant_depth_metrics,
    gt_at_pixels,
    median_training_depth,
    per_image_depth_metrics,
    predict_depth_maps,
)
from equiperceiver.tasks.toolkit.depth_losses import (
    laplace_scale_nll,
    log_depth_errors,
    log_l1_per_sample,
    two_part_log_l1,
)
from equiperceiver.tasks.toolkit.depth_previews import write_depth_previews, write_map_previews
from equiperceiver.tasks.toolkit.depth_rays import (
    DepthRays,
    sample_depth_rays,
    sample_rays_per_view,
    sample_view_rays,
    stack_depth_rays,
    valid_depth,
)

__all__ = [
    "DepthEvaluation",
    "DepthPrediction",
    "DepthRays",
    "DepthTask",
    "constant_depth_metrics",
    "gt_at_pixels",
    "laplace_scale_nll",
    "log_depth_errors",
    "log_l1_per_sample",
    "median_training_depth",
    "per_image_depth_metrics",
    "predict_depth_maps",
    "sample_depth_rays",
    "sample_rays_per_view",
    "sample_view_rays",
    "stack_depth_rays",
    "two_part_log_l1",
    "valid_depth",
    "write_depth_previews",
    "write_map_previews",
]


class DepthTask(Task):
    """A :class:`~equiperceiver.tasks.Task` predicting depth of posed views along rays, evaluated by the
    :class:`DepthEvaluation` it passes to ``__init__``: a depth task writes ``build_dataset``,
    ``head_factory`` and ``training_loss``; prediction, metrics, reference and previews come from
    ``self.evaluation``."""

    inputs = Views
    queries = RayQueries
    invariant_outputs = ("depth",)
    summary_metrics = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "abs_rel_median_scaled")

    def __init__(self, evaluation: DepthEvaluation):
        self.evaluation = evaluation

    def predict(self, model, batch: Batch, *, new_from_old: torch.Tensor | None = None) -> DepthPrediction:
        return self.evaluation.predict(model, batch, new_from_old=new_from_old)

    def metrics(self, prediction: DepthPrediction, batch: Batch) -> list[dict]:
        return self.evaluation.metrics(prediction, batch)

    def train_statistics(self, dataset) -> dict:
        return self.evaluation.train_statistics(dataset)

    def reference_metrics(self, batch: Batch, train_statistics: dict) -> list[dict]:
        return self.evaluation.reference_metrics(batch, train_statistics)

    def export(self, prediction: DepthPrediction, batch: Batch, out_dir: Path, *, prefix: str) -> list[Path]:
        return self.evaluation.export(prediction, batch, out_dir, prefix=prefix)

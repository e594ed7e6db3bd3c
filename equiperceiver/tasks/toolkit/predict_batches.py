"""A task's predictions over a whole dataset, batch by batch (e.g. for :meth:`Task.dataset_report`)."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import nn
from torch.utils.data import Dataset

from equiperceiver.devices import move_to
from equiperceiver.tasks.interface import Task


def predict_batches(
    task: Task, model: nn.Module, dataset: Dataset, *, device, batch_size: int = 4
) -> Iterator[tuple[list[int], dict]]:
    """``(indices, task.predict(model, batch))`` for consecutive batches of ``dataset`` in order: the
    samples collated by ``task.collate``, moved to ``device``; the model in eval mode, no gradients."""
    model.eval()
    for start in range(0, len(dataset), batch_size):
        indices = list(range(start, min(start + batch_size, len(dataset))))
        with torch.no_grad():
            batch = move_to(task.collate([dataset[k] for k in indices]), device)
            prediction = task.predict(model, batch)
        yield indices, prediction

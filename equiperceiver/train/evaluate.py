"""Evaluation in the dataset's frame and in random SE(3) world frames, plus a trivial reference predictor."""

from __future__ import annotations

from pathlib import Path

import torch
from tqdm import tqdm

from equiperceiver.devices import move_to
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.metrics.averages import mean_metrics  # noqa: F401 - re-exported for callers
from equiperceiver.train.config import EvalConfig


def random_frames(cfg: EvalConfig, dtype=torch.float64) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(cfg.seed)
    return [
        random_se3(translation_scale=cfg.translation_scale, dtype=dtype, generator=gen)
        for _ in range(cfg.random_frames)
    ]


@torch.no_grad()
def evaluate(
    task,
    model,
    dataset,
    *,
    cfg: EvalConfig,
    device: torch.device,
    train_statistics: dict,
    preview_dir: Path | None = None,
    progress: bool = True,
) -> dict:
    """``{"dataset": metrics, "random_se3": metrics, "reference": metrics, "num_images": n,
    "previews": [...]}``.

    ``random_se3`` averages over ``cfg.random_frames`` frames (the same frames for every batch);
    per-frame means are kept under ``random_se3_per_frame``.
    """
    model.eval()
    aggregate = task.aggregate_metrics
    frames = random_frames(cfg)
    rows = {"dataset": [], "reference": []}
    per_frame = [[] for _ in frames]
    previews: list[str] = []
    n = len(dataset)
    batches = [list(range(i, min(i + cfg.batch_size, n))) for i in range(0, n, cfg.batch_size)]
    if cfg.max_batches:
        batches = batches[: cfg.max_batches]
    for b, indices in enumerate(
        tqdm(batches, desc="eval", unit="batch", disable=not progress, dynamic_ncols=True)
    ):
        batch = move_to(task.collate([dataset[i] for i in indices]), device)
        pred = task.predict(model, batch)
        rows["dataset"] += task.metrics(pred, batch)
        rows["reference"] += task.reference_metrics(batch, train_statistics)
        for k, g in enumerate(frames):
            per_frame[k] += task.metrics(task.predict(model, batch, new_from_old=g), batch)
        if preview_dir is not None and b < cfg.previews:
            previews += [str(p) for p in task.export(pred, batch, preview_dir, prefix=f"eval_{b:03d}")]
    frame_means = [aggregate(r) for r in per_frame]
    random = (
        {k: sum(m[k] for m in frame_means) / len(frame_means) for k in frame_means[0]} if frame_means else {}
    )
    return {
        "dataset": aggregate(rows["dataset"]),
        "random_se3": random,
        "random_se3_per_frame": frame_means,
        "reference": aggregate(rows["reference"]),
        "num_images": len(rows["dataset"]),
        "previews": previews,
    }

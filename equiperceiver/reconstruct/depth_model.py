"""Metric depth from a trained stereo checkpoint, for (reference, partner) pairs of posed images.

The task is rebuilt from the checkpoint's own config through the plugin registry (never by
importing a task module): the checkpoint names its task, the task's typed config and model config
are read back, the weights loaded. A pair is resized to the checkpoint's training resolution
(``run.task.data.height/width``; intrinsics scale with the images, so every pixel keeps its ray),
the task's ``predict`` returns z-depth for both views (``prediction["depth"] (B, 2, h, w)``), and
the depth is upsampled back (bilinear, pixel centres aligned). A view paired with several partners
gets the per-pixel median of its predictions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from equiperceiver.data.views import Views


class CheckpointDepth:
    """A stereo depth predictor loaded from ``path`` (a run folder or its ``checkpoint/``)."""

    def __init__(self, path: str | Path, *, device: str = "cpu"):
        from equiperceiver.config import from_dict
        from equiperceiver.model import build_model
        from equiperceiver.model.config import ModelConfig
        from equiperceiver.plugins import load_task
        from equiperceiver.train.checkpoint import (
            find_checkpoint,
            load_weights,
            read_checkpoint_config,
        )
        from equiperceiver.train.config import RunConfig
        from equiperceiver.train.run import choose_device

        self.path = find_checkpoint(path)
        saved = read_checkpoint_config(self.path)
        source = saved.get("task_source", "")
        self.spec = load_task(source if source and Path(source).is_dir() else saved["task"])
        run_cfg = from_dict(RunConfig, saved["run"])
        self.task = self.spec.build(from_dict(self.spec.config_class, run_cfg.task, path="task"))
        data = (saved["run"].get("task") or {}).get("data") or {}
        if "height" not in data or "width" not in data:
            raise ValueError(f"{self.path}: the checkpoint's config has no run.task.data.height/width (training resolution)")
        self.size = (int(data["height"]), int(data["width"]))
        self.device = choose_device(device)
        self.model = build_model(from_dict(ModelConfig, saved["model"]), head_factory=self.task.head_factory)
        load_weights(self.model, self.path)
        self.model.to(self.device).eval()
        self.model_kind = saved["model"].get("kind", "?")

    def _pair_views(self, views: Views, i: int, j: int) -> Views:
        """Views ``i, j`` resized to the training size; depth unknown (zeros, mask False)."""
        h, w = views.image_size
        th, tw = self.size
        images = F.interpolate(views.images[[i, j]], size=(th, tw), mode="bilinear", align_corners=False, antialias=True)
        scale = torch.tensor([tw / w, th / h, 1.0], dtype=views.intrinsics.dtype)
        intrinsics = scale[:, None] * views.intrinsics[[i, j]]
        return Views(images=images, intrinsics=intrinsics, cam_from_world=views.cam_from_world[[i, j]],
                     depth=torch.zeros(2, th, tw), mask=torch.zeros(2, th, tw, dtype=torch.bool))

    @torch.no_grad()
    def predict_pairs(self, views: Views, pairs: list[tuple[int, int]], *, batch_size: int = 4,
                      progress=None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per pair ``(i, j)``: metric z-depth ``(H, W)`` of view i and of view j at the views' size."""
        h, w = views.image_size
        out = []
        for start in range(0, len(pairs), batch_size):
            chunk = pairs[start:start + batch_size]
            samples = [{"views": self._pair_views(views, i, j), "index": start + k} for k, (i, j) in enumerate(chunk)]
            batch = self.task.collate(samples)
            batch["views"] = batch["views"].to(self.device)
            prediction = self.task.predict(self.model, batch)
            if "depth" not in prediction:
                raise ValueError(f"task {self.spec.name} of {self.path} predicts no 'depth' (keys: {sorted(prediction)}): "
                                 "reconstruction needs a depth task such as stereo_depth")
            depth = prediction["depth"].float().cpu()  # (B, 2, h', w') z-depth
            depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False).numpy()
            out.extend((d[0], d[1]) for d in depth)
            if progress is not None:
                progress.update(len(chunk))
        return out


def depth_from_pairs(num_views: int, pairs: list[tuple[int, int]], predictions: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """``(V, H, W)``: per view the per-pixel median of the depths predicted for it over its pairs (0 if none)."""
    per_view: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    for (i, j), (di, dj) in zip(pairs, predictions):
        per_view[i].append(di)
        per_view[j].append(dj)
    shape = predictions[0][0].shape
    out = np.zeros((num_views,) + shape, dtype=np.float32)
    for v, maps in enumerate(per_view):
        if maps:
            out[v] = np.median(np.stack(maps), axis=0)
    return out

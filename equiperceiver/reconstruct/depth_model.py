"""Metric depth from a trained stereo checkpoint, for (reference, partner) pairs of posed images.

The task is rebuilt from the checkpoint's own config by :func:`~equiperceiver.train.trained.load_trained`:
the checkpoint names its task by registered name (never a folder to import; ``task=PATH`` is the
user's explicit choice), the task's typed config and model config are read back, the weights loaded. A pair is resized to the checkpoint's training resolution
(``run.task.data.height/width``; intrinsics scale with the images, so every pixel keeps its ray),
the task's ``predict`` returns z-depth for both views (``prediction["depth"] (B, 2, h, w)``), and
the depth is upsampled back (bilinear, pixel centres aligned). A view paired with several partners
gets the per-pixel median of its predictions.

Confidence: when the task's ``predict`` also returns ``"confidence" (B, 2, h, w)`` in (0, 1] (higher =
more reliable), it is resized like the depth; over several partners a view gets the per-pixel *mean*
confidence (the median depth need not be any one partner's depth). Without it, confidence is None.

Scale: pass ``metres_per_unit`` to show the model the poses in metres (translations multiplied by it);
the returned depth is mapped back into the views' units (divided by it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from equiperceiver.containers import Views


@dataclass(kw_only=True)
class PairPrediction:
    """One pair ``(i, j)``: ``depth (2, H, W)`` z-depth of views i and j at the views' size (views' units);
    ``confidence (2, H, W)`` in (0, 1], or None when the model has no confidence output."""

    depth: np.ndarray
    confidence: np.ndarray | None = None


class CheckpointDepth:
    """A stereo depth predictor loaded from ``path`` (a run folder or its ``checkpoint/``)."""

    def __init__(self, path: str | Path, *, device: str = "cpu", task: str | Path | None = None):
        from equiperceiver.train.checkpoint import CONFIG_FILE, CheckpointError
        from equiperceiver.train.runner import choose_device
        from equiperceiver.train.trained import load_trained

        self.device = choose_device(device, key="--device")
        trained = load_trained(path, task=task)
        self.path, self.spec, self.task = trained.path, trained.spec, trained.task
        data = (trained.saved["run"].get("task") or {}).get("data") or {}
        if "height" not in data or "width" not in data:
            raise CheckpointError(f"{self.path / CONFIG_FILE}: the checkpoint's config has no run.task.data.height/width "
                                  "(training resolution)")
        self.size = (int(data["height"]), int(data["width"]))
        self.model = trained.model.to(self.device).eval()
        self.model_kind = trained.saved["model"].get("kind", "?")

    def _pair_views(self, views: Views, i: int, j: int, metres_per_unit: float) -> Views:
        """Views ``i, j`` resized to the training size, translations times ``metres_per_unit``; depth unknown."""
        from equiperceiver.reconstruct.normalise import scale_translations

        h, w = views.image_size
        th, tw = self.size
        images = F.interpolate(views.images[[i, j]], size=(th, tw), mode="bilinear", align_corners=False, antialias=True)
        scale = torch.tensor([tw / w, th / h, 1.0], dtype=views.intrinsics.dtype)
        intrinsics = scale[:, None] * views.intrinsics[[i, j]]
        poses = views.cam_from_world[[i, j]]
        if metres_per_unit != 1.0:
            poses = scale_translations(poses.double(), metres_per_unit).to(poses.dtype)
        return Views(images=images, intrinsics=intrinsics, cam_from_world=poses,
                     depth=torch.zeros(2, th, tw), mask=torch.zeros(2, th, tw, dtype=torch.bool))

    @torch.no_grad()
    def predict_pairs(self, views: Views, pairs: list[tuple[int, int]], *, batch_size: int = 4,
                      metres_per_unit: float = 1.0, progress=None) -> list[PairPrediction]:
        """Per pair ``(i, j)``: z-depth (and confidence, if the model has it) of views i and j at the views' size.

        The model sees the poses with translations times ``metres_per_unit``; depth comes back in the views' units.
        """
        h, w = views.image_size
        out = []
        for start in range(0, len(pairs), batch_size):
            chunk = pairs[start:start + batch_size]
            samples = [{"views": self._pair_views(views, i, j, metres_per_unit), "index": start + k}
                       for k, (i, j) in enumerate(chunk)]
            batch = self.task.collate(samples)
            batch["views"] = batch["views"].to(self.device)
            prediction = self.task.predict(self.model, batch)
            if "depth" not in prediction:
                raise ValueError(f"task {self.spec.name} of {self.path} predicts no 'depth' (keys: {sorted(prediction)}): "
                                 "reconstruction needs a depth task such as stereo_depth")
            depth = prediction["depth"].float().cpu() / metres_per_unit  # (B, 2, h', w') z-depth, views' units
            depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False).numpy()
            confidence = prediction.get("confidence")
            if confidence is not None:
                confidence = F.interpolate(confidence.float().cpu(), size=(h, w), mode="bilinear", align_corners=False)
                confidence = confidence.clamp(0.0, 1.0).numpy()
            out.extend(PairPrediction(depth=d, confidence=None if confidence is None else confidence[k])
                       for k, d in enumerate(depth))
            if progress is not None:
                progress.update(len(chunk))
        return out


def depth_from_pairs(num_views: int, pairs: list[tuple[int, int]],
                     predictions: list[PairPrediction]) -> tuple[np.ndarray, np.ndarray | None]:
    """Per view over its pairs: the per-pixel median depth ``(V, H, W)`` (0 if none) and the per-pixel mean
    confidence ``(V, H, W)`` (0 if none; None when the predictions carry no confidence)."""
    per_view: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    per_view_conf: list[list[np.ndarray]] = [[] for _ in range(num_views)]
    has_confidence = all(p.confidence is not None for p in predictions)
    for (i, j), p in zip(pairs, predictions):
        per_view[i].append(p.depth[0])
        per_view[j].append(p.depth[1])
        if has_confidence:
            per_view_conf[i].append(p.confidence[0])
            per_view_conf[j].append(p.confidence[1])
    shape = predictions[0].depth.shape[1:]
    out = np.zeros((num_views,) + shape, dtype=np.float32)
    conf = np.zeros((num_views,) + shape, dtype=np.float32) if has_confidence else None
    for v, maps in enumerate(per_view):
        if maps:
            out[v] = np.median(np.stack(maps), axis=0)
            if conf is not None:
                conf[v] = np.mean(np.stack(per_view_conf[v]), axis=0)
    return out, conf

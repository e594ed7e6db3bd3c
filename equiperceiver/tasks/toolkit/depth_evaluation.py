"""The evaluation half of depth tasks: dense depth of query cameras, GT at the same pixels, per-image
metrics, the training-data statistics and constant-depth reference, bundled as :class:`DepthEvaluation`
(whose ``predict`` returns a :class:`DepthPrediction`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import torch

from equiperceiver.containers import queries_for_cameras
from equiperceiver.geometry.depth_maps import lookup, z_per_range
from equiperceiver.metrics import depth_metrics
from equiperceiver.metrics.depth_metrics import scale_and_sparsification
from equiperceiver.model.heads import confidence_from_scale
from equiperceiver.tasks.interface import Batch
from equiperceiver.tasks.toolkit.depth_previews import write_depth_previews
from equiperceiver.tasks.toolkit.depth_rays import valid_depth


class DepthPrediction(TypedDict, total=False):
    """What :meth:`DepthEvaluation.predict` returns (and its ``metrics`` / ``export`` read): maps
    ``(B, V, H/stride, W/stride)`` of the ``target`` cameras.

    * ``depth``: predicted z-depth (metres); ``gt``: GT z-depth at the same pixels; ``valid``: GT usable;
    * ``frame``: the model's canonical frame (or None);
    * ``confidence``: in (0, 1], only for a head with a confidence channel.
    """

    depth: torch.Tensor
    gt: torch.Tensor
    valid: torch.Tensor
    frame: torch.Tensor | None
    confidence: torch.Tensor


def predict_depth_maps(
    model,
    inputs,
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    height: int,
    width: int,
    *,
    stride: int = 1,
    new_from_old: torch.Tensor | None = None,
):
    """Z-depth of every (strided) pixel of query cameras ``K (B, V, 3, 3)``, ``cam_from_world (B, V, 4, 4)``.

    ``inputs`` are the model's input views; with ``new_from_old (4, 4)`` inputs and query cameras are
    first moved to that world frame. Returns ``depth (B, V, H/stride, W/stride)``, the pixels
    ``(B, V, P, 2)``, the model's canonical frame (or None) and, for a head with a confidence channel,
    its confidence map ``(B, V, H/stride, W/stride)`` in (0, 1] (else None).
    """
    queries, pixels = queries_for_cameras(intrinsics, cam_from_world, height, width, stride=stride)
    if new_from_old is not None:
        g = new_from_old.to(cam_from_world)
        inputs, queries = inputs.with_world_change(g), queries.with_world_change(g)
    out = model(inputs, queries)
    b, v, p, _ = pixels.shape
    shape = (b, v, height // stride, width // stride)
    depth = out.prediction[..., 0].view(b, v, p) * z_per_range(pixels, intrinsics)
    confidence = (
        confidence_from_scale(out.prediction[..., 1]).view(shape) if out.prediction.shape[-1] > 1 else None
    )
    return depth.view(shape), pixels, out.frame, confidence


def gt_at_pixels(
    depth: torch.Tensor, mask: torch.Tensor, pixels: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """GT z-depth and validity of ``depth, mask (B, V, H, W)`` at ``pixels (B, V, P, 2)``, as
    ``(B, V, height, width)`` maps."""
    b, v = pixels.shape[:2]
    gt = lookup(depth, pixels).view(b, v, height, width)
    valid = lookup(mask.to(gt.dtype), pixels).view(b, v, height, width) > 0.5
    return gt, valid


def per_image_depth_metrics(
    depth: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor, *, min_depth: float, max_depth: float
) -> list[dict]:
    """One metrics dict per image of ``(B, V, H, W)`` maps (see
    :func:`~equiperceiver.metrics.depth_metrics`)."""
    return [
        depth_metrics(depth[b, v], gt[b, v], valid[b, v], min_depth=min_depth, max_depth=max_depth)
        for b in range(depth.shape[0])
        for v in range(depth.shape[1])
    ]


def median_training_depth(
    dataset, views_of, *, min_depth: float, max_depth: float, samples: int = 64
) -> float:
    """Median GT depth over up to ``samples`` items of ``dataset`` (``views_of(item) -> Views`` with depth and
    mask)."""
    values = []
    for i in range(0, len(dataset), max(1, len(dataset) // samples)):
        views = views_of(dataset[i])
        d = views.depth[valid_depth(views.depth, views.mask, min_depth=min_depth, max_depth=max_depth)]
        values.append(d[torch.randperm(len(d), generator=torch.Generator().manual_seed(i))[:4096]])
    return float(torch.cat(values).median())


def constant_depth_metrics(
    gt: torch.Tensor, mask: torch.Tensor, value: float, *, min_depth: float, max_depth: float
) -> list[dict]:
    """Metrics of the constant predictor ``value`` on GT maps ``(B, V, H, W)``: the reference a model must
    beat."""
    return per_image_depth_metrics(
        torch.full_like(gt, value), gt, mask, min_depth=min_depth, max_depth=max_depth
    )


@dataclass(frozen=True)
class DepthEvaluation:
    """The evaluation half of a depth task, stated explicitly: GT depth range ``[min_depth, max_depth]``
    (metres), evaluation ``stride`` (every ``stride``-th pixel) and ``target``, the batch key
    (:class:`~equiperceiver.tasks.interface.Batch`: ``views`` or ``target``) of the views whose depth is
    predicted and scored (with depth and mask).

    :meth:`predict` decodes those cameras' pixels from the input views ``batch["views"]`` and returns a
    :class:`DepthPrediction`; the other methods are the per-image metrics, the training statistics, the
    constant-depth reference and the previews."""

    min_depth: float
    max_depth: float
    stride: int = 1
    target: str = "views"

    def target_views(self, item_or_batch: dict):
        """The views holding the GT of a sample or batch: ``item_or_batch[target]``."""
        return item_or_batch[self.target]

    def predict(self, model, batch: Batch, *, new_from_old: torch.Tensor | None = None) -> DepthPrediction:
        target = self.target_views(batch)
        h, w = target.image_size
        s = self.stride
        depth, pixels, frame, confidence = predict_depth_maps(
            model,
            batch["views"],
            target.intrinsics,
            target.cam_from_world,
            h,
            w,
            stride=s,
            new_from_old=new_from_old,
        )
        gt, valid = gt_at_pixels(target.depth, target.mask, pixels, h // s, w // s)
        out = {"depth": depth, "gt": gt, "valid": valid, "frame": frame}
        if confidence is not None:
            out["confidence"] = confidence
        return out

    def metrics(self, prediction: DepthPrediction, batch: Batch) -> list[dict]:
        """Per image: the depth metrics, ``pred_over_gt`` and, with a confidence map, the sparsification
        abs_rel of the most confident 25/50/75/100% of the pixels."""
        depth, gt, valid = prediction["depth"], prediction["gt"], prediction["valid"]
        rows = per_image_depth_metrics(depth, gt, valid, min_depth=self.min_depth, max_depth=self.max_depth)
        confidence = prediction.get("confidence")
        num_views = depth.shape[1]
        for i, row in enumerate(rows):
            b, v = divmod(i, num_views)
            row.update(
                scale_and_sparsification(
                    depth[b, v],
                    gt[b, v],
                    valid[b, v],
                    None if confidence is None else confidence[b, v],
                    min_depth=self.min_depth,
                    max_depth=self.max_depth,
                )
            )
        return rows

    def train_statistics(self, dataset) -> dict:
        """``{"median_depth": ...}`` of the training data's GT views (the constant reference's value)."""
        return {
            "median_depth": median_training_depth(
                dataset, self.target_views, min_depth=self.min_depth, max_depth=self.max_depth
            )
        }

    def reference_metrics(self, batch: Batch, train_statistics: dict) -> list[dict]:
        target = self.target_views(batch)
        return constant_depth_metrics(
            target.depth,
            target.mask,
            train_statistics["median_depth"],
            min_depth=self.min_depth,
            max_depth=self.max_depth,
        )

    def export(self, prediction: DepthPrediction, batch: Batch, out_dir: Path, *, prefix: str) -> list[Path]:
        """Per sample a PNG: one row per GT view; columns image | GT depth | predicted depth | abs. rel.
        error."""
        return write_depth_previews(
            self.target_views(batch).images,
            prediction["gt"],
            prediction["depth"],
            prediction["valid"],
            out_dir,
            prefix=prefix,
            stride=self.stride,
        )

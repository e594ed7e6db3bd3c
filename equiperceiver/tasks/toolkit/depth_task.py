"""What depth-predicting task plugins share (stereo depth, novel-view depth): training rays sampled
from posed GT depth maps, dense depth prediction for query cameras, the log-L1 loss, per-image
metrics, the constant-depth reference predictor and PNG previews; :class:`DepthEvaluation` bundles the
evaluation half and :class:`DepthTask` is the task base built on it.

The model predicts depth along each ray (range, invariant); tasks convert it to z-depth with the
ray's ``z / range`` factor (:func:`~equiperceiver.geometry.depth_maps.z_per_range`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from equiperceiver.containers import RayQueries, Views, queries_for_cameras
from equiperceiver.data.depth_preview import colorize_depth
from equiperceiver.data.files import write_png_atomic
from equiperceiver.geometry.cameras import camera_centers, rays_from_pixels
from equiperceiver.geometry.depth_maps import lookup, sample_pixels, z_per_range
from equiperceiver.metrics import depth_metrics
from equiperceiver.metrics.depth_metrics import scale_and_sparsification
from equiperceiver.model.heads import confidence_from_scale
from equiperceiver.tasks.interface import Task


@dataclass
class DepthRays:
    """Rays of one camera with their GT: ``origins, directions (N, 3)`` world frame; ``gt (N,)`` z-depth
    (0 where unknown); ``zfac (N,)`` z-depth per unit range; ``weight (N,)`` loss weight; ``pixels (N, 2)``
    the pixel centres they pass through (to look up other per-pixel GT)."""

    origins: torch.Tensor
    directions: torch.Tensor
    gt: torch.Tensor
    zfac: torch.Tensor
    weight: torch.Tensor
    pixels: torch.Tensor


def valid_depth(
    depth: torch.Tensor, mask: torch.Tensor | None, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Pixels with usable GT: ``mask & min_depth < depth < max_depth`` (any shape)."""
    valid = (depth > min_depth) & (depth < max_depth)
    return valid if mask is None else valid & mask


def sample_depth_rays(
    depth: torch.Tensor,
    valid: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    *,
    count: int,
    generator: torch.Generator,
    weight: float = 1.0,
) -> DepthRays:
    """``count`` rays through random valid pixels of one camera: ``depth, valid (H, W)``, ``K (3, 3)``,
    ``(4, 4)``."""
    px = sample_pixels(valid, count, generator).to(intrinsics)
    k, pose = intrinsics[None], cam_from_world[None]
    return DepthRays(
        origins=camera_centers(cam_from_world)[None].expand(len(px), 3),
        directions=rays_from_pixels(px[None], k, pose)[0],
        gt=lookup(depth * valid, px),
        zfac=z_per_range(px[None], k)[0],
        weight=torch.full((len(px),), weight, dtype=px.dtype, device=px.device),
        pixels=px,
    )


def stack_depth_rays(per_sample: list[list[DepthRays]]) -> tuple[RayQueries, DepthRays]:
    """Per sample a list of ray sets (same total count per sample) -> batched ``RayQueries (B, Q)`` and
    a ``DepthRays`` of ``(B, Q)`` fields."""
    cat = [
        {
            f: torch.cat([getattr(r, f) for r in rays])
            for f in ("origins", "directions", "gt", "zfac", "weight", "pixels")
        }
        for rays in per_sample
    ]
    batched = DepthRays(**{f: torch.stack([c[f] for c in cat]) for f in cat[0]})
    return RayQueries(batched.origins, batched.directions), batched


def sample_view_rays(
    views: Views,
    valid: torch.Tensor,
    *,
    count: int,
    generators: list[torch.Generator],
    weight: float = 1.0,
) -> tuple[RayQueries, DepthRays]:
    """``count`` rays through random ``valid (B, V, H, W)`` pixels of every view of every sample (one
    generator per sample) -> ``RayQueries (B, V * count)`` (view-major) and their :class:`DepthRays`."""
    per_sample = [
        [
            sample_depth_rays(
                views.depth[b, v],
                valid[b, v],
                views.intrinsics[b, v],
                views.cam_from_world[b, v],
                count=count,
                generator=gen,
                weight=weight,
            )
            for v in range(views.num_views)
        ]
        for b, gen in enumerate(generators)
    ]
    return stack_depth_rays(per_sample)


def write_map_previews(
    columns: list[torch.Tensor], height: int, width: int, out_dir: Path, *, prefix: str
) -> list[Path]:
    """Per sample a PNG ``{prefix}_{b}.png`` of per-pixel colour maps: one row per view, one column per map.
    ``columns``: maps ``(B, V, height * width, 3)`` with values in [0, 1] (e.g. GT | prediction)."""
    grid = torch.stack(
        [c.reshape(*c.shape[:2], height, width, 3) for c in columns], dim=3
    )  # (B, V, h, M, w, 3)
    rgb = (grid.flatten(1, 2).flatten(2, 3).clamp(0, 1) * 255).round().byte().cpu().numpy()
    return [write_png_atomic(Path(out_dir) / f"{prefix}_{b}.png", image) for b, image in enumerate(rgb)]


def log_l1_per_sample(
    range_pred: torch.Tensor, rays: DepthRays, select: torch.Tensor, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Mean over the selected valid rays of ``|log z_pred - log z_gt|``, per sample: ``(B, Q)`` -> ``(B,)``.

    ``range_pred (B, Q)`` is the model's depth along each ray; ``select (B, Q)`` bool picks the rays."""
    err, valid = log_depth_errors(range_pred, rays, min_depth=min_depth, max_depth=max_depth)
    valid = valid & select
    return (err * valid).sum(-1) / valid.sum(-1).clamp_min(1)


def log_depth_errors(range_pred: torch.Tensor, rays: DepthRays, *, min_depth: float, max_depth: float):
    """``|log z_pred - log z_gt|`` of every ray and whether its GT is usable, both ``(B, Q)``."""
    depth = range_pred * rays.zfac
    valid = (rays.gt > min_depth) & (rays.gt < max_depth)
    return (depth.clamp_min(1e-6).log() - rays.gt.clamp_min(1e-6).log()).abs(), valid


def laplace_scale_nll(
    scale: torch.Tensor, range_pred: torch.Tensor, rays: DepthRays, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Mean over valid rays of ``|e| / s + log s`` with ``e`` the DETACHED log-depth error and ``s (B, Q)``
    the predicted scale: trains the confidence to predict the error without reweighting the depth loss."""
    err, valid = log_depth_errors(range_pred.detach(), rays, min_depth=min_depth, max_depth=max_depth)
    nll = (err / scale + scale.log()) * valid
    return nll.sum() / valid.sum().clamp_min(1)


def two_part_log_l1(
    range_pred: torch.Tensor,
    rays: DepthRays,
    primary: torch.Tensor,
    *,
    secondary_weight: float,
    min_depth: float,
    max_depth: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The depth tasks' loss: per sample, the mean log-L1 over the ``primary (B, Q)`` rays plus
    ``secondary_weight`` x the mean over the others (0 when there are none), then the mean over samples.

    Returns ``(loss, primary (B,), secondary (B,))``."""
    kw = dict(min_depth=min_depth, max_depth=max_depth)
    first = log_l1_per_sample(range_pred, rays, primary, **kw)
    second = (
        log_l1_per_sample(range_pred, rays, ~primary, **kw)
        if bool((~primary).any())
        else torch.zeros_like(first)
    )
    return (first + secondary_weight * second).mean(), first, second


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


def write_depth_previews(
    images: torch.Tensor,
    gt: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    out_dir: Path,
    *,
    prefix: str,
    stride: int = 1,
) -> list[Path]:
    """Per sample a PNG ``{prefix}_{b}.png``: one row per view, columns image | GT depth | predicted depth |
    abs. rel. error. ``images (B, V, 3, H, W)``; depth maps ``(B, V, H/stride, W/stride)``."""
    out_dir = Path(out_dir)
    paths = []
    s = stride
    for b in range(depth.shape[0]):
        rows = []
        for v in range(depth.shape[1]):
            img = (
                images[b, v, :, s // 2 :: s, s // 2 :: s].permute(1, 2, 0).clamp(0, 1).cpu().numpy() * 255
            ).astype(np.uint8)
            g, p = gt[b, v].cpu().numpy(), depth[b, v].cpu().numpy()
            ok = valid[b, v].cpu().numpy() & (g > 0)
            lo, hi = (
                (float(np.percentile(g[ok], 2)), float(np.percentile(g[ok], 98))) if ok.any() else (0.1, 10.0)
            )
            err = np.where(ok, np.abs(p - g) / np.maximum(g, 1e-6), 0.0)
            rows.append(
                np.concatenate(
                    [
                        img,
                        colorize_depth(g, valid=ok, vmin=lo, vmax=hi),
                        colorize_depth(p, valid=np.ones_like(ok), vmin=lo, vmax=hi),
                        colorize_depth(err, valid=ok, vmin=0.0, vmax=0.5, cmap="magma"),
                    ],
                    axis=1,
                )
            )
        path = out_dir / f"{prefix}_{b}.png"
        write_png_atomic(path, np.concatenate(rows, axis=0))
        paths.append(path)
    return paths


@dataclass(frozen=True)
class DepthEvaluation:
    """The evaluation half of a depth task, stated explicitly: GT depth range ``[min_depth, max_depth]``
    (metres), evaluation ``stride`` (every ``stride``-th pixel) and ``target``, the batch key of the
    :class:`~equiperceiver.containers.Views` whose depth is predicted and scored (with depth and mask).

    :meth:`predict` decodes those cameras' pixels from the input views ``batch["views"]`` and returns
    ``depth``, ``gt``, ``valid`` maps ``(B, V, h, w)``, the model's ``frame`` and, for a head with a
    confidence channel, ``confidence``; the other methods are the per-image metrics, the training
    statistics, the constant-depth reference and the previews."""

    min_depth: float
    max_depth: float
    stride: int = 1
    target: str = "views"

    def target_views(self, item_or_batch: dict):
        """The views holding the GT of a sample or batch: ``item_or_batch[target]``."""
        return item_or_batch[self.target]

    def predict(self, model, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict:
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

    def metrics(self, prediction: dict, batch: dict) -> list[dict]:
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

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict]:
        target = self.target_views(batch)
        return constant_depth_metrics(
            target.depth,
            target.mask,
            train_statistics["median_depth"],
            min_depth=self.min_depth,
            max_depth=self.max_depth,
        )

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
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

    def predict(self, model, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict:
        return self.evaluation.predict(model, batch, new_from_old=new_from_old)

    def metrics(self, prediction: dict, batch: dict) -> list[dict]:
        return self.evaluation.metrics(prediction, batch)

    def train_statistics(self, dataset) -> dict:
        return self.evaluation.train_statistics(dataset)

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict]:
        return self.evaluation.reference_metrics(batch, train_statistics)

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
        return self.evaluation.export(prediction, batch, out_dir, prefix=prefix)

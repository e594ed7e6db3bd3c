"""Stereo depth: inputs two posed images; queries the rays of both views (plus virtual cameras in
training); output metric depth per ray. Loss: L1 on log depth (1.0 real, 0.2 virtual views)."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.augment import augment_batch
from equiperceiver.data.transforms import crop_views, resize_views, scaled_size
from equiperceiver.geometry.camera_arrays import backproject, invert_pose, project, transform_points
from equiperceiver.geometry.depth_maps import perturb_pose, unproject_depth, zbuffer_depth
from equiperceiver.model import DepthHead
from equiperceiver.scenes.stereo_sources import is_recording_source, recording_pairs
from equiperceiver.tasks import Batch, TaskSpec
from equiperceiver.tasks.toolkit.camera_jitter import camera_jitter
from equiperceiver.tasks.toolkit.camera_sets import camera_sets
from equiperceiver.tasks.toolkit.depth_task import (
    DepthEvaluation,
    DepthTask,
    laplace_scale_nll,
    sample_depth_rays,
    sample_rays_per_view,
    stack_depth_rays,
    two_part_log_l1,
    valid_depth,
)
from equiperceiver.tasks.toolkit.predict_batches import predict_batches
from equiperceiver.tasks.toolkit.seeding import keyed_generator

from .config import StereoDepthConfig


def _stereo_views(views: Views) -> Views:
    """Views 0 and 1 (the stereo pair) of a camera set; depth/mask kept, extra fields dropped."""
    return Views(
        images=views.images[:2],
        intrinsics=views.intrinsics[:2],
        cam_from_world=views.cam_from_world[:2],
        depth=views.depth[:2],
        mask=views.mask[:2] if views.mask is not None else None,
        names=views.names[:2] if views.names else None,
    )


class _PairDataset(torch.utils.data.Dataset):
    """Samples ``{"views": the stereo pair, "index": i}`` (:class:`~equiperceiver.tasks.interface.Batch`
    keys) of camera sets or of a recording's :class:`~equiperceiver.scenes.stereo_sources.ResizedPairs`."""

    def __init__(self, base):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, index):
        return {"views": _stereo_views(self.base[index]), "index": index}


def augment_training_views(views: Views, cfg: StereoDepthConfig, step: int, indices) -> Views:
    """Views with photometrically augmented images (``cfg.augment``), deterministic in (data seed, step,
    sample)."""
    if not cfg.augment.enabled:
        return views
    gens = [keyed_generator(cfg.data.seed, step, int(i), 0xA6) for i in indices]
    return dataclasses.replace(views, images=augment_batch(views.images, cfg.augment, gens))


def training_size(views: Views, cfg: StereoDepthConfig, step: int) -> Views:
    """The batch resized to its size times one of ``cfg.train_scales`` (drawn from the data seed and the
    step; sides rounded to multiples of 8): images antialiased, depth and mask nearest, intrinsics scaled."""
    if len(cfg.train_scales) == 1 and cfg.train_scales[0] == 1.0:
        return views
    gen = keyed_generator(cfg.data.seed, step, 0x5CA1E)
    scale = cfg.train_scales[int(torch.randint(len(cfg.train_scales), (), generator=gen))]
    return resize_views(views, scaled_size(views.image_size, scale))


def training_crop(views: Views, cfg: StereoDepthConfig, step: int, indices) -> Views:
    """Windows of ``cfg.train_crop`` cut from the batch (a side the batch is smaller than is kept whole),
    drawn from the data seed, the step and the sample: view 0's anywhere; every other view's centred where
    the centre of view 0's window lands in it at the median GT depth of that window (clamped to the image;
    view 0's offset where nothing is known or the point is behind it), so the windows see the same
    content. Intrinsics shifted with them (:func:`~equiperceiver.data.transforms.crop_views`)."""
    if cfg.train_crop is None:
        return views
    height, width = views.image_size
    h, w = min(cfg.train_crop[0], height), min(cfg.train_crop[1], width)
    if (h, w) == (height, width):
        return views
    offsets = []
    for b, index in enumerate(indices):
        gen = keyed_generator(cfg.data.seed, step, int(index), 0xC209)
        x0 = int(torch.randint(width - w + 1, (), generator=gen))
        y0 = int(torch.randint(height - h + 1, (), generator=gen))
        depth = views.depth[b, 0, y0 : y0 + h, x0 : x0 + w].double()
        known = torch.isfinite(depth) & (depth > 0)
        if views.mask is not None:
            known &= views.mask[b, 0, y0 : y0 + h, x0 : x0 + w]
        row = [(x0, y0)] * views.num_views
        if known.any():
            K = views.intrinsics[b].double().numpy()
            cam_from_world = views.cam_from_world[b].double().numpy()
            centre = np.array([[x0 + w / 2, y0 + h / 2, 1.0]])
            point = backproject(centre, K[0], np.array([float(depth[known].median())]))  # view 0's camera
            world_from_0 = invert_pose(cam_from_world[0])
            for j in range(1, views.num_views):
                cam = transform_points(point, cam_from_world[j] @ world_from_0)
                if cam[0, 2] > 0:
                    u, v, z = project(cam, K[j])[0]
                    row[j] = (
                        int(min(max(round(u / z - w / 2), 0), width - w)),
                        int(min(max(round(v / z - h / 2), 0), height - h)),
                    )
        offsets.append(row)
    return crop_views(views, offsets, (h, w))


class StereoDepthTask(DepthTask):
    """Depth of both input views, scored on the input views themselves
    (``DepthEvaluation(target="views")``)."""

    def __init__(self, cfg: StereoDepthConfig):
        super().__init__(
            DepthEvaluation(
                min_depth=cfg.min_depth, max_depth=cfg.max_depth, stride=cfg.eval_stride, target="views"
            )
        )
        self.cfg = cfg
        self.invariant_outputs = ("depth", "confidence") if cfg.confidence else ("depth",)

    # --- data -----------------------------------------------------------------------------------
    def build_dataset(self, split: str, source: str | None = None):
        if source is not None and is_recording_source(source):
            d = self.cfg.data
            return _PairDataset(
                recording_pairs(source, (d.height, d.width), max_pairs=self.cfg.external_max_pairs)
            )
        return _PairDataset(camera_sets(self.cfg.data, split, source))

    def head_factory(self, width: int):
        return DepthHead(
            width, min_depth=self.cfg.min_depth, max_depth=self.cfg.max_depth, confidence=self.cfg.confidence
        )

    # --- training -------------------------------------------------------------------------------
    def _queries(self, views: Views, gens: list[torch.Generator]):
        """Real and virtual query rays with their GT z-depth, weights and z/range factors, ``(B, Q)`` each."""
        cfg = self.cfg
        h, w = views.image_size
        valid = valid_depth(views.depth, views.mask, min_depth=cfg.min_depth, max_depth=cfg.max_depth)
        per_sample = []
        for b, gen in enumerate(gens):
            rays = sample_rays_per_view(views, b, valid[b], count=cfg.train_queries, generator=gen)
            if cfg.virtual_views:
                points = torch.cat(
                    [
                        unproject_depth(
                            views.depth[b, v],
                            views.intrinsics[b, v],
                            views.cam_from_world[b, v],
                            views.mask[b, v] & (views.depth[b, v] > 0),
                        )
                        for v in range(views.num_views)
                    ]
                )
                for _ in range(cfg.virtual_views):
                    i = int(torch.randint(0, views.num_views, (), generator=gen))
                    k = views.intrinsics[b, i]
                    c2w = perturb_pose(
                        views.cam_from_world[b, i].double(),
                        rotation_deg=cfg.virtual_rotation_deg,
                        translation=cfg.virtual_translation,
                        generator=gen,
                    ).to(k)
                    zbuf = zbuffer_depth(points, k, c2w, h, w)
                    seen = valid_depth(zbuf, None, min_depth=cfg.min_depth, max_depth=cfg.max_depth)
                    rays.append(
                        sample_depth_rays(
                            zbuf,
                            seen,
                            k,
                            c2w,
                            count=cfg.virtual_queries,
                            generator=gen,
                            weight=cfg.virtual_weight,
                        )
                    )
            per_sample.append(rays)
        return stack_depth_rays(per_sample)

    def training_loss(self, model, batch: Batch, *, step: int):
        views: Views = training_crop(
            training_size(batch["views"], self.cfg, step), self.cfg, step, batch["index"]
        )
        gens = [keyed_generator(step, int(i)) for i in batch["index"]]
        queries, rays = self._queries(views, gens)
        views = augment_training_views(views, self.cfg, step, batch["index"])
        if self.cfg.jitter:
            g = camera_jitter(
                views,
                gens,
                rotation_deg=self.cfg.jitter_rotation_deg,
                translation=self.cfg.jitter_translation,
            )
            views, queries = views.with_world_change(g), queries.with_world_change(g)
        out = model(views, queries)
        # per sample: mean over real rays + virtual_weight x mean over virtual rays; then mean over samples
        loss, loss_real, loss_virtual = two_part_log_l1(
            out.prediction[..., 0],
            rays,
            rays.weight == 1.0,
            secondary_weight=self.cfg.virtual_weight,
            min_depth=self.cfg.min_depth,
            max_depth=self.cfg.max_depth,
        )
        logs = {
            "loss_real": float(loss_real.detach().mean()),
            "loss_virtual": float(loss_virtual.detach().mean()),
        }
        if self.cfg.confidence:
            nll = laplace_scale_nll(
                out.prediction[..., 1],
                out.prediction[..., 0],
                rays,
                min_depth=self.cfg.min_depth,
                max_depth=self.cfg.max_depth,
            )
            loss = loss + self.cfg.confidence_weight * nll
            logs["loss_confidence"] = float(nll.detach())
        return loss, logs

    # --- evaluation -----------------------------------------------------------------------------
    def dataset_report(self, model, dataset, *, device) -> dict:
        """Extra evaluation output for a ``colmap:`` source: the per-view agreement with the sparse points
        (:meth:`~equiperceiver.scenes.stereo_sources.ColmapSparse.report`); none for other data."""
        sparse = getattr(getattr(dataset, "base", None), "colmap", None)
        if sparse is None:
            return {}
        depths = []  # per pair (2, h, w), metres
        for _, prediction in predict_batches(self, model, dataset, device=device):
            depths.extend(prediction["depth"].float().cpu().numpy())
        return sparse.report(depths)


TASK = TaskSpec(
    name="stereo_depth",
    description="Wide-baseline stereo depth: two posed images -> metric depth of every pixel (the paper's "
    "main task)",
    config_class=StereoDepthConfig,
    build=StereoDepthTask,
)

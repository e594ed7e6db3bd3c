"""Example task plugin: per-pixel surface normals (in each camera's frame) of two posed views.

The head gives a vector in the decoder's frame: with EPIO's canonical frame ``R`` it is ``R^T n_world``,
so ``n_cam = R_cam_from_world R n``; DeFiNe (no frame) reads it as a world vector. Loss: 1 - cos.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from equiperceiver.containers import queries_for_cameras
from equiperceiver.geometry.depth_maps import lookup, lookup_channels
from equiperceiver.tasks import Task, TaskSpec
from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, camera_sets
from equiperceiver.tasks.toolkit.depth_task import sample_view_rays, write_map_previews
from equiperceiver.tasks.toolkit.seeding import keyed_generator


@dataclass
class NormalsConfig(CameraSetData):  # the camera-set fields (size, scenes, seeds) plus two of its own
    train_queries: int = 512  # rays per view per training sample
    eval_stride: int = 2


def camera_normals(out, cam_from_world: torch.Tensor, num_views: int) -> torch.Tensor:
    """Head vectors ``(B, V * P, 3)`` (view-major) -> unit normals in each query's camera frame."""
    n = out.prediction if out.frame is None else out.prediction @ out.frame.transpose(1, 2)  # rows: (R n)^T
    rot = cam_from_world[:, torch.arange(num_views).repeat_interleave(n.shape[1] // num_views), :3, :3]
    return nn.functional.normalize(torch.einsum("bqij,bqj->bqi", rot, n), dim=-1)


class NormalsTask(Task):
    invariant_outputs = ("normals",)

    def __init__(self, cfg: NormalsConfig):
        self.cfg = cfg

    def build_dataset(self, split, source=None):
        sets = camera_sets(self.cfg, split, source, normals=True)
        return [{"views": sets[i].select([0, 1]), "index": i} for i in range(len(sets))]

    def head_factory(self, width):
        return nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 3))

    def training_loss(self, model, batch, *, step):
        views, gens = batch["views"], [keyed_generator(step, int(i)) for i in batch["index"]]
        valid = views.mask & (views.normals.norm(dim=2) > 0.5)
        queries, rays = sample_view_rays(views, valid, count=self.cfg.train_queries, generators=gens)
        pred = camera_normals(model(views, queries), views.cam_from_world, views.num_views)
        gt = lookup_channels(views.normals, rays.pixels.view(*valid.shape[:2], -1, 2)).flatten(1, 2)
        ok = gt.norm(dim=-1) > 0.5
        return ((1.0 - (pred * gt).sum(-1)) * ok).sum() / ok.sum().clamp_min(1), {}

    def predict(self, model, batch, *, new_from_old=None):
        views = moved = batch["views"]
        queries, pixels = queries_for_cameras(
            views.intrinsics, views.cam_from_world, *views.image_size, stride=self.cfg.eval_stride
        )
        if new_from_old is not None:
            moved, queries = views.with_world_change(new_from_old), queries.with_world_change(new_from_old)
        normals = camera_normals(model(moved, queries), moved.cam_from_world, views.num_views)
        gt, valid = lookup_channels(views.normals, pixels), lookup(views.mask.float(), pixels) > 0.5
        return {"normals": normals.view(pixels.shape[:3] + (3,)), "gt": gt, "valid": valid}

    def metrics(self, prediction, batch):
        ok = prediction["valid"] & (prediction["gt"].norm(dim=-1) > 0.5)
        cos = (prediction["normals"] * prediction["gt"]).sum(-1).clamp(-1, 1).double()
        angles = [torch.rad2deg(torch.acos(c[k])) for c, k in zip(cos.flatten(0, 1), ok.flatten(0, 1))]
        return [
            {
                "angle_mean_deg": float(a.mean()),
                "angle_median_deg": float(a.median()),
                "within_30deg": float((a < 30).double().mean()),
            }
            for a in angles
        ]

    def export(self, prediction, batch, out_dir, *, prefix):
        """Per sample a PNG: one row per view, GT | predicted normals as RGB ``(n + 1) / 2``."""
        h, w = (n // self.cfg.eval_stride for n in batch["views"].image_size)
        maps = [(prediction[k] + 1) / 2 for k in ("gt", "normals")]
        return write_map_previews(maps, h, w, out_dir, prefix=prefix)


TASK = TaskSpec(
    name="surface_normals",
    description="Example plugin: surface normals of two posed views",
    config_class=NormalsConfig,
    build=NormalsTask,
    default_config=Path(__file__).with_name("config.yaml"),
)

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
from equiperceiver.data.files import write_png_atomic
from equiperceiver.geometry.depth_maps import lookup
from equiperceiver.tasks import Task, TaskSpec
from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, camera_sets
from equiperceiver.tasks.toolkit.depth_task import sample_depth_rays, stack_depth_rays
from equiperceiver.tasks.toolkit.seeding import keyed_generator


@dataclass
class NormalsConfig(CameraSetData):  # the camera-set fields (size, scenes, seeds) plus two of its own
    height: int = 48
    width: int = 64
    train_scenes: int = 20
    train_sets_per_scene: int = 2
    eval_scenes: int = 4
    eval_seed: int = 500_000
    train_queries: int = 512  # rays per view per training sample
    eval_stride: int = 2


def camera_normals(out, cam_from_world: torch.Tensor, view_of_query: torch.Tensor) -> torch.Tensor:
    """Head vectors ``(B, Q, 3)`` -> unit normals in each query's camera frame; ``view_of_query (Q,)``."""
    n = out.prediction if out.frame is None else out.prediction @ out.frame.transpose(1, 2)  # rows: (R n)^T
    n = torch.einsum("bqij,bqj->bqi", cam_from_world[:, view_of_query, :3, :3], n)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def normals_at(normals: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Normal maps ``(..., 3, H, W)`` at ``pixels (..., P, 2)`` -> ``(..., P, 3)``; zero where unknown."""
    return torch.stack([lookup(normals[..., k, :, :], pixels) for k in range(3)], dim=-1)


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
        views, n, rays, gt = batch["views"], self.cfg.train_queries, [], []
        for b, i in enumerate(batch["index"]):
            gen, valid = keyed_generator(step, int(i)), views.mask[b] & (views.normals[b].norm(dim=1) > 0.5)
            rays.append(
                [
                    sample_depth_rays(
                        views.depth[b, v],
                        valid[v],
                        views.intrinsics[b, v],
                        views.cam_from_world[b, v],
                        count=n,
                        generator=gen,
                    )
                    for v in range(views.num_views)
                ]
            )
            gt.append(torch.cat([normals_at(views.normals[b, v], r.pixels) for v, r in enumerate(rays[-1])]))
        queries, _ = stack_depth_rays(rays)
        pred = camera_normals(
            model(views, queries), views.cam_from_world, torch.arange(views.num_views).repeat_interleave(n)
        )
        gt = torch.stack(gt)
        valid = gt.norm(dim=-1) > 0.5
        return ((1.0 - (pred * gt).sum(-1)) * valid).sum() / valid.sum().clamp_min(1), {}

    def predict(self, model, batch, *, new_from_old=None):
        views = moved = batch["views"]
        queries, pixels = queries_for_cameras(
            views.intrinsics, views.cam_from_world, *views.image_size, stride=self.cfg.eval_stride
        )
        if new_from_old is not None:
            g = new_from_old.to(views.cam_from_world)
            moved, queries = views.with_world_change(g), queries.with_world_change(g)
        b, v, p, _ = pixels.shape
        normals = camera_normals(
            model(moved, queries), moved.cam_from_world, torch.arange(v).repeat_interleave(p)
        )
        return {
            "normals": normals.view(b, v, p, 3),
            "gt": normals_at(views.normals, pixels),
            "valid": lookup(views.mask.float(), pixels) > 0.5,
        }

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
        rgb = (
            (
                (
                    torch.cat([prediction["gt"], prediction["normals"]], dim=-1)
                    .view(*prediction["gt"].shape[:2], h, w, 2, 3)
                    .permute(0, 1, 2, 4, 3, 5)
                    .flatten(1, 2)
                    .flatten(2, 3)
                    + 1
                )
                * 127.5
            )
            .clamp(0, 255)
            .byte()
            .cpu()
            .numpy()
        )
        return [write_png_atomic(Path(out_dir) / f"{prefix}_{b}.png", image) for b, image in enumerate(rgb)]


TASK = TaskSpec(
    name="surface_normals",
    description="Example plugin: per-pixel surface normals (camera frame) of two posed views",
    config_class=NormalsConfig,
    build=NormalsTask,
    default_config=Path(__file__).with_name("config.yaml"),
)

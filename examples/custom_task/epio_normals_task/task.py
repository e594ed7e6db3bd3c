"""Surface normals: inputs two posed images; queries the rays of both views; output each pixel's unit
normal in its camera frame (invariant to the world frame, like depth).

The head gives a vector in the decoder's frame; with EPIO's canonical frame ``R`` it is ``R^T n_world``,
so ``n_cam = R_cam_from_world R n``. DeFiNe (no frame) reads it as a world vector. Loss: 1 - cos.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from equiperceiver.data.collate import collate_views
from equiperceiver.data.files import write_png_atomic
from equiperceiver.geometry.depth_maps import lookup
from equiperceiver.containers import queries_for_cameras
from equiperceiver.tasks import TaskSpec
from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, camera_sets
from equiperceiver.tasks.toolkit.depth_task import sample_depth_rays, stack_depth_rays
from equiperceiver.tasks.toolkit.seeding import keyed_generator


@dataclass
class NormalsConfig:
    height: int = 48
    width: int = 64
    train_scenes: int = 20
    train_sets_per_scene: int = 2
    eval_scenes: int = 4
    eval_sets_per_scene: int = 2
    seed: int = 0
    eval_seed: int = 500_000
    train_queries: int = 512  # rays per view per training sample
    eval_stride: int = 2


class NormalHead(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 3))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(features)


class _Pairs(torch.utils.data.Dataset):
    def __init__(self, base):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, index):
        views = self.base[index].select([0, 1])
        return {"views": views, "index": index}


def _camera_normals(out, cam_from_world: torch.Tensor, view_of_query: torch.Tensor) -> torch.Tensor:
    """Head vectors ``(B, Q, 3)`` -> unit normals in each query's camera frame. ``view_of_query (Q,)``."""
    n = out.prediction
    if out.frame is not None:
        n = n @ out.frame.transpose(1, 2)  # rows: (R n)^T
    rot = cam_from_world[:, view_of_query, :3, :3]  # (B, Q, 3, 3)
    n = torch.einsum("bqij,bqj->bqi", rot, n)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-9)


class NormalsTask:
    output_kind = "invariant"
    invariant_outputs = ("normals",)

    def __init__(self, cfg: NormalsConfig):
        self.cfg = cfg

    def build_dataset(self, split, source=None):
        c = self.cfg
        data = CameraSetData(height=c.height, width=c.width, train_scenes=c.train_scenes, train_sets_per_scene=c.train_sets_per_scene,
                             eval_scenes=c.eval_scenes, eval_sets_per_scene=c.eval_sets_per_scene, seed=c.seed, eval_seed=c.eval_seed)
        return _Pairs(camera_sets(data, split, source, normals=True))

    def collate(self, samples):
        return collate_views(samples)

    def head_factory(self, width):
        return NormalHead(width)

    def training_loss(self, model, batch, *, step):
        views = batch["views"]
        per_sample, gt = [], []
        for b, i in enumerate(batch["index"]):
            gen = keyed_generator(step, int(i))
            rays, normals = [], []
            for v in range(views.num_views):
                valid = views.mask[b, v] & (views.normals[b, v].norm(dim=0) > 0.5)
                r = sample_depth_rays(views.depth[b, v], valid, views.intrinsics[b, v], views.cam_from_world[b, v],
                                      count=self.cfg.train_queries, generator=gen)
                rays.append(r)
                normals.append(torch.stack([lookup(views.normals[b, v, k], r.pixels) for k in range(3)], dim=-1))
            per_sample.append(rays)
            gt.append(torch.cat(normals))
        queries, _ = stack_depth_rays(per_sample)
        view_of_query = torch.arange(views.num_views).repeat_interleave(self.cfg.train_queries)
        pred = _camera_normals(model(views, queries), views.cam_from_world, view_of_query)
        gt = torch.stack(gt)
        valid = gt.norm(dim=-1) > 0.5
        loss = ((1.0 - (pred * gt).sum(-1)) * valid).sum() / valid.sum().clamp_min(1)
        return loss, {}

    def predict(self, model, batch, *, new_from_old=None):
        views = batch["views"]
        h, w = views.image_size
        s = self.cfg.eval_stride
        queries, pixels = queries_for_cameras(views.intrinsics, views.cam_from_world, h, w, stride=s)
        moved = views
        if new_from_old is not None:
            g = new_from_old.to(views.cam_from_world)
            moved, queries = views.with_world_change(g), queries.with_world_change(g)
        b, v, p, _ = pixels.shape
        view_of_query = torch.arange(v).repeat_interleave(p)
        normals = _camera_normals(model(moved, queries), moved.cam_from_world, view_of_query).view(b, v, p, 3)
        return {"normals": normals, **self._gt(views, pixels), "shape": (h // s, w // s)}

    def metrics(self, prediction, batch):
        rows = []
        for b in range(prediction["normals"].shape[0]):
            for v in range(prediction["normals"].shape[1]):
                ok = prediction["valid"][b, v] & (prediction["gt"][b, v].norm(dim=-1) > 0.5)
                cos = (prediction["normals"][b, v][ok] * prediction["gt"][b, v][ok]).sum(-1).clamp(-1, 1).double()
                angle = torch.rad2deg(torch.acos(cos))
                rows.append({"angle_mean_deg": float(angle.mean()), "angle_median_deg": float(angle.median()),
                             "within_30deg": float((angle < 30).double().mean())})
        return rows

    def train_statistics(self, dataset):
        return {}

    def reference_metrics(self, batch, train_statistics):
        """Every normal facing its camera (-z): the trivial guess."""
        views = batch["views"]
        h, w = views.image_size
        _, pixels = queries_for_cameras(views.intrinsics, views.cam_from_world, h, w, stride=self.cfg.eval_stride)
        gt = self._gt(views, pixels)
        facing = torch.zeros_like(gt["gt"])
        facing[..., 2] = -1.0
        return self.metrics({"normals": facing, **gt}, batch)

    @staticmethod
    def _gt(views, pixels):
        gt = torch.stack([lookup(views.normals[:, :, k], pixels) for k in range(3)], dim=-1)
        return {"gt": gt, "valid": lookup(views.mask.float(), pixels) > 0.5}

    def export(self, prediction, batch, out_dir, *, prefix):
        """Per sample a PNG: rows = views; columns = GT normals | predicted normals (RGB = (n + 1) / 2)."""
        hs, ws = prediction["shape"]
        paths = []
        for b in range(prediction["normals"].shape[0]):
            rows = [np.concatenate([((prediction[k][b, v].view(hs, ws, 3).cpu().numpy() + 1) * 127.5).clip(0, 255).astype(np.uint8)
                                    for k in ("gt", "normals")], axis=1) for v in range(prediction["normals"].shape[1])]
            paths.append(write_png_atomic(Path(out_dir) / f"{prefix}_{b}.png", np.concatenate(rows, axis=0)))
        return paths


TASK = TaskSpec(
    name="surface_normals",
    description="Example plugin: per-pixel surface normals (camera frame) of two posed views",
    config_class=NormalsConfig,
    build=NormalsTask,
    default_config=Path(__file__).with_name("config.yaml"),
)

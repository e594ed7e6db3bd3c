"""Stereo depth: inputs two posed images; queries the rays of both views (plus virtual cameras in
training); output metric depth per ray. Loss: L1 on log depth (1.0 real, 0.2 virtual views)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from equiperceiver.data import Views
from equiperceiver.data.cache import CachedDataset
from equiperceiver.data.collate import collate_views
from equiperceiver.data.files import write_png_atomic
from equiperceiver.data.preview import colorize_depth
from equiperceiver.geometry.cameras import camera_centers, rays_from_pixels
from equiperceiver.geometry.depth import lookup, perturb_pose, sample_pixels, unproject_depth, z_per_range, zbuffer_depth
from equiperceiver.geometry.se3 import invert_se3
from equiperceiver.metrics import depth_metrics
from equiperceiver.model import DepthHead, RayQueries, queries_for_cameras
from equiperceiver.plugins import TaskSpec

from .config import StereoDepthConfig


def _stereo_views(views: Views) -> Views:
    """Views 0 and 1 (the stereo pair) of a camera set; depth/mask kept, extra fields dropped."""
    return Views(images=views.images[:2], intrinsics=views.intrinsics[:2], cam_from_world=views.cam_from_world[:2],
                 depth=views.depth[:2], mask=views.mask[:2] if views.mask is not None else None,
                 names=views.names[:2] if views.names else None)


class _PairDataset(torch.utils.data.Dataset):
    def __init__(self, base):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, index):
        return {"views": _stereo_views(self.base[index]), "index": index}


def _is_synth_folder(source: str) -> bool:
    return (Path(source) / "dataset.json").is_file()


class _Resized(torch.utils.data.Dataset):
    """2-view samples of any pair dataset, resized to the model's training resolution."""

    def __init__(self, pairs, size):
        self.pairs, self.size = pairs, size

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, index):
        from equiperceiver.data.transforms import resize_views

        return resize_views(self.pairs[index], self.size)


def _external_pairs(source: str, size: tuple[int, int], *, max_pairs: int):
    """``scannet:DIR`` or ``tum:DIR`` (or such a folder, recognised by its files): stereo pairs chosen by
    pose distance (0.1-0.6 m, at most 30 deg apart, as wide-baseline benchmarks), at most ``max_pairs``."""
    from equiperceiver.data.errors import DataError
    from equiperceiver.data.pairs import PairDataset, pairs_by_pose_distance
    from equiperceiver.data.rgbd import load_scannet, load_tum

    kind, _, path = source.partition(":") if ":" in source else ("", "", source)
    folder = Path(path)
    if not kind:
        kind = "scannet" if (folder / "pose").is_dir() else "tum" if (folder / "rgb.txt").is_file() else ""
    if kind not in ("scannet", "tum"):
        raise DataError(folder, "not a data source the stereo task reads: expected 'synthetic', a folder written by "
                                "'equiperceiver synth' (dataset.json), 'scannet:DIR' (color/ depth/ pose/ intrinsic/) or 'tum:DIR' (rgb.txt, depth.txt, groundtruth.txt)")
    sequence = load_scannet(folder) if kind == "scannet" else load_tum(folder)
    pairs = pairs_by_pose_distance(sequence.cam_from_world)
    if not pairs:
        raise DataError(folder, "no frame pairs 0.1-0.6 m and at most 30 deg apart: nothing to evaluate")
    step = max(1, len(pairs) // max_pairs)
    return _Resized(PairDataset.from_source(sequence, pairs[::step][:max_pairs]), size)


def _generator(*keys: int) -> torch.Generator:
    seed = int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])
    return torch.Generator().manual_seed(seed)


class StereoDepthTask:
    output_kind = "invariant"
    invariant_outputs = ("depth",)

    def __init__(self, cfg: StereoDepthConfig):
        self.cfg = cfg

    # --- data -----------------------------------------------------------------------------------
    def build_dataset(self, split: str, source: str | None = None):
        from equiperceiver.data.synthetic.dataset import SyntheticDataset, SyntheticFolderDataset
        from equiperceiver.data.synthetic.generate import SynthConfig

        d = self.cfg.data
        source = source or (d.source if split == "train" else d.eval_source)
        if source != "synthetic" and not _is_synth_folder(source):
            return _PairDataset(_external_pairs(source, (d.height, d.width), max_pairs=self.cfg.external_max_pairs))
        if source == "synthetic":
            synth = SynthConfig(height=d.height, width=d.width, hfov_deg=d.hfov_deg)
            if split == "train":
                base = SyntheticDataset(config=synth, num_scenes=d.train_scenes, sets_per_scene=d.train_sets_per_scene, seed=d.seed)
            else:
                base = SyntheticDataset(config=synth, num_scenes=d.eval_scenes, sets_per_scene=d.eval_sets_per_scene, seed=d.eval_seed)
            base = CachedDataset(base, description=f"render {split} data").fill()
        else:
            base = CachedDataset(SyntheticFolderDataset(source, normals=False), description=f"read {split} data").fill()
        return _PairDataset(base)

    def collate(self, samples: list[dict]) -> dict:
        batch = collate_views(samples)
        return batch

    def head_factory(self, width: int):
        return DepthHead(width, min_depth=self.cfg.min_depth, max_depth=self.cfg.max_depth)

    # --- training -------------------------------------------------------------------------------
    def _jitter(self, views: Views, gens: list[torch.Generator]) -> torch.Tensor:
        """CCJ: per sample, the world frame of a random input view, perturbed. ``(B, 4, 4)`` new_from_old."""
        frames = []
        for b, gen in enumerate(gens):
            i = int(torch.randint(0, views.num_views, (), generator=gen))
            moved = perturb_pose(views.cam_from_world[b, i].double(), rotation_deg=self.cfg.jitter_rotation_deg,
                                 translation=self.cfg.jitter_translation, generator=gen)
            frames.append(moved)  # new world = the perturbed camera's frame
        return torch.stack(frames).to(views.cam_from_world)

    def _queries(self, views: Views, gens: list[torch.Generator]):
        """Real and virtual query rays and their GT z-depth, weights and z/range factors, ``(B, Q)`` each."""
        cfg = self.cfg
        h, w = views.image_size
        origins, directions, gt, weight, zfac = [], [], [], [], []
        for b, gen in enumerate(gens):
            o, d, g, wt, z = [], [], [], [], []
            for v in range(views.num_views):
                valid = views.mask[b, v] & (views.depth[b, v] > cfg.min_depth) & (views.depth[b, v] < cfg.max_depth)
                px = sample_pixels(valid, cfg.train_queries, gen).to(views.images)
                k, c2w = views.intrinsics[b, v], views.cam_from_world[b, v]
                d.append(rays_from_pixels(px[None], k[None], c2w[None])[0])
                o.append(camera_centers(c2w)[None].expand(len(px), 3))
                g.append(lookup(views.depth[b, v] * valid, px))
                wt.append(torch.ones(len(px), dtype=px.dtype, device=px.device))
                z.append(z_per_range(px[None], k[None])[0])
            if cfg.virtual_views:
                points = torch.cat([unproject_depth(views.depth[b, v], views.intrinsics[b, v], views.cam_from_world[b, v],
                                                    views.mask[b, v] & (views.depth[b, v] > 0)) for v in range(views.num_views)])
                for _ in range(cfg.virtual_views):
                    i = int(torch.randint(0, views.num_views, (), generator=gen))
                    k = views.intrinsics[b, i]
                    c2w = perturb_pose(views.cam_from_world[b, i].double(), rotation_deg=cfg.virtual_rotation_deg,
                                       translation=cfg.virtual_translation, generator=gen).to(k)
                    zbuf = zbuffer_depth(points, k, c2w, h, w)
                    valid = (zbuf > cfg.min_depth) & (zbuf < cfg.max_depth)
                    px = sample_pixels(valid, cfg.virtual_queries, gen).to(k)
                    d.append(rays_from_pixels(px[None], k[None], c2w[None])[0])
                    o.append(camera_centers(c2w)[None].expand(len(px), 3))
                    g.append(lookup(zbuf * valid, px))
                    wt.append(torch.full((len(px),), cfg.virtual_weight, dtype=px.dtype, device=px.device))
                    z.append(z_per_range(px[None], k[None])[0])
            origins.append(torch.cat(o))
            directions.append(torch.cat(d))
            gt.append(torch.cat(g))
            weight.append(torch.cat(wt))
            zfac.append(torch.cat(z))
        return RayQueries(torch.stack(origins), torch.stack(directions)), torch.stack(gt), torch.stack(weight), torch.stack(zfac)

    def training_loss(self, model, batch: dict, *, step: int):
        views: Views = batch["views"]
        gens = [_generator(step, int(i)) for i in batch["index"]]
        queries, gt, weight, zfac = self._queries(views, gens)
        if self.cfg.jitter:
            g = self._jitter(views, gens)
            views, queries = views.with_world_change(g), queries.with_world_change(g)
        out = model(views, queries)
        depth = out.prediction[..., 0] * zfac
        valid = (gt > self.cfg.min_depth) & (gt < self.cfg.max_depth)
        err = (depth.clamp_min(1e-6).log() - gt.clamp_min(1e-6).log()).abs() * valid
        real = weight == 1.0
        # per sample: mean over real rays + virtual_weight x mean over virtual rays; then mean over samples
        def mean_over(sel):
            count = (valid & sel).sum(-1).clamp_min(1)
            return (err * sel).sum(-1) / count
        loss_real = mean_over(real)
        loss_virtual = mean_over(~real) if self.cfg.virtual_views else torch.zeros_like(loss_real)
        loss = (loss_real + self.cfg.virtual_weight * loss_virtual).mean()
        return loss, {"loss_real": float(loss_real.detach().mean()), "loss_virtual": float(loss_virtual.detach().mean())}

    # --- evaluation -----------------------------------------------------------------------------
    def predict(self, model, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict:
        views: Views = batch["views"]
        h, w = views.image_size
        queries, pixels = queries_for_cameras(views.intrinsics, views.cam_from_world, h, w, stride=self.cfg.eval_stride)
        if new_from_old is not None:
            g = new_from_old.to(views.cam_from_world)
            views, queries = views.with_world_change(g), queries.with_world_change(g)
        out = model(views, queries)
        b, v, p, _ = pixels.shape
        zfac = z_per_range(pixels, batch["views"].intrinsics)  # (B, V, P)
        hs, ws = h // self.cfg.eval_stride, w // self.cfg.eval_stride
        depth = (out.prediction[..., 0].view(b, v, p) * zfac).view(b, v, hs, ws)
        gt = lookup(batch["views"].depth, pixels).view(b, v, hs, ws)
        valid = lookup(batch["views"].mask.to(gt.dtype), pixels).view(b, v, hs, ws) > 0.5
        return {"depth": depth, "gt": gt, "valid": valid, "frame": out.frame}

    def metrics(self, prediction: dict, batch: dict) -> list[dict]:
        rows = []
        for b in range(prediction["depth"].shape[0]):
            for v in range(prediction["depth"].shape[1]):
                rows.append(depth_metrics(prediction["depth"][b, v], prediction["gt"][b, v], prediction["valid"][b, v],
                                          min_depth=self.cfg.min_depth, max_depth=self.cfg.max_depth))
        return rows

    def train_statistics(self, dataset) -> dict:
        values = []
        for i in range(0, len(dataset), max(1, len(dataset) // 64)):
            views = dataset[i]["views"]
            d = views.depth[views.mask & (views.depth > self.cfg.min_depth) & (views.depth < self.cfg.max_depth)]
            values.append(d[torch.randperm(len(d), generator=torch.Generator().manual_seed(i))[:4096]])
        return {"median_depth": float(torch.cat(values).median())}

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict]:
        views = batch["views"]
        const = torch.full_like(views.depth, train_statistics["median_depth"])
        return [depth_metrics(const[b, v], views.depth[b, v], views.mask[b, v], min_depth=self.cfg.min_depth, max_depth=self.cfg.max_depth)
                for b in range(views.depth.shape[0]) for v in range(views.depth.shape[1])]

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
        """Per sample a PNG: rows = input views; columns = image | GT depth | predicted depth | abs. rel. error."""
        out_dir = Path(out_dir)
        paths = []
        views = batch["views"]
        s = self.cfg.eval_stride
        for b in range(prediction["depth"].shape[0]):
            rows = []
            for v in range(prediction["depth"].shape[1]):
                img = (views.images[b, v, :, s // 2 :: s, s // 2 :: s].permute(1, 2, 0).clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
                gt = prediction["gt"][b, v].cpu().numpy()
                pr = prediction["depth"][b, v].cpu().numpy()
                valid = prediction["valid"][b, v].cpu().numpy() & (gt > 0)
                lo, hi = (float(np.percentile(gt[valid], 2)), float(np.percentile(gt[valid], 98))) if valid.any() else (0.1, 10.0)
                err = np.where(valid, np.abs(pr - gt) / np.maximum(gt, 1e-6), 0.0)
                err_rgb = colorize_depth(err, valid=valid, vmin=0.0, vmax=0.5, cmap="magma")
                rows.append(np.concatenate([img, colorize_depth(gt, valid=valid, vmin=lo, vmax=hi),
                                            colorize_depth(pr, valid=np.ones_like(valid), vmin=lo, vmax=hi), err_rgb], axis=1))
            path = out_dir / f"{prefix}_{b}.png"
            write_png_atomic(path, np.concatenate(rows, axis=0))
            paths.append(path)
        return paths


TASK = TaskSpec(
    name="stereo_depth",
    description="Wide-baseline stereo depth: two posed images -> metric depth of every pixel (the paper's main task)",
    config_class=StereoDepthConfig,
    build=StereoDepthTask,
)

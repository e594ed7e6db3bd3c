"""Stereo depth: inputs two posed images; queries the rays of both views (plus virtual cameras in
training); output metric depth per ray. Loss: L1 on log depth (1.0 real, 0.2 virtual views)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from equiperceiver.containers import Views
from equiperceiver.data.augment import augment_batch
from equiperceiver.geometry.depth_maps import perturb_pose, unproject_depth, zbuffer_depth
from equiperceiver.model import DepthHead
from equiperceiver.tasks import TaskSpec
from equiperceiver.tasks.toolkit.camera_jitter import camera_jitter
from equiperceiver.tasks.toolkit.camera_sets import camera_sets
from equiperceiver.tasks.toolkit.depth_task import (
    DepthEvaluation,
    DepthTask,
    laplace_scale_nll,
    sample_depth_rays,
    stack_depth_rays,
    two_part_log_l1,
    valid_depth,
)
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
    def __init__(self, base):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, index):
        return {"views": _stereo_views(self.base[index]), "index": index}


def _is_recording(source: str) -> bool:
    folder = Path(source.partition(":")[2] if source.startswith(("scannet:", "tum:", "colmap:")) else source)
    return (
        source.startswith(("scannet:", "tum:", "colmap:"))
        or (folder / "pose").is_dir()
        or (folder / "rgb.txt").is_file()
    )


class _Resized(torch.utils.data.Dataset):
    """2-view samples of a pair dataset, resized to the model's training resolution; ``colmap`` carries a
    COLMAP source's sparse points (:class:`_ColmapSparse`), else None."""

    def __init__(self, pairs, size, colmap=None):
        self.pairs, self.size, self.colmap = pairs, size, colmap

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, index):
        from equiperceiver.data.transforms import resize_views

        return resize_views(self.pairs[index], self.size)


def _recording_pairs(source: str, size: tuple[int, int], *, max_pairs: int):
    """``scannet:DIR`` or ``tum:DIR`` (or such a folder, recognised by its files): stereo pairs chosen by
    pose distance (0.1-0.6 m, at most 30 deg apart, as wide-baseline benchmarks), at most ``max_pairs``."""
    from equiperceiver.data.errors import DataError
    from equiperceiver.data.pairs import PairDataset, pairs_by_pose_distance
    from equiperceiver.data.rgbd import load_scannet, load_tum

    kind, _, path = (
        source.partition(":") if source.startswith(("scannet:", "tum:", "colmap:")) else ("", "", source)
    )
    folder = Path(path)
    if kind == "colmap":
        pairs, sparse = _colmap_pairs(folder, max_pairs=max_pairs)
        return _Resized(pairs, size, colmap=sparse)
    if not kind:
        kind = "scannet" if (folder / "pose").is_dir() else "tum"
    sequence = load_scannet(folder) if kind == "scannet" else load_tum(folder)
    pairs = pairs_by_pose_distance(sequence.cam_from_world)
    if not pairs:
        raise DataError(folder, "no frame pairs 0.1-0.6 m and at most 30 deg apart: nothing to evaluate")
    step = max(1, len(pairs) // max_pairs)
    return _Resized(PairDataset.from_source(sequence, pairs[::step][:max_pairs]), size)


class _ColmapSparse:
    """What the sparse-point agreement of a COLMAP source needs, in the normalised (metric) frame: per pair
    ``(i, j)``; view ``names``; ``cam_from_world (V, 4, 4)``; ``points (N, 3)``; ``observations`` per view
    ``(point_index, xy)`` at ``image_size (H, W)``; ``scale``: how the model's units were put into metres."""

    def __init__(self, *, pairs, names, cam_from_world, points, observations, image_size, scale: dict):
        self.pairs, self.names, self.cam_from_world, self.points = pairs, names, cam_from_world, points
        self.observations, self.image_size, self.scale = observations, image_size, scale


def _colmap_pairs(model_dir: Path, *, max_pairs: int):
    """``colmap:MODEL_DIR`` (images in ``images/`` beside the model or its project): COLMAP model + depth.

    Depth: metric GT files beside the images (``depth/<name>.npy`` or 16-bit ``.png``) when present,
    else COLMAP's dense ``stereo/depth_maps`` (model units), else none (only the sparse-point agreement
    is measured). The model sees metric poses: with GT depth the translations are scaled by the metres
    per unit the sparse points measure against it; otherwise so that the median sparse depth is 2.5 m
    (``reconstruct``'s normalisation; COLMAP depth scaled alike). Pairs: each view with its best
    co-visible partner (sparse points, triangulation angle). Returns the pairs and a :class:`_ColmapSparse`.
    """
    import warnings

    import numpy as np

    from equiperceiver.data.colmap import load_colmap
    from equiperceiver.data.errors import DataError
    from equiperceiver.data.pairs import PairDataset, ViewsSource
    from equiperceiver.geometry.camera_arrays import invert_pose
    from equiperceiver.reconstruct.depth_files import colmap_depth_folder, read_colmap_depth, read_gt_depth
    from equiperceiver.reconstruct.normalise import scale_translations, scene_normalisation
    from equiperceiver.reconstruct.scale import estimate_scale
    from equiperceiver.reconstruct.selection import select_partners

    candidates = [
        model_dir.parent / "images",
        model_dir.parent.parent / "images",
        model_dir.parent.parent.parent / "images",
    ]
    image_dir = next((c for c in candidates if c.is_dir()), None)
    if image_dir is None:
        raise DataError(model_dir, "no images/ folder beside the COLMAP model or its project")
    scene = load_colmap(model_dir, image_dir)
    views = scene.views
    names = list(views.names)
    poses = views.cam_from_world.double().numpy()
    try:
        depth = read_gt_depth(names, views.image_size, image_dir=image_dir, scene=scene)
        kind = "gt"
    except DataError:
        try:
            folder = colmap_depth_folder(model_dir, image_dir, None)
            depth, _ = read_colmap_depth(names, views.image_size, folder=folder)
            kind = "colmap"
        except DataError as exc:
            warnings.warn(
                f"{model_dir}: no depth to evaluate against ({exc}); only the agreement with the sparse "
                "points is measured",
                stacklevel=2,
            )
            depth, kind = np.zeros((len(names),) + tuple(views.image_size), np.float32), "none"
    try:
        if kind == "gt":
            metres_per_unit = 1.0 / estimate_scale(depth, poses, scene.points_xyz, scene.observations).scale
            scale = {"metres_per_unit": metres_per_unit, "method": "sparse points vs GT depth", "depth": kind}
        else:
            norm = scene_normalisation(poses, scene.points_xyz, scene.observations)
            metres_per_unit = norm.metres_per_unit
            scale = {**norm.to_json(), "depth": kind}
    except ValueError as exc:
        raise DataError(model_dir, str(exc)) from None
    if kind == "colmap":
        depth = depth * np.float32(metres_per_unit)
    poses = scale_translations(poses, metres_per_unit)
    depth_t = torch.from_numpy(depth)
    views = Views(
        images=views.images,
        intrinsics=views.intrinsics,
        cam_from_world=torch.from_numpy(poses).float(),
        depth=depth_t,
        mask=depth_t > 0,
        names=names,
    )
    world_from_cam = invert_pose(poses)
    partners = select_partners(
        world_from_cam[:, :3, 3],
        world_from_cam[:, :3, 2],
        [o[0] for o in scene.observations],
        scene.points_xyz,
        num=1,
    )
    pairs = partners.pairs()[:max_pairs]
    if not pairs:
        raise DataError(model_dir, "no co-visible image pairs in the model: nothing to evaluate")
    sparse = _ColmapSparse(
        pairs=pairs,
        names=names,
        cam_from_world=poses,
        points=scene.points_xyz * metres_per_unit,
        observations=scene.observations,
        image_size=tuple(views.image_size),
        scale=scale,
    )
    return PairDataset.from_source(ViewsSource(views), pairs), sparse


@torch.no_grad()
def _colmap_agreement(task, model, dataset, sparse: _ColmapSparse, *, device, batch_size: int = 4) -> dict:
    """Per (view, partner) image of the evaluation pairs: the predicted depth against the sparse points."""
    from equiperceiver.reconstruct.agreement import view_agreement
    from equiperceiver.train.loop import move_to

    model.eval()
    h, w = sparse.image_size
    out = {}
    for start in range(0, len(dataset), batch_size):
        indices = list(range(start, min(start + batch_size, len(dataset))))
        batch = move_to(task.collate([dataset[k] for k in indices]), device)
        depth = task.predict(model, batch)["depth"].float().cpu().numpy()  # (B, 2, h', w'), metres
        for b, k in enumerate(indices):
            pair = sparse.pairs[k]
            for slot, v in enumerate(pair):
                index, xy = sparse.observations[v]
                dh, dw = depth.shape[2:]
                a = view_agreement(
                    depth[b, slot], sparse.cam_from_world[v], sparse.points[index], xy * [dw / w, dh / h]
                )
                out[f"{sparse.names[v]} (with {sparse.names[pair[1 - slot]]})"] = a
    return out


def augment_training_views(views: Views, cfg: StereoDepthConfig, step: int, indices) -> Views:
    """Views with photometrically augmented images (``cfg.augment``), deterministic in (data seed, step,
    sample)."""
    if not cfg.augment.enabled:
        return views
    gens = [keyed_generator(cfg.data.seed, step, int(i), 0xA6) for i in indices]
    return dataclasses.replace(views, images=augment_batch(views.images, cfg.augment, gens))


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
        if source is not None and _is_recording(source):
            d = self.cfg.data
            return _PairDataset(
                _recording_pairs(source, (d.height, d.width), max_pairs=self.cfg.external_max_pairs)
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
        per_sample = []
        for b, gen in enumerate(gens):
            rays = []
            for v in range(views.num_views):
                valid = valid_depth(
                    views.depth[b, v], views.mask[b, v], min_depth=cfg.min_depth, max_depth=cfg.max_depth
                )
                rays.append(
                    sample_depth_rays(
                        views.depth[b, v],
                        valid,
                        views.intrinsics[b, v],
                        views.cam_from_world[b, v],
                        count=cfg.train_queries,
                        generator=gen,
                    )
                )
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
                    valid = valid_depth(zbuf, None, min_depth=cfg.min_depth, max_depth=cfg.max_depth)
                    rays.append(
                        sample_depth_rays(
                            zbuf,
                            valid,
                            k,
                            c2w,
                            count=cfg.virtual_queries,
                            generator=gen,
                            weight=cfg.virtual_weight,
                        )
                    )
            per_sample.append(rays)
        return stack_depth_rays(per_sample)

    def training_loss(self, model, batch: dict, *, step: int):
        views: Views = batch["views"]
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
        """Extra evaluation output for a ``colmap:`` source: the per-view agreement with the sparse points."""
        from equiperceiver.reconstruct.agreement import MIN_SPEARMAN, agreement_warnings

        sparse = getattr(getattr(dataset, "base", None), "colmap", None)
        if sparse is None:
            return {}
        agree = _colmap_agreement(self, model, dataset, sparse, device=device)
        return {
            "colmap_scale": sparse.scale,
            "sparse_agreement": {
                "views": agree,
                "trustworthy": {n: a["trustworthy"] for n, a in agree.items()},
                "min_spearman": MIN_SPEARMAN,
                "warnings": agreement_warnings(agree),
            },
        }


TASK = TaskSpec(
    name="stereo_depth",
    description="Wide-baseline stereo depth: two posed images -> metric depth of every pixel (the paper's "
    "main task)",
    config_class=StereoDepthConfig,
    build=StereoDepthTask,
)

"""Stereo pairs from recorded data for evaluation: ScanNet / TUM recordings (pairs by pose distance) and
COLMAP models (each view with its best co-visible partner, poses put into metres), resized to a model's
size. A COLMAP source also carries its sparse points (:class:`ColmapSparse`) to measure how well predicted
depth agrees with them.

Sources: ``scannet:DIR``, ``tum:DIR``, ``colmap:MODEL_DIR``, or a recording folder recognised by its files
(``pose/``: ScanNet, ``rgb.txt``: TUM).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from equiperceiver.containers import Views
from equiperceiver.errors import DataError

PREFIXES = ("scannet:", "tum:", "colmap:")


def is_recording_source(source: str) -> bool:
    """Whether ``source`` names a recording or COLMAP model (a prefix of :data:`PREFIXES`, or a folder with
    ScanNet's ``pose/`` or TUM's ``rgb.txt``) rather than a task's own data."""
    folder = Path(source.partition(":")[2] if source.startswith(PREFIXES) else source)
    return source.startswith(PREFIXES) or (folder / "pose").is_dir() or (folder / "rgb.txt").is_file()


@dataclass
class ColmapSparse:
    """What the sparse-point agreement of a COLMAP source needs, in the normalised (metric) frame: ``pairs``
    ``(i, j)`` per dataset item; view ``names``; ``cam_from_world (V, 4, 4)``; ``points (N, 3)``;
    ``observations`` per view ``(point_index, xy)`` at ``image_size (H, W)``; ``scale``: how the model's
    units were put into metres."""

    pairs: list[tuple[int, int]]
    names: list[str]
    cam_from_world: np.ndarray
    points: np.ndarray
    observations: list
    image_size: tuple[int, int]
    scale: dict

    def report(self, depths: list[np.ndarray]) -> dict:
        """``metrics.json`` entries from the predicted depth ``(2, h, w)`` (metres, any resolution) of every
        pair in order: ``colmap_scale`` and ``sparse_agreement`` (per (view, partner) image, trust flags,
        warnings)."""
        from equiperceiver.scenes.agreement import MIN_SPEARMAN, agreement_warnings, view_agreement

        h, w = self.image_size
        agree = {}
        for k, depth in enumerate(depths):
            pair = self.pairs[k]
            for slot, v in enumerate(pair):
                index, xy = self.observations[v]
                dh, dw = depth.shape[1:]
                a = view_agreement(
                    depth[slot], self.cam_from_world[v], self.points[index], xy * [dw / w, dh / h]
                )
                agree[f"{self.names[v]} (with {self.names[pair[1 - slot]]})"] = a
        return {
            "colmap_scale": self.scale,
            "sparse_agreement": {
                "views": agree,
                "trustworthy": {n: a["trustworthy"] for n, a in agree.items()},
                "min_spearman": MIN_SPEARMAN,
                "warnings": agreement_warnings(agree),
            },
        }


class ResizedPairs(Dataset):
    """2-view samples of a pair dataset, resized to ``size (H, W)``; ``colmap`` carries a COLMAP source's
    sparse points (:class:`ColmapSparse`), else None."""

    def __init__(self, pairs: Dataset, size: tuple[int, int], colmap: ColmapSparse | None = None):
        self.pairs, self.size, self.colmap = pairs, size, colmap

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, index) -> Views:
        from equiperceiver.data.transforms import resize_views

        return resize_views(self.pairs[index], self.size)


def recording_pairs(source: str, size: tuple[int, int], *, max_pairs: int) -> ResizedPairs:
    """``scannet:DIR`` or ``tum:DIR`` (or such a folder, recognised by its files): stereo pairs chosen by
    pose distance (0.1-0.6 m, at most 30 deg apart, as wide-baseline benchmarks), at most ``max_pairs``;
    ``colmap:MODEL_DIR``: :func:`colmap_pairs`. Views resized to ``size (H, W)``."""
    from equiperceiver.data.pairs import PairDataset, pairs_by_pose_distance
    from equiperceiver.data.rgbd import load_scannet, load_tum

    kind, _, path = source.partition(":") if source.startswith(PREFIXES) else ("", "", source)
    folder = Path(path)
    if kind == "colmap":
        pairs, sparse = colmap_pairs(folder, max_pairs=max_pairs)
        return ResizedPairs(pairs, size, colmap=sparse)
    if not kind:
        kind = "scannet" if (folder / "pose").is_dir() else "tum"
    sequence = load_scannet(folder) if kind == "scannet" else load_tum(folder)
    pairs = pairs_by_pose_distance(sequence.cam_from_world)
    if not pairs:
        raise DataError(folder, "no frame pairs 0.1-0.6 m and at most 30 deg apart: nothing to evaluate")
    step = max(1, len(pairs) // max_pairs)
    return ResizedPairs(PairDataset.from_source(sequence, pairs[::step][:max_pairs]), size)


def colmap_pairs(model_dir: Path, *, max_pairs: int) -> tuple[Dataset, ColmapSparse]:
    """``colmap:MODEL_DIR`` (images in ``images/`` beside the model or its project): COLMAP model + depth.

    Depth: metric GT files beside the images (``depth/<name>.npy`` or 16-bit ``.png``) when present,
    else COLMAP's dense ``stereo/depth_maps`` (model units), else none (only the sparse-point agreement
    is measured). The model sees metric poses: with GT depth the translations are scaled by the metres
    per unit the sparse points measure against it; otherwise so that the median sparse depth is 2.5 m
    (``reconstruct``'s normalisation; COLMAP depth scaled alike). Pairs: each view with its best
    co-visible partner (sparse points, triangulation angle). Returns the pair dataset and its
    :class:`ColmapSparse`.
    """
    from equiperceiver.data.colmap import load_colmap
    from equiperceiver.data.pairs import PairDataset, ViewsSource
    from equiperceiver.geometry.camera_arrays import invert_pose
    from equiperceiver.scenes.depth_files import colmap_depth_folder, read_colmap_depth, read_gt_depth
    from equiperceiver.scenes.normalise import scale_translations, scene_normalisation
    from equiperceiver.scenes.scale import estimate_scale
    from equiperceiver.scenes.selection import select_partners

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
    sparse = ColmapSparse(
        pairs=pairs,
        names=names,
        cam_from_world=poses,
        points=scene.points_xyz * metres_per_unit,
        observations=scene.observations,
        image_size=tuple(views.image_size),
        scale=scale,
    )
    return PairDataset.from_source(ViewsSource(views), pairs), sparse

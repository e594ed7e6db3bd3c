"""Camera-set datasets for image task plugins: generated synthetic rooms (rendered once per process) or
a folder written by ``equiperceiver synth``."""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Literal

from torch.utils.data import Dataset


@dataclass
class CameraSetData:
    """The ``task.data`` section of image tasks. ``source`` (training) and ``eval_source``: ``synthetic``
    (generated rooms; training and evaluation scenes from different seeds) or a folder written by
    ``equiperceiver synth`` (with ``--extra-views`` >= ``num_extra_views``). Camera sets have
    ``2 + num_extra_views`` views; views 0 and 1 are the stereo pair. ``photo_like``: generated rooms
    with the handheld-photo variety (``photo_synth_config``: random camera per set, so ``hfov_deg`` is
    unused; clutter, outdoor yards, photo textures, coloured lights; see docs/data.md)."""

    source: str = "synthetic"
    eval_source: str = "synthetic"
    height: int = 64
    width: int = 80
    hfov_deg: float = 60.0
    num_extra_views: int = 0
    train_scenes: int = 40
    train_sets_per_scene: int = 3
    eval_scenes: int = 6
    eval_sets_per_scene: int = 2
    seed: int = 0
    eval_seed: int = 100_000
    photo_like: bool = False

    def __post_init__(self) -> None:
        for key, low in (
            ("height", 8),
            ("width", 8),
            ("train_scenes", 1),
            ("train_sets_per_scene", 1),
            ("eval_scenes", 1),
            ("eval_sets_per_scene", 1),
            ("num_extra_views", 0),
        ):
            if getattr(self, key) < low:
                raise ValueError(f"{key}: expected >= {low}, got {getattr(self, key)!r}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg: expected a field of view in (0, 180) degrees, got {self.hfov_deg!r}")


def camera_sets(
    data: CameraSetData, split: Literal["train", "eval"], source: str | None = None, *, normals: bool = False
) -> Dataset:
    """Items are :class:`~equiperceiver.data.Views` of ``2 + data.num_extra_views`` views.

    ``synthetic``: ``train_scenes x train_sets_per_scene`` sets from ``seed`` (or the eval counts from
    ``eval_seed``), rendered once and kept in memory; the same arguments in the same process return
    the same dataset object (benchmarks running several models share the renders). Otherwise the
    source (``source`` overrides ``data.source``) is a dataset folder, read with ``normals`` or without.
    """
    source = source or (data.source if split == "train" else data.eval_source)
    if source != "synthetic":
        return _read(source, normals, split)
    d = data
    scenes, sets, s = (
        (d.train_scenes, d.train_sets_per_scene, d.seed)
        if split == "train"
        else (d.eval_scenes, d.eval_sets_per_scene, d.eval_seed)
    )
    return _rendered(d.height, d.width, d.hfov_deg, d.num_extra_views, scenes, sets, s, split, d.photo_like)


@functools.lru_cache(maxsize=8)
def _read(source, normals, split):
    from equiperceiver.data.cache import CachedDataset
    from equiperceiver.data.synthetic.dataset import SyntheticFolderDataset

    return CachedDataset(
        SyntheticFolderDataset(source, normals=normals), description=f"read {split} data"
    ).fill()


RENDER_WORKERS = min(2, os.cpu_count() or 1)
PARALLEL_RENDER_MIN = 200  # camera sets; below it, starting the workers costs more than it saves


@functools.lru_cache(maxsize=8)
def _rendered(height, width, hfov_deg, num_extra_views, scenes, sets, seed, split, photo_like=False):
    from equiperceiver.data.cache import CachedDataset
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import SynthConfig, photo_synth_config

    if photo_like:
        synth = photo_synth_config(height=height, width=width, num_extra_views=num_extra_views)
    else:
        synth = SynthConfig(height=height, width=width, hfov_deg=hfov_deg, num_extra_views=num_extra_views)
    base = SyntheticDataset(config=synth, num_scenes=scenes, sets_per_scene=sets, seed=seed)
    # rendering is single-threaded: large sets render in worker processes, a scene's sets in one worker
    workers = RENDER_WORKERS if scenes * sets >= PARALLEL_RENDER_MIN else 0
    return CachedDataset(base, description=f"render {split} data").fill(workers=workers, chunk=sets)


def check_num_inputs(num_inputs: int, data: CameraSetData, *, target: str, key: str = "num_inputs") -> None:
    """Raise unless ``1 <= num_inputs <= 1 + data.num_extra_views`` (the last view of a set is the
    ``target``); the error names the config ``key``."""
    if not isinstance(num_inputs, int) or not 1 <= num_inputs <= 1 + data.num_extra_views:
        raise ValueError(
            f"{key}: expected 1..{1 + data.num_extra_views} (the last view of each set is the {target}; "
            f"data.num_extra_views = {data.num_extra_views}), got {num_inputs}"
        )


class InputsAndTarget(Dataset):
    """Camera sets split into ``{"views": views 0 .. num_inputs-1, "target": the last view, "index": i}``.

    ``depth=False`` drops depth and mask (e.g. when only the target's pose is GT); normals are dropped."""

    def __init__(self, base: Dataset, num_inputs: int, *, depth: bool = True):
        self.base, self.num_inputs, self.depth = base, num_inputs, depth

    def __len__(self) -> int:
        return len(self.base)

    def _keep(self, views):
        from equiperceiver.containers import Views

        return Views(
            images=views.images,
            intrinsics=views.intrinsics,
            cam_from_world=views.cam_from_world,
            names=views.names,
            depth=views.depth if self.depth else None,
            mask=views.mask if self.depth else None,
        )

    def __getitem__(self, index: int) -> dict:
        views = self.base[index]
        if views.num_views < self.num_inputs + 1:
            raise ValueError(
                f"camera set {index}: {views.num_views} views, need {self.num_inputs} inputs + 1 target view"
            )
        return {
            "views": self._keep(views.select(list(range(self.num_inputs)))),
            "target": self._keep(views.select([views.num_views - 1])),
            "index": index,
        }

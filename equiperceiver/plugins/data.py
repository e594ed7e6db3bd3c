"""Camera-set datasets for image task plugins: generated synthetic rooms (rendered once per process) or
a folder written by ``equiperceiver synth``."""

from __future__ import annotations

import functools
from typing import Literal

from torch.utils.data import Dataset


def camera_sets(*, source: str, split: Literal["train", "eval"], height: int, width: int, hfov_deg: float,
                num_extra_views: int, train_scenes: int, train_sets_per_scene: int, eval_scenes: int,
                eval_sets_per_scene: int, seed: int, eval_seed: int) -> Dataset:
    """Items are :class:`~equiperceiver.data.Views` of ``2 + num_extra_views`` views (0, 1: the stereo pair).

    ``source="synthetic"``: ``train_scenes x train_sets_per_scene`` sets from ``seed`` (or the eval
    counts from ``eval_seed``), rendered once and kept in memory; the same arguments in the same
    process return the same dataset object (benchmarks running several models share the renders).
    Otherwise ``source`` is a dataset folder (``equiperceiver synth``), read without normals.
    """
    if source != "synthetic":
        from equiperceiver.data.synthetic.dataset import SyntheticFolderDataset

        return SyntheticFolderDataset(source, normals=False)
    scenes, sets, s = (train_scenes, train_sets_per_scene, seed) if split == "train" else (eval_scenes, eval_sets_per_scene, eval_seed)
    return _rendered(height, width, hfov_deg, num_extra_views, scenes, sets, s, split)


@functools.lru_cache(maxsize=8)
def _rendered(height, width, hfov_deg, num_extra_views, scenes, sets, seed, split):
    from equiperceiver.data.cache import CachedDataset
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import SynthConfig

    synth = SynthConfig(height=height, width=width, hfov_deg=hfov_deg, num_extra_views=num_extra_views)
    base = SyntheticDataset(config=synth, num_scenes=scenes, sets_per_scene=sets, seed=seed)
    return CachedDataset(base, description=f"render {split} data").fill()

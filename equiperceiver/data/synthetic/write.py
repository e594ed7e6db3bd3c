"""Writing a whole synthetic dataset to disk (what ``equiperceiver synth`` runs), with a progress bar."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.synthetic.generate import (
    SceneCache,
    SynthConfig,
    generate_sample,
)
from equiperceiver.data.synthetic.scene_folder import (
    DEPTH_FORMATS,
    FORMAT,
    VERSION,
    write_scene_folder,
)
from equiperceiver.errors import DataError
from equiperceiver.files import write_json_atomic


def set_roles(set_size: int) -> list[str]:
    """Role of each view in a camera set: ``reference``, ``source`` (the stereo pair), then ``extra``."""
    return ["reference", "source"] + ["extra"] * (set_size - 2)


def write_synthetic_dataset(
    out_dir: str | Path,
    *,
    num_scenes: int,
    views_per_scene: int,
    config: SynthConfig | None = None,
    seed: int = 0,
    depth_format: str = "png16",
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Generate ``num_scenes`` scenes of ``views_per_scene`` views each under ``out_dir``.

    ``views_per_scene`` must be a multiple of ``config.set_size`` (2 + extra views): each scene
    holds ``views_per_scene / set_size`` camera sets. Returns ``out_dir``.
    """
    from tqdm import tqdm

    from equiperceiver.progress import bars_shown

    config = config or SynthConfig()
    out_dir = Path(out_dir)
    if num_scenes < 1 or views_per_scene < 1:
        raise ValueError(
            f"need at least one scene and one view, got {num_scenes} scenes x {views_per_scene} views"
        )
    if views_per_scene % config.set_size:
        raise ValueError(
            f"views_per_scene={views_per_scene} is not a multiple of the camera-set size {config.set_size} "
            f"(a stereo pair + {config.num_extra_views} extra views)"
        )
    if depth_format not in DEPTH_FORMATS:
        raise ValueError(f"depth_format: expected one of {DEPTH_FORMATS}, got {depth_format!r}")
    if (out_dir / "dataset.json").exists() and not overwrite:
        raise DataError(
            out_dir, "already holds a dataset (dataset.json exists); pass overwrite=True / --overwrite"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "dataset.json").unlink(missing_ok=True)  # the folder is incomplete until the end

    cache = SceneCache(config, seed, capacity=1)
    sets_per_scene = views_per_scene // config.set_size
    scene_names = [f"scene_{s:04d}" for s in range(num_scenes)]
    bar = tqdm(
        total=num_scenes * views_per_scene, unit="view", desc="synth", disable=not bars_shown(progress)
    )
    for s, scene_name in enumerate(scene_names):
        samples = []
        for k in range(sets_per_scene):
            samples.append(generate_sample(cache, scene_index=s, set_index=k))
            bar.update(config.set_size)
        views = _concat([views for views, _ in samples])
        intrinsics = np.concatenate([cameras.intrinsics for _, cameras in samples])
        cam_from_world = np.concatenate([cameras.cam_from_world for _, cameras in samples])
        members = [list(range(k * config.set_size, (k + 1) * config.set_size)) for k in range(sets_per_scene)]
        mesh_ply = cache.renderer(s).scene.coloured_mesh().export(file_type="ply")
        write_scene_folder(
            out_dir / scene_name,
            views=views,
            sets=members,
            roles=set_roles(config.set_size) * sets_per_scene,
            depth_format=depth_format,
            mesh_ply=mesh_ply,
            intrinsics=intrinsics,
            cam_from_world=cam_from_world,
        )
    bar.close()
    write_json_atomic(
        out_dir / "dataset.json",
        {
            "format": FORMAT,
            "version": VERSION,
            "seed": seed,
            "height": config.height,
            "width": config.width,
            "depth_format": depth_format,
            "views_per_scene": views_per_scene,
            "set_size": config.set_size,
            "scenes": scene_names,
            "config": dataclasses.asdict(config),
        },
    )
    return out_dir


def _concat(sets: list[Views]) -> Views:
    cat = lambda name: torch.cat([getattr(v, name) for v in sets])  # noqa: E731
    return Views(
        images=cat("images"),
        intrinsics=cat("intrinsics"),
        cam_from_world=cat("cam_from_world"),
        depth=cat("depth"),
        mask=cat("mask"),
        normals=cat("normals"),
        names=[n for v in sets for n in v.names],
    )

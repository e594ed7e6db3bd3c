"""``predict``: posed images (a COLMAP model, or image files + cameras.json) -> per-view depth files; no
fusion.

Inputs are loaded at most ``max_image_side`` pixels on the longer side (intrinsics scaled alike), paired
(``auto``: a COLMAP model's co-visibility as in ``reconstruct``, else pose; or a ``--pairs`` file), shown to
the model in metres (a COLMAP model: scaled so its median sparse depth is ``scene_depth`` m unless ``metric``
or ``metres_per_unit``; cameras.json: metric unless ``metres_per_unit``), and written by
:mod:`~equiperceiver.predict.write` with ``report.json`` (written last).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.errors import DataError
from equiperceiver.files import read_rgb, write_json_atomic
from equiperceiver.stereo.refine import refine_options

REPORT_VERSION = 1


@dataclass(kw_only=True)
class Scene:
    """What was loaded: ``views`` (float32, names set), ``intrinsics (V, 3, 3)`` and
    ``cam_from_world (V, 4, 4)`` float64, the sparse ``points (N, 3)`` and per-view ``observations`` of a
    COLMAP model (else None), and a description of the source for report.json."""

    views: Views
    intrinsics: np.ndarray
    cam_from_world: np.ndarray
    points: np.ndarray | None
    observations: list | None
    source: dict


def output_files(
    out_dir: Path,
    *,
    colmap_dir: str | Path | None = None,
    images: str | Path | None = None,
    cameras: str | Path | None = None,
    image_files: list[str | Path] | None = None,
) -> list[Path]:
    """Every file a prediction of a COLMAP model (``colmap_dir``, ``images``) or of ``image_files`` with
    ``cameras`` writes into ``out_dir`` (SfM's too, for a folder of photos), but report.json. The inputs'
    names are checked on the way (found, distinct output names); nothing is written or loaded."""
    from equiperceiver.predict.write import output_files as view_outputs
    from equiperceiver.scenes.inputs import find_inputs, sfm_files, view_names

    if cameras is not None:
        return view_outputs(out_dir, [e.path.name for e in file_scene_entries(cameras, image_files)])
    found = find_inputs(colmap_dir, images)
    return [*sfm_files(found, out_dir), *view_outputs(out_dir, view_names(found))]


def load_colmap_scene(
    path: str | Path,
    images: str | Path | None,
    *,
    out_dir: Path,
    max_image_side: int | None,
    progress: bool,
    overwrite: bool = False,
) -> Scene:
    """A COLMAP model (or project, or a folder of photos after SfM into ``out_dir/colmap``, replacing an
    earlier SfM there only with ``overwrite``) with its images."""
    from equiperceiver.data.colmap import SfmOptions
    from equiperceiver.scenes.inputs import load_registered, resolve_inputs

    found = resolve_inputs(
        path, images, out_dir=out_dir, sfm_options=SfmOptions(), progress=progress, overwrite=overwrite
    )
    scene, cam_from_world, caught = load_registered(
        found, max_image_side=max_image_side, what="depth prediction"
    )
    views = scene.views
    return Scene(
        views=views,
        intrinsics=views.intrinsics.double().numpy(),
        cam_from_world=cam_from_world,
        points=scene.points_xyz,
        observations=scene.observations,
        source={
            "kind": "colmap",
            "model": str(found.model_dir),
            "images": str(found.image_dir),
            "sfm_run": found.sfm is not None,
            "camera_models": sorted(set(scene.camera_models)),
            "skipped": [s.name for s in scene.skipped],
            "warnings": caught,
        },
    )


def file_scene_entries(cameras: str | Path, images: list[str | Path] | None) -> list:
    """The ``cameras.json`` entries (:class:`~equiperceiver.predict.cameras.CameraEntry`) of ``images``
    (default: every view), checked: two or more, whose output files (named by the file name without its
    suffix) differ."""
    from equiperceiver.predict.cameras import read_cameras_json, select_images
    from equiperceiver.scenes.outputs import check_distinct_stems

    cameras = Path(cameras)
    entries = select_images(read_cameras_json(cameras), images, cameras)
    if len(entries) < 2:
        raise DataError(cameras, f"depth prediction needs two or more images, got {len(entries)}")
    check_distinct_stems([e.path.name for e in entries], cameras)
    return entries


def load_file_scene(
    cameras: str | Path, images: list[str | Path] | None, *, max_image_side: int | None
) -> Scene:
    """The ``images`` (default: every view of ``cameras``) with their cameras from ``cameras.json``."""
    from equiperceiver.data.transforms import fit_size, resize_rgb, scale_intrinsics

    cameras = Path(cameras)
    entries = file_scene_entries(cameras, images)
    names = [e.path.name for e in entries]
    rgb, intrinsics = [], []
    for e in entries:
        image = read_rgb(e.path)
        h, w = image.shape[:2]
        size = fit_size(h, w, max_image_side)
        k = e.intrinsics if size == (h, w) else scale_intrinsics(e.intrinsics, size[1] / w, size[0] / h)
        rgb.append(resize_rgb(image, size))
        intrinsics.append(k)
    sizes = {im.shape[:2] for im in rgb}
    if len(sizes) > 1:
        raise DataError(
            cameras,
            f"images of different sizes {sorted(sizes)} (as loaded): predict takes images of one "
            "size; resize them first",
        )
    cam_from_world = np.stack([e.cam_from_world for e in entries])
    views = Views(
        images=torch.from_numpy(np.stack(rgb)).permute(0, 3, 1, 2).float() / 255.0,
        intrinsics=torch.from_numpy(np.stack(intrinsics)).float(),
        cam_from_world=torch.from_numpy(cam_from_world).float(),
        names=names,
    )
    return Scene(
        views=views,
        intrinsics=np.stack(intrinsics),
        cam_from_world=cam_from_world,
        points=None,
        observations=None,
        source={"kind": "files", "cameras": str(cameras), "images": [str(e.path) for e in entries]},
    )


def choose_pairs(scene: Scene, pairs: str | Path, *, partners: int) -> tuple[list[tuple[int, int]], str]:
    """``pairs``: ``auto`` (co-visibility, then pose; pose only without sparse points) or a ``name_a name_b``
    file."""
    from equiperceiver.predict.pairs import (
        partners_by_covisibility,
        partners_by_pose,
        read_pairs_file,
    )

    if str(pairs) != "auto":
        return read_pairs_file(pairs, list(scene.views.names)), f"file {pairs}"
    if scene.points is not None:
        found = partners_by_covisibility(scene.cam_from_world, scene.points, scene.observations, num=partners)
        return found.pairs(), "auto (co-visibility of the sparse points, then pose)"
    try:
        return partners_by_pose(scene.cam_from_world, num=partners).pairs(), "auto (pose)"
    except ValueError as exc:
        raise DataError(scene.source.get("cameras"), str(exc)) from None


def choose_scale(
    scene: Scene, *, metric: bool, metres_per_unit: float | None, scene_depth: float | None
) -> dict:
    """``metres_per_unit`` the model sees the poses times, ``units`` of the written depth, ``method``."""
    from equiperceiver.scenes.normalise import DEFAULT_SCENE_DEPTH, scene_normalisation

    if scene.points is None:  # cameras.json: metric unless told
        if metres_per_unit is None:
            return {
                "metres_per_unit": 1.0,
                "units": "metres",
                "method": "metric (cameras.json poses in metres)",
            }
        return {
            "metres_per_unit": float(metres_per_unit),
            "units": "pose units",
            "method": f"given (--scale {metres_per_unit:g} m per unit)",
        }
    try:
        norm = scene_normalisation(
            scene.cam_from_world,
            scene.points,
            scene.observations,
            metric=metric,
            metres_per_unit=metres_per_unit,
            scene_depth=DEFAULT_SCENE_DEPTH if scene_depth is None else scene_depth,
        )
    except ValueError as exc:
        raise DataError(scene.source["model"], str(exc)) from None
    units = "metres" if norm.method == "metric" else "COLMAP model units"
    return {
        "metres_per_unit": norm.metres_per_unit,
        "units": units,
        "method": norm.describe(),
        "normalisation": norm.to_json(),
    }


def predict_scene(
    scene: Scene,
    predictor,
    out_dir: str | Path,
    *,
    pairs: str | Path = "auto",
    partners: int = 2,
    metric: bool = False,
    metres_per_unit: float | None = None,
    scene_depth: float | None = None,
    batch_size: int = 4,
    resolutions=(1.0,),
    refine: bool = True,
    refine_window: int | None = None,
    progress: bool = True,
) -> dict:
    """Predict every view of ``scene`` with ``predictor`` and write the files into ``out_dir``; returns the
    report. ``resolutions``: model resolutions per pair (median over them), ``refine``: each view's depth
    refined at the images' resolution against its partners (``DepthPredictor.refine_views``; its ZNCC
    window ``refine_window``, None: the default)."""
    from tqdm import tqdm

    from equiperceiver.predict.pairs import partners_of
    from equiperceiver.predict.write import write_views

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    views = scene.views
    names = list(views.names)
    pair_list, pair_method = choose_pairs(scene, pairs, partners=partners)
    scale = choose_scale(scene, metric=metric, metres_per_unit=metres_per_unit, scene_depth=scene_depth)
    options = refine_options(refine_window)
    bounds = None  # the refinement searches each view's sparse-point depths (a COLMAP model)
    if scene.points is not None and scene.observations is not None:
        from equiperceiver.scenes.normalise import sparse_depth_bounds

        bounds = sparse_depth_bounds(scene.cam_from_world, scene.points, scene.observations)
    with tqdm(total=len(pair_list), desc="predict pairs", unit="pair", disable=not progress) as bar:
        depth, confidence = predictor.predict_views(
            views,
            pair_list,
            metres_per_unit=scale["metres_per_unit"],
            resolutions=resolutions,
            batch_size=batch_size,
            progress=bar,
        )
    if refine:
        with tqdm(total=len(names), desc="refine views", unit="view", disable=not progress) as bar:
            depth, confidence = predictor.refine_views_with_confidence(
                views,
                depth,
                confidence,
                pair_list,
                metres_per_unit=scale["metres_per_unit"],
                depth_bounds=bounds,
                options=options,
                progress=bar,
            )
    t_predict = time.perf_counter() - t0
    rgb = views.images.permute(0, 2, 3, 1).numpy().astype(np.float32)
    with tqdm(total=len(names), desc="write views", unit="view", disable=not progress) as bar:
        records = write_views(
            out_dir,
            names,
            rgb,
            depth,
            confidence,
            scene.intrinsics,
            scene.cam_from_world,
            partners=partners_of(pair_list, len(names)),
            scale=scale,
            progress=bar,
        )
    total = time.perf_counter() - t0
    report = {
        "version": REPORT_VERSION,
        "inputs": {**scene.source, "image_size": list(views.image_size), "num_views": len(names)},
        "model": {
            "checkpoint": str(predictor.path),
            "task": predictor.spec.name,
            "kind": predictor.model_kind,
            "resolution": list(predictor.size),
            "resolutions": list(predictor.resolve_resolutions(resolutions)),
            "refine": bool(refine),
            "refine_window": options.window if refine else None,
            "device": str(predictor.device),
            "confidence": confidence is not None,
        },
        "pairs": {"method": pair_method, "pairs": [[names[i], names[j]] for i, j in pair_list]},
        "scale": scale,
        "views": records,
        "timings": {
            "predict": round(t_predict, 4),
            "total": round(total, 4),
            "per_view": round(total / len(names), 4),
        },
    }
    write_json_atomic(out_dir / "report.json", report)
    return report

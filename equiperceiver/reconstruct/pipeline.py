"""``reconstruct``: posed images -> per-view depth -> scale -> consistency filter -> point cloud + mesh +
preview.

Stages (one progress bar each): inputs (SfM if needed), load, select, depth, scale, filter, fuse,
mesh, write. Everything lives in the COLMAP model's frame and units. A depth model sees the poses
scaled to (guessed or given) metres first (:mod:`~equiperceiver.reconstruct.normalise`) and its depth
is mapped back; the sparse points then give the scale of metric depth (model: a fine alignment; gt:
the whole scale) and a per-view agreement check (:mod:`~equiperceiver.reconstruct.agreement`).
Low-confidence depth is dropped before the consistency filter. Outputs in ``out_dir``::

    points.ply            fused coloured point cloud with normals
    mesh.ply|glb|obj      TSDF or Poisson mesh with vertex colours (unless mesh="none"; ``mesh_format``)
    depth/<stem>.png      filtered per-view depth, 16 bit, ``depth_png_units`` per model unit; 0 = none
    depth/<stem>.color.png  the same, colour-mapped
    depth/<stem>.confidence.png  model confidence, colour-mapped with a colour bar (models with
                          confidence only)
    preview.png           point cloud | mesh from the central input camera | the points from 35 deg above it
    report.json           views, partners, scale, sparse agreement, kept fractions, counts, timings
                          (written last)
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from equiperceiver.data.colmap import (
    SfmOptions,
)
from equiperceiver.data.errors import DataError
from equiperceiver.data.files import check_absent, write_json_atomic, write_png_atomic
from equiperceiver.geometry.camera_arrays import camera_centres
from equiperceiver.reconstruct import (
    agreement,
    consistency,
    depth_files,
    fusion,
    outputs,
    preview,
    selection,
    view_alignment,
)
from equiperceiver.reconstruct import mesh as meshing
from equiperceiver.reconstruct.confidence import confidence_filter, kept_fractions
from equiperceiver.reconstruct.inputs import (
    Inputs,
    find_inputs,
    load_registered,
    run_sfm_if_needed,
    sfm_files,
    view_names,
)
from equiperceiver.reconstruct.normalise import SceneNormalisation, scene_normalisation
from equiperceiver.reconstruct.options import ReconstructOptions
from equiperceiver.reconstruct.scale import ScaleEstimate, estimate_scale

AUTO_VOXEL_DIVISOR = 150.0  # auto voxel = median scene depth / this
ORBIT_DEG = 35.0  # preview's third panel: the points from this far above the central camera
REPORT_VERSION = 2


@dataclass(kw_only=True)
class ReconstructResult:
    """Paths of what was written, the report (the content of ``report.json``), and the depth handed to fusion:
    ``depth (V, H, W)`` in model units (0 = dropped) and ``confidence (V, H, W)`` (None without a confidence
    model)."""

    out_dir: Path
    points: Path
    mesh: Path | None
    preview: Path
    report_path: Path
    depth_pngs: list[Path]
    report: dict = field(default_factory=dict)
    depth: np.ndarray | None = None
    confidence: np.ndarray | None = None


class _Stages:
    """A stage bar plus per-stage timings; ``inner(total, desc)`` makes a per-item bar."""

    def __init__(self, names: list[str], progress: bool):
        from tqdm import tqdm

        self._tqdm, self.progress = tqdm, progress
        self.bar = tqdm(total=len(names), desc="reconstruct", unit="stage", disable=not progress)
        self.timings: dict[str, float] = {}
        self._name, self._start = None, 0.0

    def start(self, name: str, note: str = "") -> None:
        self._close_current()
        self._name, self._start = name, time.perf_counter()
        self.bar.set_postfix_str(f"{name}{': ' + note if note else ''}")

    def inner(self, total: int, desc: str):
        return self._tqdm(total=total, desc=desc, unit="view", leave=False, disable=not self.progress)

    def _close_current(self) -> None:
        if self._name is not None:
            self.timings[self._name] = time.perf_counter() - self._start
            self.bar.update()
            self._name = None

    def close(self) -> None:
        self._close_current()
        self.bar.close()


STAGES = ["inputs", "load", "select", "depth", "scale", "filter", "fuse", "mesh", "write"]


def reconstruct(
    path: str | Path,
    *,
    images: str | Path | None = None,
    out_dir: str | Path,
    options: ReconstructOptions,
    overwrite: bool = False,
    sfm_options: SfmOptions | None = None,
) -> ReconstructResult:
    """Reconstruct a COLMAP-posed image set (or a folder of photos, after SfM) into ``out_dir``.

    Args:
        path: a COLMAP model folder (``cameras``/``images``/``points3D``), a project folder holding
            ``sparse/0``, or a folder of images without a model (SfM runs into ``out_dir/colmap``).
        images: the folder the model's image names are relative to (default: ``images/`` beside the model).
        options: see :class:`ReconstructOptions`.
        overwrite: replace an earlier result in ``out_dir``; without it, a file the run would write (or an
            earlier SfM in ``out_dir/colmap``) that exists already is refused before any work.
        sfm_options: for a folder of images (default: SIMPLE_PINHOLE cameras with ``gt`` depth, which
            synthetic captures have, else SIMPLE_RADIAL).

    Raises :class:`DataError` (a ``ValueError``) naming the file or folder for bad input.
    """
    t_total = time.perf_counter()
    out_dir = Path(out_dir)
    if (out_dir / "report.json").exists() and not overwrite:
        raise DataError(
            out_dir,
            "already holds a reconstruction (report.json); pass overwrite=True (--overwrite) to replace it",
        )
    found = find_inputs(path, images)
    planned = [*sfm_files(found, out_dir), *output_files(out_dir, view_names(found), options)]
    if not overwrite:  # every file the run will write, before any work
        check_absent(planned, hint="pass overwrite=True (--overwrite) to replace it")
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = _Stages(STAGES, options.progress)
    try:
        return _run(found, out_dir, options, sfm_options, overwrite, stages, t_total)
    finally:
        stages.close()


def output_files(out_dir: Path, names: list[str], opt: ReconstructOptions) -> list[Path]:
    """The files a reconstruction of views ``names`` writes into ``out_dir`` (module docstring), but
    report.json."""
    files = ["points.ply", *([f"mesh.{opt.mesh_format}"] if opt.mesh != "none" else []), "preview.png"]
    suffixes = [".png", ".color.png", *([".confidence.png"] if opt.depth_source == "model" else [])]
    for name in names:
        files += [f"depth/{outputs.view_file_stem(name)}{suffix}" for suffix in suffixes]
    return [out_dir / f for f in files]


def _run(
    found: Inputs,
    out_dir: Path,
    opt: ReconstructOptions,
    sfm_options,
    overwrite: bool,
    stages: _Stages,
    t_total: float,
) -> ReconstructResult:
    # --- inputs and loading ------------------------------------------------------------------------
    stages.start("inputs")
    if sfm_options is None:
        sfm_options = SfmOptions(
            camera_model="SIMPLE_PINHOLE" if opt.depth_source == "gt" else "SIMPLE_RADIAL"
        )
    found = run_sfm_if_needed(
        found, out_dir=out_dir, sfm_options=sfm_options, progress=opt.progress, overwrite=overwrite
    )
    stages.start("load", str(found.model_dir))
    scene, cam_from_world, skipped_warning = load_registered(
        found, max_image_side=opt.max_image_side, what="reconstruction"
    )
    views = scene.views
    names = list(views.names)
    intrinsics = views.intrinsics.double().numpy()
    rgb = views.images.permute(0, 2, 3, 1).numpy().astype(np.float32)
    size = views.image_size
    if opt.depth_source == "colmap" and any(u is not None for u in scene.undistortions):
        warnings.warn(
            f"{found.model_dir}: cameras use {sorted(set(scene.camera_models))}; COLMAP dense depth maps "
            "belong to the undistorted workspace: load its sparse/ model and images/",
            stacklevel=3,
        )

    # --- view selection -----------------------------------------------------------------------------
    stages.start("select")
    centres = camera_centres(cam_from_world)
    axes = np.stack([p[2, :3] for p in cam_from_world])  # optical axis = third row of R_cw
    partners = selection.select_partners(
        centres,
        axes,
        [o[0] for o in scene.observations],
        scene.points_xyz,
        num=opt.partners,
        theta0_deg=opt.selection_angle_deg,
        min_shared=opt.min_shared_points,
    )

    # --- depth --------------------------------------------------------------------------------------
    stages.start("depth", opt.depth_source)
    depth_info: dict = {"source": opt.depth_source}
    confidence = None
    normalisation = None
    if opt.depth_source == "gt":
        depths = depth_files.read_gt_depth(
            names,
            size,
            image_dir=found.image_dir,
            depth_dir=opt.depth_dir,
            units_per_metre=opt.depth_units_per_metre,
            scene=scene,
        )
        depth_info.update(
            folder=str(depth_files.gt_depth_folder(found.image_dir, opt.depth_dir)),
            units_per_metre=depth_files.gt_depth_units(found.image_dir, opt.depth_units_per_metre),
        )
    elif opt.depth_source == "colmap":
        folder = depth_files.colmap_depth_folder(found.model_dir, found.image_dir, opt.colmap_depth_dir)
        depths, kinds = depth_files.read_colmap_depth(names, size, folder=folder)
        depth_info.update(folder=str(folder), kinds={n: k for n, k in zip(names, kinds)})
    else:
        from equiperceiver.predict import load
        from equiperceiver.pretrained import DEFAULT_STEREO
        from equiperceiver.train.runner import choose_device

        device = choose_device(opt.device, key="--device")  # errors name the flag
        predictor = load(
            opt.checkpoint if opt.checkpoint is not None else DEFAULT_STEREO,
            device=str(device),
            task=opt.task,
        )
        try:
            normalisation = scene_normalisation(
                cam_from_world,
                scene.points_xyz,
                scene.observations,
                metric=opt.metric,
                metres_per_unit=opt.scale,
                scene_depth=opt.scene_depth,
            )
        except ValueError as exc:
            raise DataError(found.model_dir, str(exc)) from None
        pairs = partners.pairs()
        bar = stages.inner(len(pairs), "stereo pairs")
        depths, confidence = predictor.predict_views(
            views,
            pairs,
            batch_size=opt.batch_size,  # model units
            metres_per_unit=normalisation.metres_per_unit,
            resolutions=opt.resolutions,
            progress=bar,
        )
        bar.close()
        depth_info.update(
            checkpoint=str(predictor.path),
            task=predictor.spec.name,
            model=predictor.model_kind,
            model_resolution=list(predictor.size),
            resolutions=list(predictor.resolve_resolutions(opt.resolutions)),
            pairs=len(pairs),
            confidence=confidence is not None,
        )
    valid_fraction = [float((d > 0).mean()) for d in depths]
    if not any(v > 0 for v in valid_fraction):
        raise DataError(found.image_dir, f"the {opt.depth_source} depth maps hold no valid depth")

    # --- scale --------------------------------------------------------------------------------------
    stages.start("scale")
    scale, applied = _scale(opt, depths, cam_from_world, scene, normalisation)
    if (
        opt.depth_source == "model"
    ):  # the model's own scale (after the normalisation, before the fine alignment)
        agree = agreement.sparse_agreement(
            depths, cam_from_world, scene.points_xyz, scene.observations, names
        )
    depths = depths * np.float32(applied)
    if opt.depth_source != "model":  # gt needs the sparse scale to be comparable at all
        agree = agreement.sparse_agreement(
            depths, cam_from_world, scene.points_xyz, scene.observations, names
        )
    if _sparse_points_set_the_scale(opt, normalisation):  # then each view is aligned to its own points
        depths, fits = view_alignment.align_views(
            depths, cam_from_world, scene.points_xyz, scene.observations, opt.align
        )
        alignment = {"mode": opt.align, "views": {n: f.to_json() for n, f in zip(names, fits)}}
    else:
        alignment = {"mode": "none", "views": {}}
    agreement_warnings = agreement.agreement_warnings(agree)
    for line in agreement_warnings:
        print(line, file=sys.stderr)

    # --- confidence and consistency -----------------------------------------------------------------
    stages.start("filter")
    confidence_note = None
    if opt.min_confidence > 0 and confidence is None:
        confidence_note = (
            f"min_confidence {opt.min_confidence:g} ignored: the {opt.depth_source} depth has no "
            "confidence"
            + (" (the checkpoint has no confidence output)" if opt.depth_source == "model" else "")
        )
        print(f"warning: {confidence_note}", file=sys.stderr)
    confident = confidence_filter(depths, confidence, opt.min_confidence)
    bar = stages.inner(len(names), "consistency")
    model_pixel = depths.shape[-1] / depth_info["model_resolution"][1] if opt.depth_source == "model" else 1.0
    min_consistent, px_tolerance, depth_tolerance = opt.consistency_settings(model_pixel)
    masks = consistency.consistency_masks(
        confident,
        intrinsics,
        cam_from_world,
        partners.partners,
        min_consistent=min_consistent,
        px_tolerance=px_tolerance,
        depth_tolerance=depth_tolerance,
        progress=bar,
    )
    bar.close()
    valid = depths > 0
    kept = [float(m.sum() / max(v.sum(), 1)) for m, v in zip(masks, valid)]
    kept_total = float(masks.sum() / max(valid.sum(), 1))
    stage_kept, stage_kept_per_view = kept_fractions(
        {"depth": valid, "confidence": confident > 0, "consistency": masks}
    )
    if not masks.any():
        raise DataError(
            found.model_dir,
            "no pixel passed the confidence and multi-view consistency checks: the "
            "depth maps disagree (wrong scale? try --min-consistent 0 and "
            "--min-confidence 0 to see the unfiltered depth)",
        )
    filtered = np.where(masks, depths, 0.0).astype(np.float32)

    # --- fusion -------------------------------------------------------------------------------------
    stages.start("fuse")
    voxel = opt.voxel if opt.voxel is not None else float(np.median(filtered[masks])) / AUTO_VOXEL_DIVISOR
    bar = stages.inner(len(names), "lift")
    points, colours, to_camera = fusion.lift_views(
        rgb, filtered, masks, intrinsics, cam_from_world, progress=bar
    )
    bar.close()
    cloud = fusion.fuse_point_cloud(points, colours, to_camera, voxel=voxel)

    # --- mesh ---------------------------------------------------------------------------------------
    stages.start("mesh", opt.mesh)
    mesh = None
    if opt.mesh == "tsdf":
        bar = stages.inner(len(names), "tsdf")
        mesh = meshing.tsdf_mesh(
            rgb,
            filtered,
            intrinsics,
            cam_from_world,
            voxel=voxel,
            points=np.asarray(cloud.points),
            progress=bar,
        )
        bar.close()
    elif opt.mesh == "poisson":
        mesh = meshing.poisson_mesh(cloud, depth=opt.poisson_depth, trim=opt.poisson_trim)

    # --- outputs ------------------------------------------------------------------------------------
    stages.start("write")
    points_path = outputs.write_point_cloud_ply(out_dir / "points.ply", cloud)
    mesh_path = (
        outputs.write_mesh(out_dir / f"mesh.{opt.mesh_format}", mesh, file_format=opt.mesh_format)
        if mesh is not None
        else None
    )
    metric_source = opt.depth_source != "colmap"
    png_units = outputs.depth_png_units(filtered, 1000.0 / scale.scale if metric_source else 1000.0)
    depth_pngs = outputs.write_depth_pngs(out_dir, names, filtered, units=png_units)
    confidence_pngs = (
        outputs.write_confidence_pngs(out_dir, names, confidence, valid) if confidence is not None else []
    )
    preview_path = _write_preview(
        out_dir / "preview.png", cloud, mesh, intrinsics, cam_from_world, size, voxel, opt.preview_width
    )
    mesh_stats = _mesh_stats(mesh)
    stages.close()
    total = time.perf_counter() - t_total
    report = {
        "version": REPORT_VERSION,
        "inputs": {
            "model": str(found.model_dir),
            "images": str(found.image_dir),
            "sfm_run": found.sfm is not None,
            "image_size": [int(size[0]), int(size[1])],
            "skipped": [s.name for s in scene.skipped],
            "warnings": skipped_warning,
        },
        "options": _options_json(opt),
        "views_used": names,
        "num_views": len(names),
        "partners": {
            n: {"views": [names[j] for j in p], "method": m, "score": s, "shared_points": c}
            for n, p, m, s, c in zip(
                names, partners.partners, partners.method, partners.score, partners.shared
            )
        },
        "depth": {**depth_info, "valid_fraction": dict(zip(names, valid_fraction))},
        "scale": {
            **scale.to_json(names),
            "applied": applied,
            "normalisation": normalisation.to_json() if normalisation else None,
            "alignment": alignment,
        },
        "sparse_agreement": {
            "views": agree,
            "trustworthy": {n: a["trustworthy"] for n, a in agree.items()},
            "min_spearman": agreement.MIN_SPEARMAN,
            "warnings": agreement_warnings,
            "depth": "model depth after the normalisation, before the fine alignment"
            if opt.depth_source == "model"
            else "depth after the scale",
        },
        "filter": {
            "kept_fraction": kept_total,
            "kept_fraction_per_view": dict(zip(names, kept)),
            "kept_fraction_of_pixels": stage_kept,
            "kept_fraction_of_pixels_per_view": {
                k: dict(zip(names, v)) for k, v in stage_kept_per_view.items()
            },
            "min_confidence": opt.min_confidence,
            "confidence_note": confidence_note,
            "min_consistent": min_consistent,
            "px_tolerance": px_tolerance,
            "depth_tolerance": depth_tolerance,
        },
        "voxel": voxel,
        "points": {"lifted": len(points), "fused": len(cloud.points)},
        "mesh": {"method": opt.mesh, **mesh_stats},
        "depth_png_units": png_units,
        "outputs": {
            "points": points_path.name,
            "mesh": mesh_path.name if mesh_path else None,
            "preview": preview_path.name,
            "depth": [str(p.relative_to(out_dir)) for p in depth_pngs],
            "confidence": [str(p.relative_to(out_dir)) for p in confidence_pngs],
        },
        "timings": {
            **{k: round(v, 4) for k, v in stages.timings.items()},
            "total": round(total, 4),
            "per_view": round(total / len(names), 4),
        },
    }
    report_path = write_json_atomic(out_dir / "report.json", report)
    return ReconstructResult(
        out_dir=out_dir,
        points=points_path,
        mesh=mesh_path,
        preview=preview_path,
        report_path=report_path,
        depth_pngs=depth_pngs,
        report=report,
        depth=filtered,
        confidence=confidence,
    )


def _scale(
    opt: ReconstructOptions, depths, cam_from_world, scene, normalisation: SceneNormalisation | None
) -> tuple[ScaleEstimate, float]:
    """The scale report (``scale``: model units per unit of the source's metric depth) and the factor applied
    to ``depths``. Model depth arrives in model units already (mapped back by the normalisation): with the
    ``scene-depth`` normalisation the sparse points align it (fine alignment), else only a check is reported.
    COLMAP depth is in model units; gt depth is metric and takes the sparse-point scale unless
    ``metric``/``scale``."""
    try:  # measured whenever the sparse points allow
        check = estimate_scale(depths, cam_from_world, scene.points_xyz, scene.observations)
    except ValueError:
        check = None
    if _sparse_points_set_the_scale(opt, normalisation) or (
        opt.depth_source == "gt" and not opt.metric and opt.scale is None
    ):
        if check is None:  # raises the clear error
            estimate_scale(depths, cam_from_world, scene.points_xyz, scene.observations)
        if normalisation is None:
            return check, check.scale
        # report in model units per metre of predicted depth: fine alignment c over the normalisation s
        f = normalisation.metres_per_unit
        return ScaleEstimate(
            scale=check.scale / f,
            per_view=[None if v is None else v / f for v in check.per_view],
            counts=check.counts,
            log_mad=check.log_mad,
            method=f"scene-depth normalisation (poses x {f:.6g}), then sparse-point fine alignment "
            f"x {check.scale:.6g}",
        ), check.scale
    if opt.depth_source == "colmap":
        method, overall, applied = "none (COLMAP depth is in model units)", 1.0, 1.0
    elif opt.metric:
        method, overall, applied = "none (--metric)", 1.0, 1.0
    else:  # --scale: model depth is in model units already; gt depth (metres) is divided by metres per unit
        method, overall = f"given (--scale {opt.scale:g} m per unit)", 1.0 / opt.scale
        applied = 1.0 if opt.depth_source == "model" else overall
    # model depth is in model units already: the check's ratios become model units per metre through 1/s
    per_unit = 1.0 / normalisation.metres_per_unit if normalisation is not None else 1.0
    if check is not None:
        method += f"; sparse points measure {check.scale * per_unit:.6g}"
    return ScaleEstimate(
        scale=overall,
        per_view=[None if v is None else v * per_unit for v in check.per_view]
        if check
        else [None] * len(depths),
        counts=check.counts if check else [0] * len(depths),
        log_mad=check.log_mad if check else None,
        method=method,
    ), applied


def _sparse_points_set_the_scale(opt: ReconstructOptions, normalisation: SceneNormalisation | None) -> bool:
    """Model depth under the ``scene-depth`` normalisation (no ``metric``/``scale``): the sparse points align
    it, globally and then per view (``align``)."""
    return (
        opt.depth_source == "model"
        and normalisation is not None
        and normalisation.method == "scene-depth"
        and not opt.metric
        and opt.scale is None
    )


def _mesh_stats(mesh) -> dict:
    if mesh is None:
        return {"vertices": 0, "triangles": 0, "watertight": None}
    import trimesh

    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    watertight = (
        bool(trimesh.Trimesh(vertices, triangles, process=True).is_watertight) if len(triangles) else False
    )
    return {"vertices": len(vertices), "triangles": len(triangles), "watertight": watertight}


def _write_preview(
    path: Path, cloud, mesh, intrinsics, cam_from_world, size, voxel: float, width: int
) -> Path:
    k, pose, out_size = preview.preview_camera(intrinsics, cam_from_world, size, width=width)
    panels = [
        preview.render_points(
            np.asarray(cloud.points), np.asarray(cloud.colors), k, pose, out_size, voxel=voxel
        )
    ]
    if mesh is not None:
        colours = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
        panels.append(
            preview.render_mesh(
                np.asarray(mesh.vertices), np.asarray(mesh.triangles), colours, k, pose, out_size
            )
        )
    points = np.asarray(cloud.points)
    if len(points):  # the points once more, seen from 35 degrees above that camera: depth errors show
        side = preview.orbit_camera(pose, np.median(points, axis=0), ORBIT_DEG)
        panels.append(preview.render_points(points, np.asarray(cloud.colors), k, side, out_size, voxel=voxel))
    return write_png_atomic(path, preview.side_by_side(panels))


def _options_json(opt: ReconstructOptions) -> dict:
    from dataclasses import asdict

    return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(opt).items()}

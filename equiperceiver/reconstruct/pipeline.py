"""``reconstruct``: posed images -> per-view depth -> scale -> consistency filter -> point cloud + mesh +
preview.

Stages (one progress bar each, one function each below): inputs (SfM if needed), load, select, depth,
scale (with the sparse agreement and the per-view alignment), filter, fuse, mesh, write. Everything lives in
the COLMAP model's frame and units. A depth model sees the poses scaled to (guessed or given) metres first
(:mod:`~equiperceiver.scenes.normalise`) and its depth is mapped back; the sparse points then give the
scale of metric depth (model: a fine alignment; gt: the whole scale) and a per-view agreement check
(:mod:`~equiperceiver.scenes.agreement`). Low-confidence depth is dropped before the consistency filter.
Outputs in ``out_dir``::

    points.ply            fused coloured point cloud with normals
    mesh.ply|glb|obj      TSDF or Poisson mesh with vertex colours (unless mesh="none"; ``mesh_format``)
    depth/<stem>.png      filtered per-view depth, 16 bit, ``depth_png_units`` per model unit; 0 = none
    depth/<stem>.color.png  the same, colour-mapped
    depth/<stem>.confidence.png  the depth's confidence (a refined view's: the refined depth's),
                          colour-mapped with a colour bar (models with confidence only)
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

from equiperceiver.data.colmap import ColmapScene, SfmOptions
from equiperceiver.errors import DataError
from equiperceiver.files import check_absent, write_json_atomic, write_png_atomic
from equiperceiver.geometry.camera_arrays import camera_centres
from equiperceiver.reconstruct import consistency, outputs, preview, view_alignment
from equiperceiver.reconstruct import mesh as meshing
from equiperceiver.reconstruct.confidence import confidence_filter, kept_fractions
from equiperceiver.reconstruct.options import ReconstructOptions
from equiperceiver.scenes import agreement, depth_files, fusion, selection
from equiperceiver.scenes.inputs import (
    Inputs,
    find_inputs,
    load_registered,
    run_sfm_if_needed,
    sfm_files,
    view_names,
)
from equiperceiver.scenes.normalise import SceneNormalisation, scene_normalisation, sparse_depth_bounds
from equiperceiver.scenes.outputs import (
    depth_png_units,
    view_file_stem,
    write_confidence_pngs,
    write_depth_pngs,
)
from equiperceiver.scenes.scale import ScaleEstimate, estimate_scale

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
        files += [f"depth/{view_file_stem(name)}{suffix}" for suffix in suffixes]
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
    """The stages in order; each hands the next what it made."""
    stages.start("inputs")
    found = _sfm_if_needed(found, out_dir, opt, sfm_options, overwrite)
    stages.start("load", str(found.model_dir))
    loaded = _load(found, opt)
    stages.start("select")
    partners = _select(loaded, opt)
    stages.start("depth", opt.depth_source)
    depth = _depth(loaded, partners, opt, stages)
    stages.start("scale")
    scaled = _scale_stage(loaded, depth, opt)
    stages.start("filter")
    filtered = _filter(loaded, partners, depth, scaled.depths, opt, stages)
    stages.start("fuse")
    fused = _fuse(loaded, filtered, opt, stages)
    stages.start("mesh", opt.mesh)
    mesh = _mesh(loaded, filtered, fused, opt, stages)
    stages.start("write")
    written = _write(out_dir, loaded, depth, scaled, filtered, fused, mesh, opt)
    mesh_stats = _mesh_stats(mesh)
    stages.close()
    total = time.perf_counter() - t_total
    report = _report(
        out_dir, loaded, partners, depth, scaled, filtered, fused, written, opt, mesh_stats, stages, total
    )
    report_path = write_json_atomic(out_dir / "report.json", report)
    return ReconstructResult(
        out_dir=out_dir,
        points=written.points,
        mesh=written.mesh,
        preview=written.preview,
        report_path=report_path,
        depth_pngs=written.depth_pngs,
        report=report,
        depth=filtered.depths,
        confidence=depth.confidence,
    )


# --- inputs ---------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Loaded:
    """The registered views: ``found`` (the model after SfM), the loaded ``scene``, float64
    ``cam_from_world (V, 4, 4)`` and ``intrinsics (V, 3, 3)``, ``rgb (V, H, W, 3)`` float32 in [0, 1], view
    ``names``, image ``size (H, W)``, and the warnings raised while loading (skipped images)."""

    found: Inputs
    scene: ColmapScene
    cam_from_world: np.ndarray
    intrinsics: np.ndarray
    rgb: np.ndarray
    names: list[str]
    size: tuple[int, int]
    warnings: list[str]


def _sfm_if_needed(
    found: Inputs, out_dir: Path, opt: ReconstructOptions, sfm_options, overwrite: bool
) -> Inputs:
    """``found``, with the model SfM makes in ``out_dir/colmap`` when it is a folder of photos (default
    cameras: SIMPLE_PINHOLE for ``gt`` depth, which synthetic captures have, else SIMPLE_RADIAL)."""
    if sfm_options is None:
        sfm_options = SfmOptions(
            camera_model="SIMPLE_PINHOLE" if opt.depth_source == "gt" else "SIMPLE_RADIAL"
        )
    return run_sfm_if_needed(
        found, out_dir=out_dir, sfm_options=sfm_options, progress=opt.progress, overwrite=overwrite
    )


def _load(found: Inputs, opt: ReconstructOptions) -> _Loaded:
    """The registered images at most ``max_image_side`` pixels on the longer side, with their cameras."""
    scene, cam_from_world, skipped_warning = load_registered(
        found, max_image_side=opt.max_image_side, what="reconstruction"
    )
    views = scene.views
    if opt.depth_source == "colmap" and any(u is not None for u in scene.undistortions):
        warnings.warn(
            f"{found.model_dir}: cameras use {sorted(set(scene.camera_models))}; COLMAP dense depth maps "
            "belong to the undistorted workspace: load its sparse/ model and images/",
            stacklevel=4,  # the caller of reconstruct()
        )
    return _Loaded(
        found=found,
        scene=scene,
        cam_from_world=cam_from_world,
        intrinsics=views.intrinsics.double().numpy(),
        rgb=views.images.permute(0, 2, 3, 1).numpy().astype(np.float32),
        names=list(views.names),
        size=views.image_size,
        warnings=skipped_warning,
    )


def _select(loaded: _Loaded, opt: ReconstructOptions) -> selection.Partners:
    """Each view's partners: co-visibility of the sparse points weighted by triangulation angle, then pose."""
    cam_from_world = loaded.cam_from_world
    return selection.select_partners(
        camera_centres(cam_from_world),
        np.stack([p[2, :3] for p in cam_from_world]),  # optical axis = third row of R_cw
        [o[0] for o in loaded.scene.observations],
        loaded.scene.points_xyz,
        num=opt.partners,
        theta0_deg=opt.selection_angle_deg,
        min_shared=opt.min_shared_points,
    )


# --- depth ----------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Depth:
    """``maps (V, H, W)``: each view's depth from the source (model depth in model units, mapped back by the
    ``normalisation``; gt metric; colmap in model units); ``confidence (V, H, W)`` or None; ``info``: the
    report's description of the source; ``valid_fraction`` per view."""

    maps: np.ndarray
    confidence: np.ndarray | None
    normalisation: SceneNormalisation | None
    info: dict
    valid_fraction: list[float]


def _depth(loaded: _Loaded, partners: selection.Partners, opt: ReconstructOptions, stages: _Stages) -> _Depth:
    """Depth from ``opt.depth_source``: ground-truth files beside the images, COLMAP's dense maps, or the
    stereo model on the partner pairs; DataError when no view holds any."""
    names, size, found = loaded.names, loaded.size, loaded.found
    info: dict = {"source": opt.depth_source}
    confidence = None
    normalisation = None
    if opt.depth_source == "gt":
        depths = depth_files.read_gt_depth(
            names,
            size,
            image_dir=found.image_dir,
            depth_dir=opt.depth_dir,
            units_per_metre=opt.depth_units_per_metre,
            scene=loaded.scene,
        )
        info.update(
            folder=str(depth_files.gt_depth_folder(found.image_dir, opt.depth_dir)),
            units_per_metre=depth_files.gt_depth_units(found.image_dir, opt.depth_units_per_metre),
        )
    elif opt.depth_source == "colmap":
        folder = depth_files.colmap_depth_folder(found.model_dir, found.image_dir, opt.colmap_depth_dir)
        depths, kinds = depth_files.read_colmap_depth(names, size, folder=folder)
        info.update(folder=str(folder), kinds={n: k for n, k in zip(names, kinds)})
    else:
        depths, confidence, normalisation = _model_depth(loaded, partners, opt, stages, info)
    valid_fraction = [float((d > 0).mean()) for d in depths]
    if not any(v > 0 for v in valid_fraction):
        raise DataError(found.image_dir, f"the {opt.depth_source} depth maps hold no valid depth")
    return _Depth(
        maps=depths,
        confidence=confidence,
        normalisation=normalisation,
        info=info,
        valid_fraction=valid_fraction,
    )


#: how many times the model's median-scaled abs_rel at the sparse points the refined depth's must exceed for
#: the model's own depth to replace it
REFINE_MARGIN = 1.25
#: and by more than this (relative depth: below it the sparse points' own triangulation error may decide)
REFINE_SLACK = 0.005
#: fewest sparse points in a view for that choice (fewer: the refined depth)
REFINE_MIN_POINTS = 20


def _model_depth(
    loaded: _Loaded, partners: selection.Partners, opt: ReconstructOptions, stages: _Stages, info: dict
) -> tuple[np.ndarray, np.ndarray | None, SceneNormalisation]:
    """The stereo model's depth (model units) and confidence on the partner pairs, the poses shown to it in
    (guessed or given) metres; adds the model's description to ``info``."""
    from equiperceiver.devices import choose_device
    from equiperceiver.predict import load
    from equiperceiver.pretrained import DEFAULT_STEREO

    device = choose_device(opt.device, key="--device")  # errors name the flag
    predictor = load(
        opt.checkpoint if opt.checkpoint is not None else DEFAULT_STEREO,
        device=str(device),
        task=opt.task,
    )
    try:
        normalisation = scene_normalisation(
            loaded.cam_from_world,
            loaded.scene.points_xyz,
            loaded.scene.observations,
            metric=opt.metric,
            metres_per_unit=opt.scale,
            scene_depth=opt.scene_depth,
        )
    except ValueError as exc:
        raise DataError(loaded.found.model_dir, str(exc)) from None
    from equiperceiver.predict import refine_options
    from equiperceiver.predict.predictor import depth_from_pairs

    pairs = partners.pairs()
    refine_pairs = partners.pairs(opt.refine_partners)
    options = refine_options(opt.refine_window)
    bar = stages.inner(len(pairs), "stereo pairs")
    predictions = predictor.predict_pairs(
        loaded.scene.views,
        pairs,
        batch_size=opt.batch_size,  # model units
        metres_per_unit=normalisation.metres_per_unit,
        resolutions=opt.resolutions,
        progress=bar,
    )
    bar.close()
    depths, confidence = depth_from_pairs(len(loaded.names), pairs, predictions)
    info.update(
        checkpoint=str(predictor.path),
        task=predictor.spec.name,
        model=predictor.model_kind,
        model_resolution=list(predictor.size),
        resolutions=list(predictor.resolve_resolutions(opt.resolutions)),
        refine=opt.refine,
        refine_partners=opt.refine_partners if opt.refine else None,
        refine_window=options.window if opt.refine else None,
        pairs=len(pairs),
        refined_pairs=len(refine_pairs) if opt.refine else 0,
        confidence=confidence is not None,
    )
    if opt.refine:
        bar = stages.inner(len(loaded.names), "refined views")
        refined, refined_conf = predictor.refine_views_with_confidence(
            loaded.scene.views,
            depths,
            confidence,
            refine_pairs,
            metres_per_unit=normalisation.metres_per_unit,
            depth_bounds=sparse_depth_bounds(
                loaded.cam_from_world, loaded.scene.points_xyz, loaded.scene.observations
            ),
            options=options,
            progress=bar,
        )
        bar.close()
        depths, info["refined_views"] = _refined_or_model(refined, depths, loaded)
        if confidence is not None:  # a refined view's depth has the refined depth's confidence
            chosen = [info["refined_views"][name]["refined"] for name in loaded.names]
            confidence = np.where(np.asarray(chosen)[:, None, None], refined_conf, confidence)
        for name, choice in info["refined_views"].items():
            if not choice["refined"]:
                print(
                    f"note: {name}: the model's own depth, not the refined one (at the sparse points: "
                    f"median-scaled abs_rel {choice['abs_rel_median_scaled_model']:.3f} against "
                    f"{choice['abs_rel_median_scaled_refined']:.3f}, rank correlation "
                    f"{_rounded(choice['spearman_model'])} against {_rounded(choice['spearman_refined'])})",
                    file=sys.stderr,
                )
    return depths, confidence, normalisation


def _rounded(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _refined_or_model(refined: np.ndarray, model: np.ndarray, loaded: _Loaded) -> tuple[np.ndarray, dict]:
    """Per view the refined depth, or the model's own where the sparse points find the refined one clearly
    less accurate (its median-scaled abs_rel over :data:`REFINE_MARGIN` times the model's plus
    :data:`REFINE_SLACK`) or not trustworthy where the model's is (rank correlation under
    :data:`~equiperceiver.scenes.agreement.MIN_SPEARMAN`: it does not order the points), on at least
    :data:`REFINE_MIN_POINTS` points (with fewer the refined depth). The sparse points are COLMAP's
    independent triangulation, so they catch a refinement that matched wrongly (wide or compressed views).
    Returns the chosen depths ``(V, H, W)`` and the report's ``{name: {"refined": bool, and both depths'
    median-scaled abs_rel and rank correlation}}``."""
    with_refined, with_model = _agreement(refined, loaded), _agreement(model, loaded)
    chosen, report = refined.copy(), {}
    for v, name in enumerate(loaded.names):
        r, m = with_refined[name], with_model[name]
        error_r, error_m = r["abs_rel_median_scaled"], m["abs_rel_median_scaled"]
        checked = r["points"] >= REFINE_MIN_POINTS and None not in (error_r, error_m) and np.isfinite(error_m)
        keep = not checked or error_r <= REFINE_MARGIN * error_m + REFINE_SLACK
        if keep and checked and r["trustworthy"] is False and m["trustworthy"] is True:
            keep = False  # the refined depth does not order the points, the model's does
        if not keep:
            chosen[v] = model[v]
        report[name] = {
            "refined": bool(keep),
            "abs_rel_median_scaled_refined": error_r,
            "abs_rel_median_scaled_model": error_m,
            "spearman_refined": r["spearman"],
            "spearman_model": m["spearman"],
        }
    return chosen, report


# --- scale, agreement, alignment ------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Scaled:
    """``depths``: in model units, after the scale and the per-view ``alignment``; ``scale`` and the factor
    ``applied``; the sparse ``agreement`` per view and its ``warnings``."""

    depths: np.ndarray
    scale: ScaleEstimate
    applied: float
    alignment: dict
    agreement: dict
    warnings: list[str]


def _scale_stage(loaded: _Loaded, depth: _Depth, opt: ReconstructOptions) -> _Scaled:
    """Depth into model units (:func:`_scale`), checked against the sparse points (:func:`_agreement`), then
    aligned per view to them where they set the scale (:func:`_align`); agreement warnings go to stderr."""
    scale, applied = _scale(opt, depth.maps, loaded.cam_from_world, loaded.scene, depth.normalisation)
    scaled = depth.maps * np.float32(applied)
    # model depth is checked at its own scale (after the normalisation, before the fine alignment); gt
    # depth needs the sparse scale to be comparable at all
    agree = _agreement(depth.maps if opt.depth_source == "model" else scaled, loaded)
    aligned, alignment = _align(scaled, loaded, depth.normalisation, opt)
    lines = agreement.agreement_warnings(agree)
    for line in lines:
        print(line, file=sys.stderr)
    return _Scaled(
        depths=aligned, scale=scale, applied=applied, alignment=alignment, agreement=agree, warnings=lines
    )


def _agreement(depths: np.ndarray, loaded: _Loaded) -> dict:
    """Per view, ``depths`` against the sparse points it observes
    (:func:`~equiperceiver.scenes.agreement.sparse_agreement`)."""
    scene = loaded.scene
    return agreement.sparse_agreement(
        depths, loaded.cam_from_world, scene.points_xyz, scene.observations, loaded.names
    )


def _align(
    depths: np.ndarray, loaded: _Loaded, normalisation: SceneNormalisation | None, opt: ReconstructOptions
) -> tuple[np.ndarray, dict]:
    """Where the sparse points set the scale, each view aligned to its own points (``opt.align``); the
    depths and the report's alignment section."""
    if not _sparse_points_set_the_scale(opt, normalisation):
        return depths, {"mode": "none", "views": {}}
    scene = loaded.scene
    depths, fits = view_alignment.align_views(
        depths, loaded.cam_from_world, scene.points_xyz, scene.observations, opt.align
    )
    return depths, {"mode": opt.align, "views": {n: f.to_json() for n, f in zip(loaded.names, fits)}}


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


# --- filters --------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Filtered:
    """``depths (V, H, W)`` float32 with 0 where a pixel was dropped, ``masks`` the pixels kept, ``valid`` the
    pixels with depth before the filters, and the report's ``filter`` section."""

    depths: np.ndarray
    masks: np.ndarray
    valid: np.ndarray
    report: dict


def _filter(
    loaded: _Loaded,
    partners: selection.Partners,
    depth: _Depth,
    depths: np.ndarray,
    opt: ReconstructOptions,
    stages: _Stages,
) -> _Filtered:
    """Low-confidence depth dropped, then the multi-view consistency check against the partners; DataError
    when no pixel is left."""
    names, confidence = loaded.names, depth.confidence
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
    model_pixel = depths.shape[-1] / depth.info["model_resolution"][1] if opt.depth_source == "model" else 1.0
    min_consistent, px_tolerance, depth_tolerance = opt.consistency_settings(model_pixel)
    masks = consistency.consistency_masks(
        confident,
        loaded.intrinsics,
        loaded.cam_from_world,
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
            loaded.found.model_dir,
            "no pixel passed the confidence and multi-view consistency checks: the "
            "depth maps disagree (wrong scale? try --min-consistent 0 and "
            "--min-confidence 0 to see the unfiltered depth)",
        )
    report = {
        "kept_fraction": kept_total,
        "kept_fraction_per_view": dict(zip(names, kept)),
        "kept_fraction_of_pixels": stage_kept,
        "kept_fraction_of_pixels_per_view": {k: dict(zip(names, v)) for k, v in stage_kept_per_view.items()},
        "min_confidence": opt.min_confidence,
        "confidence_note": confidence_note,
        "min_consistent": min_consistent,
        "px_tolerance": px_tolerance,
        "depth_tolerance": depth_tolerance,
    }
    filtered = np.where(masks, depths, 0.0).astype(np.float32)
    return _Filtered(depths=filtered, masks=masks, valid=valid, report=report)


# --- fusion and mesh ------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Fused:
    """The fused coloured ``cloud`` (Open3D, with normals), its ``voxel`` size and the number of points
    ``lifted`` before the voxel downsampling."""

    cloud: object
    voxel: float
    lifted: int


def _fuse(loaded: _Loaded, filtered: _Filtered, opt: ReconstructOptions, stages: _Stages) -> _Fused:
    """Every kept pixel lifted to the world with its colour, voxel-downsampled into one cloud (voxel: the
    given size, else the median kept depth / ``AUTO_VOXEL_DIVISOR``)."""
    depths, masks = filtered.depths, filtered.masks
    voxel = opt.voxel if opt.voxel is not None else float(np.median(depths[masks])) / AUTO_VOXEL_DIVISOR
    bar = stages.inner(len(loaded.names), "lift")
    points, colours, to_camera = fusion.lift_views(
        loaded.rgb, depths, masks, loaded.intrinsics, loaded.cam_from_world, progress=bar
    )
    bar.close()
    cloud = fusion.fuse_point_cloud(points, colours, to_camera, voxel=voxel)
    return _Fused(cloud=cloud, voxel=voxel, lifted=len(points))


def _mesh(loaded: _Loaded, filtered: _Filtered, fused: _Fused, opt: ReconstructOptions, stages: _Stages):
    """The TSDF or Poisson mesh (Open3D), or None for ``mesh="none"``."""
    if opt.mesh == "tsdf":
        bar = stages.inner(len(loaded.names), "tsdf")
        mesh = meshing.tsdf_mesh(
            loaded.rgb,
            filtered.depths,
            loaded.intrinsics,
            loaded.cam_from_world,
            voxel=fused.voxel,
            points=np.asarray(fused.cloud.points),
            progress=bar,
        )
        bar.close()
        return mesh
    if opt.mesh == "poisson":
        return meshing.poisson_mesh(fused.cloud, depth=opt.poisson_depth, trim=opt.poisson_trim)
    return None


# --- outputs --------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Written:
    """The files written (but report.json) and the depth PNGs' units per model unit."""

    points: Path
    mesh: Path | None
    preview: Path
    depth_pngs: list[Path]
    confidence_pngs: list[Path]
    png_units: float


def _write(
    out_dir: Path,
    loaded: _Loaded,
    depth: _Depth,
    scaled: _Scaled,
    filtered: _Filtered,
    fused: _Fused,
    mesh,
    opt: ReconstructOptions,
) -> _Written:
    """points.ply, the mesh, the per-view depth (and confidence) PNGs and preview.png."""
    cloud = fused.cloud
    points_path = outputs.write_point_cloud_ply(out_dir / "points.ply", cloud)
    mesh_path = (
        outputs.write_mesh(out_dir / f"mesh.{opt.mesh_format}", mesh, file_format=opt.mesh_format)
        if mesh is not None
        else None
    )
    metric_source = opt.depth_source != "colmap"
    png_units = depth_png_units(filtered.depths, 1000.0 / scaled.scale.scale if metric_source else 1000.0)
    depth_pngs = write_depth_pngs(out_dir, loaded.names, filtered.depths, units=png_units)
    confidence_pngs = (
        write_confidence_pngs(out_dir, loaded.names, depth.confidence, filtered.valid)
        if depth.confidence is not None
        else []
    )
    preview_path = _write_preview(
        out_dir / "preview.png",
        cloud,
        mesh,
        loaded.intrinsics,
        loaded.cam_from_world,
        loaded.size,
        fused.voxel,
        opt.preview_width,
    )
    return _Written(
        points=points_path,
        mesh=mesh_path,
        preview=preview_path,
        depth_pngs=depth_pngs,
        confidence_pngs=confidence_pngs,
        png_units=png_units,
    )


def _report(
    out_dir: Path,
    loaded: _Loaded,
    partners: selection.Partners,
    depth: _Depth,
    scaled: _Scaled,
    filtered: _Filtered,
    fused: _Fused,
    written: _Written,
    opt: ReconstructOptions,
    mesh_stats: dict,
    stages: _Stages,
    total: float,
) -> dict:
    """The content of report.json (module docstring)."""
    found, names, size = loaded.found, loaded.names, loaded.size
    return {
        "version": REPORT_VERSION,
        "inputs": {
            "model": str(found.model_dir),
            "images": str(found.image_dir),
            "sfm_run": found.sfm is not None,
            "image_size": [int(size[0]), int(size[1])],
            "skipped": [s.name for s in loaded.scene.skipped],
            "warnings": loaded.warnings,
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
        "depth": {**depth.info, "valid_fraction": dict(zip(names, depth.valid_fraction))},
        "scale": {
            **scaled.scale.to_json(names),
            "applied": scaled.applied,
            "normalisation": depth.normalisation.to_json() if depth.normalisation else None,
            "alignment": scaled.alignment,
        },
        "sparse_agreement": {
            "views": scaled.agreement,
            "trustworthy": {n: a["trustworthy"] for n, a in scaled.agreement.items()},
            "min_spearman": agreement.MIN_SPEARMAN,
            "warnings": scaled.warnings,
            "depth": "model depth after the normalisation, before the fine alignment"
            if opt.depth_source == "model"
            else "depth after the scale",
        },
        "filter": filtered.report,
        "voxel": fused.voxel,
        "points": {"lifted": fused.lifted, "fused": len(fused.cloud.points)},
        "mesh": {"method": opt.mesh, **mesh_stats},
        "depth_png_units": written.png_units,
        "outputs": {
            "points": written.points.name,
            "mesh": written.mesh.name if written.mesh else None,
            "preview": written.preview.name,
            "depth": [str(p.relative_to(out_dir)) for p in written.depth_pngs],
            "confidence": [str(p.relative_to(out_dir)) for p in written.confidence_pngs],
        },
        "timings": {
            **{k: round(v, 4) for k, v in stages.timings.items()},
            "total": round(total, 4),
            "per_view": round(total / len(names), 4),
        },
    }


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

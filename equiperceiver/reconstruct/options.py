"""The settings of one reconstruction (what ``equiperceiver reconstruct`` fills from its flags)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from equiperceiver.predict.resolutions import check_resolutions
from equiperceiver.reconstruct.confidence import DEFAULT_MIN_CONFIDENCE
from equiperceiver.reconstruct.view_alignment import ALIGN_MODES, AlignMode
from equiperceiver.scenes.normalise import DEFAULT_SCENE_DEPTH

DepthSource = Literal["model", "gt", "colmap"]
MeshMethod = Literal["tsdf", "poisson", "none"]
MeshFormat = Literal["ply", "glb", "obj"]


@dataclass(frozen=True, kw_only=True)
class ReconstructOptions:
    """Settings of :func:`equiperceiver.reconstruct.reconstruct`.

    Lengths are in the units of the output frame, which is the COLMAP model's frame (see ``scale``).

    Fields:
        depth_source: ``model`` (a trained stereo checkpoint), ``gt`` (depth files beside the images:
            synthetic scenes, RGB-D data) or ``colmap`` (COLMAP dense depth maps).
        checkpoint: run folder, checkpoint folder or ``pretrained:NAME`` (``depth_source="model"``; None =
            the shipped ``pretrained:stereo-epio``).
        task: a task folder the user trusts, loaded instead of the checkpoint's registered task name
            (``--task``); None = the registered task (a checkpoint never chooses code to import).
        partners: views paired with each reference view (stereo partners and consistency neighbours).
        mesh: ``tsdf`` (Open3D voxel-block TSDF fusion), ``poisson`` (screened Poisson) or ``none``.
        mesh_format: the mesh file, ``mesh.ply`` (Open3D), ``mesh.glb`` or ``mesh.obj`` (trimesh), all with
            vertex colours; the point cloud is always ``points.ply``.
        voxel: fusion voxel size in model units; None = the median scene depth / 150.
        metric: the model frame is metric already: the model sees the poses as they are and depth is not
            rescaled (the sparse-point scale is still reported as a check).
        scale: metres per model unit, given by the user (instead of ``scene_depth``): the model sees the poses
            times this and depth is mapped back by its inverse, without the sparse-point fine alignment.
        scene_depth: ``depth_source="model"`` without ``metric``/``scale``: the poses are scaled so the median
            over views of each view's median sparse-point depth is this many metres before inference; depth
            is mapped back and then aligned to the sparse points (fine alignment).
        align: how model depth is aligned to the sparse points after the global fine alignment (only where
            that applies: no ``metric``/``scale``), see :mod:`~equiperceiver.reconstruct.view_alignment`: per
            view ``scale``, ``affine`` (scale and shift), ``auto`` (per view the one with the lower held-out
            error) or ``global`` (one scale for all views).
        resolutions: model resolutions (multiples of the training size) each stereo pair is predicted at; its
            depth is the per-pixel median over them; ``auto``: the checkpoint's recommended ones (``(1.0,)``:
            one pass at the training size).
        refine: refine each view's model depth at the images' resolution against its partners
            (:mod:`equiperceiver.stereo.refine`); per view the model's own depth instead where the sparse
            points find the refined one clearly less accurate.
        refine_partners: with ``refine``, match each view only against the views it shares a pair of
            ``partners.pairs(refine_partners)`` with (its ``refine_partners`` best partners and the views
            that count it among theirs; faster); None: against all its partners. Its model depth, the
            fallback, is the median over all its pairs.
        refine_window: the refinement's ZNCC window (odd, >= 3; None: the default, 11).
        min_confidence: drop depths whose confidence (a refined view's: the refined depth's) is below this
            before the consistency filter (needs a model with a confidence output; 0 keeps all).
        max_image_side: images (and their intrinsics) are shrunk to this longer side; None = full size.
        depth_dir: ``gt``: folder of depth files named like the images (default ``IMAGES/../depth``).
        depth_units_per_metre: ``gt``: the unit of 16-bit depth PNGs (default: ``depth_units_per_metre``
            of ``IMAGES/../cameras.json``, else 1000, millimetres); ``.npy`` depth is in metres.
        colmap_depth_dir: ``colmap``: the ``stereo/depth_maps`` folder (default: searched near the model).
        selection_angle_deg: the triangulation angle view selection prefers (degrees).
        min_shared_points: fewest sparse points two views must share to count as co-visible.
        min_consistent: neighbours that must agree with a pixel's depth for it to be kept.
        consistency_px: reprojection tolerance (pixels) of the consistency check.
        consistency_depth: relative depth tolerance of the consistency check.
            These three default (None) by the depth source: measured depth (gt, colmap) 2 neighbours, 1 px,
            1%; refined model depth (``refine``, resolved to a pixel of the images) 1 neighbour, 1 px, 1%;
            the model's depth alone 1 neighbour, one pixel of the model's resolution, 5% (a stereo model at
            128x96 cannot be consistent to a fraction of its own pixel); see :meth:`consistency_settings`.
        poisson_depth: octree depth of Poisson reconstruction; poisson_trim: share of lowest-density
            vertices removed (0 keeps the closed surface).
        batch_size: stereo pairs per model forward pass; device: ``auto`` (CUDA when available), ``cpu`` or
            ``cuda``.
        preview_width: width of each panel of ``preview.png``.
        progress: tqdm bars per stage.
    """

    depth_source: DepthSource = "model"
    checkpoint: Path | str | None = None
    task: Path | str | None = None
    partners: int = 4
    mesh: MeshMethod = "tsdf"
    mesh_format: MeshFormat = "ply"
    voxel: float | None = None
    metric: bool = False
    scale: float | None = None
    scene_depth: float = DEFAULT_SCENE_DEPTH
    align: AlignMode = "auto"
    resolutions: tuple[float, ...] | str = "auto"
    refine: bool = True
    refine_partners: int | None = None
    refine_window: int | None = None
    min_confidence: float = DEFAULT_MIN_CONFIDENCE
    max_image_side: int | None = 640
    depth_dir: Path | None = None
    depth_units_per_metre: float | None = None
    colmap_depth_dir: Path | None = None
    selection_angle_deg: float = 10.0
    min_shared_points: int = 10
    min_consistent: int | None = None
    consistency_px: float | None = None
    consistency_depth: float | None = None
    poisson_depth: int = 9
    poisson_trim: float = 0.02
    batch_size: int = 4
    device: str = "auto"
    preview_width: int = 480
    progress: bool = True

    def consistency_settings(self, model_pixel: float = 1.0) -> tuple[int, float, float]:
        """``(min_consistent, px_tolerance, depth_tolerance)``: the given values, else the depth source's
        defaults; ``model_pixel``: image pixels per pixel of the model's resolution."""
        model = self.depth_source == "model"
        coarse = model and not self.refine  # the model's depth alone, at its own resolution
        return (
            self.min_consistent if self.min_consistent is not None else (1 if model else 2),
            self.consistency_px if self.consistency_px is not None else (model_pixel if coarse else 1.0),
            self.consistency_depth if self.consistency_depth is not None else (0.05 if coarse else 0.01),
        )

    def __post_init__(self) -> None:
        if self.depth_source not in ("model", "gt", "colmap"):
            raise ValueError(f"depth_source: expected model, gt or colmap, got {self.depth_source!r}")
        if self.mesh not in ("tsdf", "poisson", "none"):
            raise ValueError(f"mesh: expected tsdf, poisson or none, got {self.mesh!r}")
        if self.mesh_format not in ("ply", "glb", "obj"):
            raise ValueError(f"mesh_format: expected ply, glb or obj, got {self.mesh_format!r}")
        if self.metric and self.scale is not None:
            raise ValueError(
                "metric and scale exclude each other (--metric says the poses are metric, --scale gives "
                "their metres per unit)"
            )
        if self.scale is not None and not self.scale > 0:
            raise ValueError(f"scale: expected positive metres per model unit, got {self.scale}")
        if not self.scene_depth > 0:
            raise ValueError(f"scene_depth: expected a positive depth in metres, got {self.scene_depth}")
        if self.align not in ALIGN_MODES:
            raise ValueError(f"align: expected one of {', '.join(ALIGN_MODES)}, got {self.align!r}")
        if not 0 <= self.min_confidence <= 1:
            raise ValueError(f"min_confidence: expected a confidence in [0, 1], got {self.min_confidence}")
        if self.resolutions != "auto":
            check_resolutions(self.resolutions)
        if self.partners < 1:
            raise ValueError(f"partners: expected >= 1, got {self.partners}")
        if self.refine_window is not None and (self.refine_window < 3 or self.refine_window % 2 == 0):
            raise ValueError(f"refine_window: expected an odd integer >= 3, got {self.refine_window}")
        if self.refine_partners is not None and self.refine_partners < 1:
            raise ValueError(f"refine_partners: expected >= 1, got {self.refine_partners}")
        if self.voxel is not None and not self.voxel > 0:
            raise ValueError(f"voxel: expected a positive size, got {self.voxel}")
        if self.min_consistent is not None and self.min_consistent < 0:
            raise ValueError(f"min_consistent: expected >= 0, got {self.min_consistent}")
        if not 0 <= self.poisson_trim < 1:
            raise ValueError(f"poisson_trim: expected a share in [0, 1), got {self.poisson_trim}")

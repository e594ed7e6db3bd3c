"""The settings of one reconstruction (what ``equiperceiver reconstruct`` fills from its flags)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

DepthSource = Literal["model", "gt", "colmap"]
MeshMethod = Literal["tsdf", "poisson", "none"]


@dataclass(frozen=True, kw_only=True)
class ReconstructOptions:
    """Settings of :func:`equiperceiver.reconstruct.reconstruct`.

    Lengths are in the units of the output frame, which is the COLMAP model's frame (see ``scale``).

    Fields:
        depth_source: ``model`` (a trained stereo checkpoint), ``gt`` (depth files beside the images:
            synthetic scenes, RGB-D data) or ``colmap`` (COLMAP dense depth maps).
        checkpoint: run folder or checkpoint folder (``depth_source="model"``).
        partners: views paired with each reference view (stereo partners and consistency neighbours).
        mesh: ``tsdf`` (Open3D voxel-block TSDF fusion), ``poisson`` (screened Poisson) or ``none``.
        voxel: fusion voxel size in model units; None = the median scene depth / 150.
        metric: the model frame is metric already: skip the scale estimate (scale 1).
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
        poisson_depth: octree depth of Poisson reconstruction; poisson_trim: share of lowest-density
            vertices removed (0 keeps the closed surface).
        batch_size: stereo pairs per model forward pass; device: ``cpu``, ``cuda`` or ``auto``.
        preview_width: width of each panel of ``preview.png``.
        progress: tqdm bars per stage.
    """

    depth_source: DepthSource = "model"
    checkpoint: Path | None = None
    partners: int = 4
    mesh: MeshMethod = "tsdf"
    voxel: float | None = None
    metric: bool = False
    max_image_side: int | None = 640
    depth_dir: Path | None = None
    depth_units_per_metre: float | None = None
    colmap_depth_dir: Path | None = None
    selection_angle_deg: float = 10.0
    min_shared_points: int = 10
    min_consistent: int = 2
    consistency_px: float = 1.0
    consistency_depth: float = 0.01
    poisson_depth: int = 9
    poisson_trim: float = 0.02
    batch_size: int = 4
    device: str = "cpu"
    preview_width: int = 480
    progress: bool = True

    def __post_init__(self) -> None:
        if self.depth_source not in ("model", "gt", "colmap"):
            raise ValueError(f"depth_source: expected model, gt or colmap, got {self.depth_source!r}")
        if self.mesh not in ("tsdf", "poisson", "none"):
            raise ValueError(f"mesh: expected tsdf, poisson or none, got {self.mesh!r}")
        if self.depth_source == "model" and self.checkpoint is None:
            raise ValueError("depth_source='model' needs a checkpoint (--checkpoint RUN_OR_CKPT); "
                             "without one use --depth-source gt or colmap")
        if self.partners < 1:
            raise ValueError(f"partners: expected >= 1, got {self.partners}")
        if self.voxel is not None and not self.voxel > 0:
            raise ValueError(f"voxel: expected a positive size, got {self.voxel}")
        if self.min_consistent < 0:
            raise ValueError(f"min_consistent: expected >= 0, got {self.min_consistent}")
        if not 0 <= self.poisson_trim < 1:
            raise ValueError(f"poisson_trim: expected a share in [0, 1), got {self.poisson_trim}")

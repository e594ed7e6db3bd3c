"""Dense reconstruction of COLMAP-posed images: view selection, depth (a trained stereo model, ground
truth or COLMAP's dense maps), scale from the sparse points, multi-view consistency filtering, fusion
into a coloured point cloud and a mesh (Open3D), an offscreen preview, and a report.

Library form of ``equiperceiver reconstruct`` (see docs/reconstruct.md)::

    from equiperceiver.reconstruct import ReconstructOptions, reconstruct
    result = reconstruct("colmap/sparse/0", images="photos", out_dir="out",
                         options=ReconstructOptions(depth_source="model", checkpoint="runs/stereo"))
    result.report["scale"]["scale"], result.points, result.mesh

The core never imports a task: a checkpoint's task is loaded through the plugin registry.
"""

from equiperceiver.reconstruct.colmap_array import read_colmap_array, write_colmap_array
from equiperceiver.reconstruct.options import ReconstructOptions
from equiperceiver.reconstruct.pipeline import ReconstructResult, reconstruct
from equiperceiver.reconstruct.surface_accuracy import apply_sim3, surface_metrics, umeyama

__all__ = [
    "ReconstructOptions",
    "ReconstructResult",
    "apply_sim3",
    "read_colmap_array",
    "reconstruct",
    "surface_metrics",
    "umeyama",
    "write_colmap_array",
]

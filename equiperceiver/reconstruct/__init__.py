"""Dense reconstruction of COLMAP-posed images: view selection, depth (a trained stereo model, ground
truth or COLMAP's dense maps), scale from the sparse points, multi-view consistency filtering, fusion
into a coloured point cloud and a mesh (Open3D), an offscreen preview, and a report.

Library form of ``equiperceiver reconstruct`` (see docs/reconstruct.md)::

    from equiperceiver.reconstruct import ReconstructOptions, reconstruct
    result = reconstruct("colmap/sparse/0", images="photos", out_dir="out",
                         options=ReconstructOptions(depth_source="model", checkpoint="runs/stereo"))
    result.report["scale"]["scale"], result.points, result.mesh

The core never imports a task: a checkpoint's task is loaded through the plugin registry. Built on
:mod:`equiperceiver.predict` (model depth) and :mod:`equiperceiver.scenes` (inputs, partners, scale, sparse
agreement, fusion, per-view files); here only what no prediction needs: the consistency and confidence
filters, per-view alignment, meshes, the preview, surface accuracy, the pipeline and its options. Names
are imported on first use (the CLI's ``--help`` does not load torch).
"""

_WHERE = {
    "ReconstructOptions": "options",
    "ReconstructResult": "pipeline",
    "reconstruct": "pipeline",
    "apply_sim3": "surface_accuracy",
    "surface_metrics": "surface_accuracy",
    "umeyama": "surface_accuracy",
}
_SCENES = {"read_colmap_array", "write_colmap_array"}
__all__ = sorted([*_WHERE, *_SCENES])


def __getattr__(name: str):
    import importlib

    if name in _WHERE:
        return getattr(importlib.import_module(f"equiperceiver.reconstruct.{_WHERE[name]}"), name)
    if name in _SCENES:
        return getattr(importlib.import_module("equiperceiver.scenes.colmap_array"), name)
    raise AttributeError(f"module 'equiperceiver.reconstruct' has no attribute {name!r}")

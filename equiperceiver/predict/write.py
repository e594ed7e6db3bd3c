"""The ``predict`` command's files, per view, unfused and unfiltered; every file written atomically::

depth/<stem>.npy              float32 z-depth (H, W) in the poses' units (see <stem>.json), 0 = none
depth/<stem>.png              the same as 16-bit PNG in millimetres (of the metric scale the model saw)
depth/<stem>.color.png        colour-mapped depth (turbo, one scale for all views) with a colour bar
depth/<stem>.confidence.png   confidence 0-1 (refined: the refined depth's), colour bar (with confidence)
depth/<stem>.json             units, scale, PNG units, camera (K, cam_from_world), partners, file names
points/<stem>.ply             the view's depth lifted to world points with the image's colours (Open3D)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.files import write_json_atomic, write_npy_atomic
from equiperceiver.scenes.fusion import lift_views
from equiperceiver.scenes.outputs import view_file_stem, write_confidence_pngs, write_depth_pngs
from equiperceiver.scenes.ply import write_point_cloud_ply

MILLIMETRES = 1000.0


def view_files(name: str) -> dict[str, str]:
    """The files (relative to the output folder) :func:`write_views` writes for the image ``name``."""
    stem = view_file_stem(name)
    return {
        "npy": f"depth/{stem}.npy",
        "png": f"depth/{stem}.png",
        "color": f"depth/{stem}.color.png",
        "confidence": f"depth/{stem}.confidence.png",
        "json": f"depth/{stem}.json",
        "points": f"points/{stem}.ply",
    }


def output_files(out_dir: Path, names: list[str]) -> list[Path]:
    """Every file :func:`write_views` may write for views ``names`` (the confidence PNG whether or not the
    model has confidence)."""
    return [Path(out_dir) / f for name in names for f in view_files(name).values()]


def write_views(
    out_dir: Path,
    names: list[str],
    rgb: np.ndarray,
    depth: np.ndarray,
    confidence: np.ndarray | None,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    *,
    partners: list[list[int]],
    scale: dict,
    progress=None,
) -> list[dict]:
    """Write every view's files (module docstring); returns per view its ``<stem>.json`` content.

    Args:
        rgb: ``(V, H, W, 3)`` float in [0, 1]; depth, confidence: ``(V, H, W)`` (depth in the poses' units);
        intrinsics ``(V, 3, 3)``, cam_from_world ``(V, 4, 4)``: the cameras of those images.
        partners: per view, the indices of the views it was paired with.
        scale: ``metres_per_unit`` (what the model saw the poses times), ``units`` (``metres`` or
            ``model units``) and ``method``.
    """
    import open3d as o3d

    out_dir = Path(out_dir)
    png_units = MILLIMETRES * scale["metres_per_unit"]  # PNG values per depth unit
    write_depth_pngs(out_dir, names, depth, units=png_units, bar=True)
    valid = depth > 0
    if confidence is not None:
        write_confidence_pngs(out_dir, names, confidence, valid)
    records = []
    for i, name in enumerate(names):
        files = view_files(name)
        write_npy_atomic(out_dir / files["npy"], depth[i].astype(np.float32))
        points, colours, _ = lift_views(
            rgb[i : i + 1],
            depth[i : i + 1],
            valid[i : i + 1],
            intrinsics[i : i + 1],
            cam_from_world[i : i + 1],
        )
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        cloud.colors = o3d.utility.Vector3dVector(np.clip(colours, 0.0, 1.0))
        write_point_cloud_ply(out_dir / files["points"], cloud)
        record_files = {k: v for k, v in files.items() if k != "json"}
        if confidence is None:
            record_files["confidence"] = None
        record = {
            "image": name,
            "size": [int(depth.shape[1]), int(depth.shape[2])],
            "depth": "z-depth along the optical axis, 0 = none",
            "npy_units": scale["units"],
            "metres_per_unit": scale["metres_per_unit"],
            "scale_method": scale["method"],
            "png_units_per_npy_unit": png_units,
            "png": "16-bit millimetres of the metric scale the model saw (npy x png_units_per_npy_unit), "
            "0 = none",
            "valid_fraction": float(valid[i].mean()),
            "depth_range": [float(depth[i][valid[i]].min()), float(depth[i][valid[i]].max())]
            if valid[i].any()
            else None,
            "points": len(points),
            "partners": [names[j] for j in partners[i]],
            "K": intrinsics[i].tolist(),
            "cam_from_world": cam_from_world[i].tolist(),
            "files": record_files,
        }
        write_json_atomic(out_dir / files["json"], record)
        records.append(record)
        if progress is not None:
            progress.update()
    return records

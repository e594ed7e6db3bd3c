"""A reconstruction's surface files, each written atomically: the mesh (``ply`` through Open3D, checked on
disk; ``glb``/``obj`` through trimesh) and the fused points
(:func:`~equiperceiver.scenes.ply.write_point_cloud_ply`, re-exported here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.files import write_bytes_atomic
from equiperceiver.scenes.ply import ply_length_check, write_open3d_ply, write_point_cloud_ply

__all__ = ["EMPTY_MESH_PLY", "MESH_FORMATS", "write_mesh", "write_mesh_ply", "write_point_cloud_ply"]

EMPTY_MESH_PLY = (
    b"ply\nformat ascii 1.0\ncomment empty: no surface was extracted\nelement vertex 0\nproperty float x\n"
    b"property float y\nproperty float z\nelement face 0\nproperty list uchar int "
    b"vertex_indices\nend_header\n"
)


def write_mesh_ply(path: str | Path, mesh) -> Path:
    """Binary PLY with vertex colours and normals; a valid PLY with no elements when the mesh is empty
    (Open3D refuses to write those)."""
    import open3d as o3d

    if len(mesh.vertices) == 0:
        return write_bytes_atomic(path, EMPTY_MESH_PLY)
    return write_open3d_ply(
        path,
        lambda tmp: o3d.io.write_triangle_mesh(tmp, mesh, write_ascii=False),
        ply_length_check({"vertex": len(mesh.vertices), "face": len(mesh.triangles)}),
    )


MESH_FORMATS = ("ply", "glb", "obj")


def write_mesh(path: str | Path, mesh, *, file_format: str = "ply") -> Path:
    """The Open3D ``mesh`` as ``ply`` (:func:`write_mesh_ply`), or as ``glb``/``obj`` through trimesh, with
    vertex colours (``obj``: ``v x y z r g b`` lines) and normals; vertices and faces as they are (no
    merging)."""
    if file_format not in MESH_FORMATS:
        raise ValueError(f"mesh format: expected one of {', '.join(MESH_FORMATS)}, got {file_format!r}")
    if file_format == "ply":
        return write_mesh_ply(path, mesh)
    import trimesh

    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    colours = None
    if mesh.has_vertex_colors():
        rgb = (np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0) * 255).round().astype(np.uint8)
        colours = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    normals = np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None
    tri = trimesh.Trimesh(
        vertices=vertices, faces=faces, vertex_colors=colours, vertex_normals=normals, process=False
    )
    data = tri.export(file_type=file_format)
    return write_bytes_atomic(path, data if isinstance(data, bytes) else data.encode())

"""Meshes from the fused depth: TSDF fusion (Open3D's voxel-block grid) or screened Poisson.

TSDF uses ``open3d.t.geometry.VoxelBlockGrid`` (the legacy ``ScalableTSDFVolume`` returned empty meshes
with Open3D 0.20 here): each view's filtered depth is integrated with its colour, the
truncation is 4 voxels, and the zero level set is extracted where at least one view observed.
Open3D's pinhole model puts pixel centres at integer coordinates: intrinsics move by -0.5 px.
"""

from __future__ import annotations

import numpy as np

TRUNCATION_VOXELS = 4.0
BLOCK_RESOLUTION = 8


def open3d_intrinsics(intrinsics: np.ndarray) -> np.ndarray:
    """The project's ``K`` (pixel centres at +0.5) in Open3D's convention (pixel centres at integers)."""
    k = np.array(intrinsics, dtype=np.float64)
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return k


def tsdf_mesh(
    images: np.ndarray,
    depths: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    *,
    voxel: float,
    points: np.ndarray,
    progress=None,
):
    """``open3d.geometry.TriangleMesh`` (vertex colours) fused from ``depths (V, H, W)`` (0 = skip) and
    ``images (V, H, W, 3)`` in [0, 1]; ``points (N, 3)``, the fused cloud, sizes the block hash map."""
    import open3d as o3d

    core = o3d.core
    blocks = np.unique(np.floor(points / (voxel * BLOCK_RESOLUTION)).astype(np.int64), axis=0)
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(core.float32, core.float32, core.float32),
        attr_channels=((1), (1), (3)),
        voxel_size=float(voxel),
        block_resolution=BLOCK_RESOLUTION,
        block_count=int(max(1000, 8 * len(blocks))),
        device=core.Device("CPU:0"),
    )
    depth_max = float(depths.max()) * 1.01 + voxel
    for i in range(len(depths)):
        if not (depths[i] > 0).any():
            continue
        depth = o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(depths[i], dtype=np.float32)))
        colour = o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(images[i], dtype=np.float32)))
        k = core.Tensor(open3d_intrinsics(intrinsics[i]), core.float64)
        pose = core.Tensor(np.asarray(cam_from_world[i], dtype=np.float64), core.float64)
        try:
            coords = grid.compute_unique_block_coordinates(
                depth, k, pose, depth_scale=1.0, depth_max=depth_max, trunc_voxel_multiplier=TRUNCATION_VOXELS
            )
        except RuntimeError as err:  # Open3D aborts when a view's few kept depths touch no voxel block
            if "No block is touched" not in str(err):
                raise
            continue
        grid.integrate(
            coords,
            depth,
            colour,
            k,
            pose,
            depth_scale=1.0,
            depth_max=depth_max,
            trunc_voxel_multiplier=TRUNCATION_VOXELS,
        )
        if progress is not None:
            progress.update()
    mesh = grid.extract_triangle_mesh(weight_threshold=1.0).to_legacy()
    mesh.compute_vertex_normals()
    return mesh


def poisson_mesh(cloud, *, depth: int = 9, trim: float = 0.02):
    """Screened Poisson surface of an oriented, coloured point cloud; ``trim`` drops that share of the
    lowest-density vertices (surface the points do not support); ``trim=0`` keeps the closed surface."""
    import open3d as o3d

    if not cloud.has_normals():
        raise ValueError("poisson_mesh: the point cloud needs normals")
    mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    if trim > 0 and len(mesh.vertices):
        density = np.asarray(density)
        mesh.remove_vertices_by_mask(density < np.quantile(density, trim))
        mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh

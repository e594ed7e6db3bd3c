"""Fusing filtered depth maps into one coloured point cloud (Open3D), with normals facing the cameras.

Every kept pixel is lifted to the world frame with its colour; the union is voxel-downsampled
(one point per occupied voxel, positions and colours averaged). Normals come from a local plane fit
(``estimate_normals``) and are oriented like the averaged point-to-camera directions, which Open3D
uses as the reference orientation when normals are already present.
"""

from __future__ import annotations

import numpy as np

from equiperceiver.geometry.camera_arrays import backproject, invert_pose, transform_points


def lift_views(
    images: np.ndarray,
    depths: np.ndarray,
    masks: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    *,
    progress=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points ``(N, 3)``, colours ``(N, 3)`` in [0, 1] and unit point-to-camera directions ``(N, 3)``.

    Args:
        images: ``(V, H, W, 3)`` float in [0, 1]; depths, masks: ``(V, H, W)``; intrinsics ``(V, 3, 3)``;
        cam_from_world ``(V, 4, 4)``.
    """
    points, colours, to_camera = [], [], []
    for i in range(len(depths)):
        v, u = np.nonzero(masks[i])
        z = depths[i, v, u].astype(np.float64)
        pix = np.stack([u + 0.5, v + 0.5, np.ones_like(z)], axis=1)
        cam = backproject(pix, intrinsics[i].astype(np.float64), z)
        world_from_cam = invert_pose(cam_from_world[i].astype(np.float64))
        world = transform_points(cam, world_from_cam)
        direction = world_from_cam[:3, 3] - world
        points.append(world)
        colours.append(images[i, v, u].astype(np.float64))
        to_camera.append(direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12))
        if progress is not None:
            progress.update()
    return np.concatenate(points), np.concatenate(colours), np.concatenate(to_camera)


def fuse_point_cloud(points: np.ndarray, colours: np.ndarray, to_camera: np.ndarray, *, voxel: float):
    """An ``open3d.geometry.PointCloud``: voxel-downsampled, coloured, with camera-facing normals."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    cloud.colors = o3d.utility.Vector3dVector(np.clip(colours, 0.0, 1.0))
    cloud.normals = o3d.utility.Vector3dVector(to_camera)
    cloud = cloud.voxel_down_sample(voxel)
    if len(cloud.points) >= 3:
        # existing normals (the averaged view directions) orient the fitted ones
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return cloud

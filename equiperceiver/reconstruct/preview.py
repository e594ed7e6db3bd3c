"""An offscreen picture of the result, without a display: the point cloud splatted with a z-buffer
beside the mesh ray-cast with Open3D's ``RaycastingScene`` (``OffscreenRenderer`` needs an OpenGL
context that headless machines lack). Both are seen from one pinhole camera.
"""

from __future__ import annotations

import numpy as np

BACKGROUND = 235


def preview_camera(
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    size: tuple[int, int],
    *,
    width: int,
    widen: float = 1.35,
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The input camera nearest the mean camera centre, resized to ``width`` and with ``widen`` x its field of
    view.

    Args: ``intrinsics (V, 3, 3)``, ``cam_from_world (V, 4, 4)`` of images of ``size = (H, W)``.
    Returns ``K (3, 3)``, ``cam_from_world (4, 4)``, ``(h, w)``.
    """
    centres = np.stack([-p[:3, :3].T @ p[:3, 3] for p in cam_from_world])
    best = int(np.argmin(np.linalg.norm(centres - centres.mean(0), axis=1)))
    h, w = size
    s = width / w
    out_h = max(1, round(h * s))
    k = np.diag([s, out_h / h, 1.0]) @ np.asarray(intrinsics[best], dtype=np.float64)
    k[0, 0] /= widen
    k[1, 1] /= widen
    return k, np.asarray(cam_from_world[best], dtype=np.float64), (out_h, width)


def orbit_camera(cam_from_world: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    """``cam_from_world (4, 4)`` moved on a circle about ``centre (3,)``: rotated by ``degrees`` about the
    camera's own x axis through ``centre`` (positive: the camera rises and looks down more, in OpenCV axes).
    Seen from an input camera, depth errors hide (every point lies on its pixel's ray); from the side they
    show."""
    from scipy.spatial.transform import Rotation

    rot_cw = np.asarray(cam_from_world[:3, :3], dtype=np.float64)
    cam_centre = -rot_cw.T @ cam_from_world[:3, 3]
    turn = Rotation.from_rotvec(np.deg2rad(degrees) * rot_cw[0]).as_matrix()  # world axis = camera x
    new_centre = centre + turn @ (cam_centre - centre)
    new_rot = rot_cw @ turn.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = new_rot, -new_rot @ new_centre
    return out


def render_points(
    points: np.ndarray,
    colours: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    size: tuple[int, int],
    *,
    voxel: float,
) -> np.ndarray:
    """``(H, W, 3)`` uint8: each point a square splat about one voxel wide, nearest point wins."""
    h, w = size
    image = np.full((h, w, 3), BACKGROUND, np.uint8)
    cam = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    front = cam[:, 2] > 1e-6
    cam, colours = cam[front], colours[front]
    if not len(cam):
        return image
    z = cam[:, 2]
    proj = cam @ intrinsics.T
    u, v = proj[:, 0] / z, proj[:, 1] / z
    side = np.clip(np.ceil(intrinsics[0, 0] * voxel / z), 1, 6).astype(np.int64)
    zbuf = np.full(h * w, np.inf)
    targets = []
    for dy in range(int(side.max())):
        for dx in range(int(side.max())):
            sel = side > max(dx, dy)
            px = np.floor(u[sel] - side[sel] / 2 + dx + 0.5).astype(np.int64)
            py = np.floor(v[sel] - side[sel] / 2 + dy + 0.5).astype(np.int64)
            inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
            idx = np.flatnonzero(sel)[inside]
            flat = py[inside] * w + px[inside]
            np.minimum.at(zbuf, flat, z[idx])
            targets.append((flat, idx))
    out = image.reshape(-1, 3)
    rgb = (np.clip(colours, 0, 1) * 255).round().astype(np.uint8)
    for flat, idx in targets:
        win = z[idx] <= zbuf[flat]
        out[flat[win]] = rgb[idx[win]]
    return image


def render_mesh(
    vertices: np.ndarray,
    triangles: np.ndarray,
    vertex_colours: np.ndarray | None,
    intrinsics: np.ndarray,
    cam_from_world: np.ndarray,
    size: tuple[int, int],
) -> np.ndarray:
    """``(H, W, 3)`` uint8: ray-cast mesh, vertex colours (grey if none) times ``0.35 + 0.65 |n . ray|``."""
    import open3d as o3d

    h, w = size
    image = np.full((h, w, 3), BACKGROUND, np.uint8)
    if len(triangles) == 0:
        return image
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(triangles, np.uint32))
    )
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u.ravel() + 0.5, v.ravel() + 0.5, np.ones(h * w)], axis=1)
    world_from_cam = np.linalg.inv(cam_from_world)
    dirs = pix @ np.linalg.inv(intrinsics).T @ world_from_cam[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = np.broadcast_to(world_from_cam[:3, 3], dirs.shape)
    hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([origin, dirs], axis=1).astype(np.float32)))
    ids = hit["primitive_ids"].numpy().astype(np.int64)
    ok = ids != o3d.t.geometry.RaycastingScene.INVALID_ID
    if not ok.any():
        return image
    tri = triangles[ids[ok]]
    if vertex_colours is not None and len(vertex_colours):
        bary = hit["primitive_uvs"].numpy()[ok].astype(np.float64)  # P = (1-a-b) V0 + a V1 + b V2
        a, b = bary[:, :1], bary[:, 1:2]
        colour = (
            (1 - a - b) * vertex_colours[tri[:, 0]]
            + a * vertex_colours[tri[:, 1]]
            + b * vertex_colours[tri[:, 2]]
        )
    else:
        colour = np.full((len(tri), 3), 0.8)
    normals = hit["primitive_normals"].numpy()[ok].astype(np.float64)
    shade = 0.35 + 0.65 * np.abs(
        (normals * dirs[ok]).sum(1) / np.maximum(np.linalg.norm(normals, axis=1), 1e-12)
    )
    out = image.reshape(-1, 3)
    out[np.flatnonzero(ok)] = (np.clip(colour * shade[:, None], 0, 1) * 255).round().astype(np.uint8)
    return image


def side_by_side(panels: list[np.ndarray], *, gap: int = 4) -> np.ndarray:
    h = max(p.shape[0] for p in panels)
    total = sum(p.shape[1] for p in panels) + gap * (len(panels) - 1)
    out = np.full((h, total, 3), 255, np.uint8)
    x = 0
    for p in panels:
        out[: p.shape[0], x : x + p.shape[1]] = p
        x += p.shape[1] + gap
    return out

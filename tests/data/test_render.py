"""Ray-cast rendering: depth lands on the mesh, rays use pixel centres, normals and masks are right."""

from __future__ import annotations

import numpy as np
import torch

from equiperceiver.data.synthetic.camera_sampling import look_at
from equiperceiver.geometry import pixel_rays


def _camera(scene):
    eye = scene.room_min + np.array([0.35, 0.45, 0.5]) * (scene.room_max - scene.room_min)
    target = scene.room_min + np.array([0.7, 0.55, 0.3]) * (scene.room_max - scene.room_min)
    return look_at(eye, target, roll_deg=5.0)


def test_depth_unprojected_with_intrinsics_and_pose_lands_on_the_mesh(renderer, scene):
    # Anisotropic focal lengths and an off-centre principal point, odd image size.
    k = np.array([[52.0, 0.0, 30.3], [0.0, 47.0, 21.7], [0.0, 0.0, 1.0]])
    cam_from_world = _camera(scene)
    h, w = 41, 57
    out = renderer.render(intrinsics=k, cam_from_world=cam_from_world, height=h, width=w)
    assert out.mask.all(), "a closed room: every ray must hit"
    # Unproject with the project's own geometry (pixel centres at +0.5), in float64.
    rays, centres = pixel_rays(
        torch.from_numpy(k)[None, None], torch.from_numpy(cam_from_world)[None, None], h, w
    )
    rays, centre = rays[0, 0].numpy(), centres[0, 0].numpy()
    optical_axis = np.linalg.inv(cam_from_world)[:3, 2]
    points = centre + rays * (out.depth[..., None] / (rays @ optical_axis)[..., None])
    distance = renderer.distance_to_surface(points.reshape(-1, 3))
    assert distance.max() < 2e-4, f"unprojected depth is {distance.max():.2e} m off the mesh"
    # A half-pixel shift of the rays moves the unprojected points off the surface where depth varies.
    shifted = (
        points.reshape(-1, 3)
        + 0.5 / k[0, 0] * out.depth.reshape(-1, 1) * np.linalg.inv(cam_from_world)[:3, 0]
    )
    assert renderer.distance_to_surface(shifted).max() > 10 * distance.max()


def test_rays_agree_with_open3d_pinhole_rays(renderer, scene):
    import open3d as o3d

    k = np.array([[40.0, 0.0, 16.0], [0.0, 40.0, 12.0], [0.0, 0.0, 1.0]])
    cam_from_world = _camera(scene)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(k), o3d.core.Tensor(cam_from_world), 32, 24
    ).numpy()
    ours = renderer._camera_rays(k, 24, 32) @ np.linalg.inv(cam_from_world)[:3, :3].T
    np.testing.assert_allclose(ours.reshape(24, 32, 3), rays[..., 3:], atol=1e-6)
    out = renderer.render(intrinsics=k, cam_from_world=cam_from_world, height=24, width=32, shade=False)
    t_hit = renderer._raycaster.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
    np.testing.assert_allclose(out.depth, t_hit, rtol=1e-5)


def test_normals_are_unit_face_the_camera_and_match_the_room_walls(renderer, scene):
    k = np.array([[30.0, 0.0, 24.0], [0.0, 30.0, 18.0], [0.0, 0.0, 1.0]])
    cam_from_world = _camera(scene)
    out = renderer.render(intrinsics=k, cam_from_world=cam_from_world, height=36, width=48)
    n = out.normals[out.mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    pix = np.stack(np.meshgrid(np.arange(48) + 0.5, np.arange(36) + 0.5), -1).reshape(-1, 2)
    dirs = np.concatenate([pix, np.ones((len(pix), 1))], 1) @ np.linalg.inv(k).T
    assert ((out.normals.reshape(-1, 3) * dirs).sum(-1) < 0).all(), "normals must face the camera"
    inward = {0: (0, 0, 1), 1: (0, 0, -1), 2: (1, 0, 0), 3: (-1, 0, 0), 4: (0, 1, 0), 5: (0, -1, 0)}
    world_normals = out.normals.reshape(-1, 3) @ cam_from_world[:3, :3]  # R^T n, row vectors
    parts = out.part_ids.reshape(-1)
    seen = 0
    for part, normal in inward.items():
        sel = parts == part
        if sel.any():
            np.testing.assert_allclose(world_normals[sel], np.broadcast_to(normal, (sel.sum(), 3)), atol=1e-5)
            seen += 1
    assert seen >= 2


def test_shading_textures_and_misses(renderer, scene):
    k = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])
    out = renderer.render(intrinsics=k, cam_from_world=_camera(scene), height=48, width=64)
    assert out.rgb.dtype == np.float32 and out.rgb.shape == (48, 64, 3)
    assert 0.0 <= out.rgb.min() and out.rgb.max() <= 1.0
    # textured: strong local contrast, not a flat colour
    grey = out.rgb.mean(-1)
    assert np.abs(np.diff(grey, axis=1)).mean() > 0.02
    # a camera outside the room looking away sees nothing: mask False, depth 0, normals 0
    away = look_at(scene.room_max + 5.0, scene.room_max + 10.0)
    miss = renderer.render(intrinsics=k, cam_from_world=away, height=8, width=8)
    assert (
        not miss.mask.any()
        and (miss.depth == 0).all()
        and (miss.normals == 0).all()
        and (miss.part_ids == -1).all()
    )

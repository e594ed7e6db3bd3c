"""Handheld-photo variety: intrinsics from FOV and sensor aspect, depth on the mesh, sets within the new
ranges, outdoor yards with sky, photo textures, and the stereo task's defaults."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import camera_centre, rotation_angle_deg

from equiperceiver.data.synthetic.camera_sampling import (
    photo_intrinsics,
    pitch_deg,
    sample_camera_set,
    sample_intrinsics,
)
from equiperceiver.data.synthetic.generate import PHOTO_CAMERAS, PHOTO_ROOM, photo_synth_config, render_set
from equiperceiver.data.synthetic.render import Renderer
from equiperceiver.data.synthetic.scene import make_scene
from equiperceiver.data.synthetic.texture import PHOTO_PATTERNS, TextureConfig, evaluate, random_texture
from equiperceiver.geometry import pixel_rays


def test_photo_intrinsics_fov_and_anisotropic_pixels_of_a_resized_photo():
    # a 1920x1080 photo (16:9, 70 deg horizontal FOV) resized to 96x128
    k = photo_intrinsics(height=96, width=128, fov_deg=70.0, sensor_aspect=16 / 9)
    assert 2 * np.degrees(np.arctan(64 / k[0, 0])) == pytest.approx(70.0)
    assert k[0, 0] / k[1, 1] == pytest.approx((128 / 96) / (16 / 9))
    f_photo = 960 / np.tan(np.radians(35))
    assert k[1, 1] == pytest.approx(f_photo * 96 / 1080)  # what resizing the photo's K gives
    portrait = photo_intrinsics(
        height=96, width=128, fov_deg=70.0, sensor_aspect=3 / 4, principal_offset=(0.03, -0.03)
    )
    assert 2 * np.degrees(np.arctan(48 / portrait[1, 1])) == pytest.approx(70.0)  # long side vertical
    assert portrait[0, 0] / portrait[1, 1] == pytest.approx((128 / 96) / 0.75)
    assert (portrait[0, 2], portrait[1, 2]) == pytest.approx((128 * 0.53, 96 * 0.47))


def test_sampled_intrinsics_cover_the_configured_ranges():
    rng = np.random.default_rng(0)
    fovs, aspects = [], set()
    for _ in range(300):
        k, fov, aspect = sample_intrinsics(height=96, width=128, config=PHOTO_CAMERAS, rng=rng)
        fovs.append(fov)
        aspects.add(round(aspect, 4))
        assert k[0, 0] / k[1, 1] == pytest.approx((128 / 96) / aspect)
        assert abs(k[0, 2] - 64) <= 0.03 * 128 + 1e-9 and abs(k[1, 2] - 48) <= 0.03 * 96 + 1e-9
    assert 50 <= min(fovs) < 55 and 85 < max(fovs) <= 90
    assert {round(a, 4) for a in (4 / 3, 3 / 2, 16 / 9)} <= aspects and any(a < 1 for a in aspects)


@pytest.fixture(scope="module")
def photo_renderers():
    return [Renderer(make_scene(PHOTO_ROOM, seed=s)) for s in range(6)]


def test_rendered_depth_with_sampled_intrinsics_unprojects_onto_the_mesh(photo_renderers):
    h, w = 30, 40
    for seed, renderer in enumerate(photo_renderers[:3]):
        cameras = sample_camera_set(
            renderer,
            intrinsics=np.eye(3),
            height=h,
            width=w,
            config=PHOTO_CAMERAS,
            rng=np.random.default_rng(seed),
        )
        k, pose = cameras.intrinsics[0], cameras.cam_from_world[0]
        assert k[0, 0] != pytest.approx(k[1, 1]) or cameras.sensor_aspect == pytest.approx(w / h)
        out = renderer.render(intrinsics=k, cam_from_world=pose, height=h, width=w)
        rays, centres = pixel_rays(torch.from_numpy(k)[None, None], torch.from_numpy(pose)[None, None], h, w)
        rays, centre = rays[0, 0].numpy(), centres[0, 0].numpy()
        axis = np.linalg.inv(pose)[:3, 2]
        points = centre + rays * (out.depth[..., None] / (rays @ axis)[..., None])
        distance = renderer.distance_to_surface(points[out.mask])
        assert out.mask.mean() > 0.5 and distance.max() < 2e-4 * max(1.0, out.depth.max())


def test_sampled_pairs_meet_the_handheld_ranges(photo_renderers):
    h, w = 24, 32
    for seed, renderer in enumerate(photo_renderers):
        cameras = sample_camera_set(
            renderer,
            intrinsics=np.eye(3),
            height=h,
            width=w,
            config=PHOTO_CAMERAS,
            rng=np.random.default_rng(seed),
        )
        poses = cameras.cam_from_world
        np.testing.assert_array_equal(cameras.intrinsics[0], cameras.intrinsics[1])  # one camera per set
        centres = np.stack([camera_centre(p) for p in poses])
        assert 0.1 <= np.linalg.norm(centres[1] - centres[0]) <= 0.6
        assert rotation_angle_deg(poses[1][:3, :3] @ poses[0][:3, :3].T) <= 30.0
        assert all(-40 <= pitch_deg(p) <= 20 for p in poses)
        assert (0.6 <= centres[:, 2]).all() and (centres[:, 2] <= 2.0).all()
        assert (renderer.distance_to_surface(centres) >= PHOTO_CAMERAS.min_clearance - 1e-4).all()
        assert cameras.overlap[1] >= 0.5
        assert (
            (0.7 <= cameras.exposure) & (cameras.exposure <= 1.3)
        ).all() and 0 <= cameras.vignetting <= 0.3
        renders = render_set(renderer, cameras, height=h, width=w)
        assert all(0 <= r.rgb.min() and r.rgb.max() <= 1 for r in renders)


def test_outdoor_scenes_have_no_ceiling_and_a_sky_with_invalid_depth():
    from dataclasses import replace

    scene = make_scene(replace(PHOTO_ROOM, outdoor_fraction=1.0), seed=1)
    assert scene.outdoor and scene.sky is not None and not (scene.face_part == 1).any()
    renderer = Renderer(scene)
    from equiperceiver.data.synthetic.camera_sampling import look_at

    eye = np.array([0.5 * scene.room_max[0], 0.5 * scene.room_max[1], 1.5])
    pose = look_at(eye, eye + np.array([1.0, 0.3, 0.8]))  # looking up into the sky
    k = photo_intrinsics(height=24, width=32, fov_deg=70, sensor_aspect=4 / 3)
    out = renderer.render(intrinsics=k, cam_from_world=pose, height=24, width=32)
    sky = ~out.mask
    assert sky.any() and (out.depth[sky] == 0).all()
    assert out.rgb[sky].mean() > 0.4, "the sky is bright"


@pytest.mark.parametrize("pattern", PHOTO_PATTERNS)
def test_photo_textures_are_deterministic_in_range_and_plain_walls_are_weak(pattern):
    texture = random_texture(
        np.random.default_rng(2), pattern=pattern, config=TextureConfig(gradient_range=(0.1, 0.2))
    )
    rng = np.random.default_rng(0)
    points = np.stack([np.zeros(400), rng.uniform(0, 2, 400), rng.uniform(0, 2, 400)], 1)  # on a wall x = 0
    normals = np.broadcast_to([1.0, 0.0, 0.0], points.shape)
    albedo = evaluate(texture, points, normals)
    assert albedo.shape == (400, 3) and albedo.min() >= 0 and albedo.max() <= 1
    np.testing.assert_array_equal(albedo, evaluate(texture, points, normals))
    spread = albedo.std(axis=0).max()
    if pattern == "plain":
        assert spread < 0.1
    elif pattern != "gradient":
        assert spread > 0.03


def test_the_stereo_task_uses_the_photo_variety_and_augments_only_in_training():
    from equiperceiver.containers import Views
    from tasks.stereo_depth.config import StereoDepthConfig
    from tasks.stereo_depth.task import augment_training_views

    cfg = StereoDepthConfig()
    assert cfg.data.photo_like and cfg.augment.enabled
    assert photo_synth_config(height=96, width=128).cameras.hfov_range_deg == (50.0, 90.0)
    images = torch.rand(2, 2, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    views = Views(
        images=images,
        intrinsics=torch.eye(3).expand(2, 2, 3, 3),
        cam_from_world=torch.eye(4).expand(2, 2, 4, 4),
    )
    a = augment_training_views(views, cfg, 7, torch.tensor([0, 1]))
    b = augment_training_views(views, cfg, 7, torch.tensor([0, 1]))
    torch.testing.assert_close(a.images, b.images)
    assert not torch.equal(a.images, images) and torch.equal(views.images, images)

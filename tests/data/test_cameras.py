"""Camera sets: baseline, rotation, overlap and clearance as configured; deterministic; look_at
conventions."""

from __future__ import annotations

import numpy as np
import pytest
from data_helpers import camera_centre, rotation_angle_deg

from equiperceiver.data.synthetic.camera_sampling import (
    CameraSamplingConfig,
    SamplingError,
    covisibility,
    look_at,
    pinhole_intrinsics,
    sample_camera_set,
)


def test_look_at_puts_the_target_on_the_optical_axis_with_opencv_axes():
    eye, target = np.array([1.0, 2.0, 1.5]), np.array([4.0, 3.0, 1.0])
    cam_from_world = look_at(eye, target)
    r = cam_from_world[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) > 0
    p = r @ target + cam_from_world[:3, 3]
    np.testing.assert_allclose(p[:2], 0, atol=1e-12)
    assert p[2] > 0
    # image down (+y) points towards world -z (gravity) for an unrolled camera
    down_world = r.T @ np.array([0, 1, 0])
    assert down_world[2] < -0.9
    np.testing.assert_allclose(camera_centre(cam_from_world), eye, atol=1e-12)
    rolled = look_at(eye, target, roll_deg=30.0)
    assert rotation_angle_deg(rolled[:3, :3] @ r.T) == pytest.approx(30.0, abs=1e-6)


def test_pinhole_intrinsics_field_of_view():
    k = pinhole_intrinsics(height=240, width=320, hfov_deg=90)
    assert k[0, 0] == pytest.approx(160.0) and k[1, 1] == pytest.approx(160.0)
    assert (k[0, 2], k[1, 2]) == (160.0, 120.0)
    with pytest.raises(ValueError):
        pinhole_intrinsics(height=2, width=2, hfov_deg=180)


def _overlap_full_res(renderer, k, a, b, h, w):
    """Independent full-resolution share of a's pixels seen (unoccluded) in b."""
    ra = renderer.render(intrinsics=k, cam_from_world=a, height=h, width=w, shade=False)
    rb = renderer.render(intrinsics=k, cam_from_world=b, height=h, width=w, shade=False)
    v, u = np.nonzero(ra.mask)
    pts = np.stack([u + 0.5, v + 0.5, np.ones_like(u)], 1) @ np.linalg.inv(k).T * ra.depth[v, u, None]
    world = (pts - a[:3, 3]) @ a[:3, :3]
    in_b = world @ b[:3, :3].T + b[:3, 3]
    proj = in_b @ k.T
    ub, vb = proj[:, 0] / proj[:, 2], proj[:, 1] / proj[:, 2]
    ok = (in_b[:, 2] > 0) & (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
    zb = rb.depth[vb[ok].astype(int), ub[ok].astype(int)]
    return float((np.abs(zb - in_b[ok, 2]) < 0.03 * in_b[ok, 2]).sum() / (h * w))


def test_sampled_sets_meet_baseline_rotation_overlap_and_clearance(renderer, scene):
    config = CameraSamplingConfig(baseline_range=(0.25, 0.5), rotation_range_deg=(5.0, 25.0), min_overlap=0.5)
    h, w = 48, 64
    k = pinhole_intrinsics(height=h, width=w, hfov_deg=60)
    for seed in range(4):
        cameras = sample_camera_set(
            renderer,
            intrinsics=k,
            height=h,
            width=w,
            num_extra=2,
            config=config,
            rng=np.random.default_rng(seed),
        )
        poses = cameras.cam_from_world
        assert poses.shape == (4, 4, 4) and cameras.intrinsics.shape == (4, 3, 3)
        centres = np.stack([camera_centre(p) for p in poses])
        assert 0.25 <= np.linalg.norm(centres[1] - centres[0]) <= 0.5
        assert 5.0 <= rotation_angle_deg(poses[1][:3, :3] @ poses[0][:3, :3].T) <= 25.0
        for v in (2, 3):
            assert 0.4 <= np.linalg.norm(centres[v] - centres[0]) <= 1.5
        assert (renderer.distance_to_surface(centres) >= config.min_clearance - 1e-4).all()
        assert ((centres > scene.room_min) & (centres < scene.room_max)).all()
        # overlap claimed by the sampler holds at full resolution (low-res estimate, 10 % slack)
        assert cameras.overlap[1] >= 0.5
        assert _overlap_full_res(renderer, k, poses[0], poses[1], h, w) >= 0.45
        # every view sees the common target
        for p in poses:
            z = (p[:3, :3] @ cameras.target + p[:3, 3])[2]
            u, v, _ = k @ (p[:3, :3] @ cameras.target + p[:3, 3]) / z
            assert z > 0 and 0 <= u < w and 0 <= v < h


def test_sampling_is_deterministic_given_the_generator(renderer):
    k = pinhole_intrinsics(height=24, width=32, hfov_deg=60)
    draw = lambda seed: (  # noqa: E731
        sample_camera_set(
            renderer,
            intrinsics=k,
            height=24,
            width=32,
            num_extra=1,
            rng=np.random.default_rng(seed),
        ).cam_from_world
    )
    np.testing.assert_array_equal(draw(5), draw(5))
    assert not np.allclose(draw(5), draw(6))


def test_covisibility_of_a_view_with_itself_is_its_coverage(renderer, small_set):
    k = small_set.intrinsics[0]
    a = small_set.cam_from_world[0]
    assert (
        covisibility(renderer, intrinsics=k, cam_from_world_a=a, cam_from_world_b=a, height=48, width=64)
        == 1.0
    )
    turned = a.copy()
    turned[:3, :3] = np.diag([-1.0, 1.0, -1.0]) @ a[:3, :3]  # looking backwards
    turned[:3, 3] = np.diag([-1.0, 1.0, -1.0]) @ a[:3, 3]
    assert (
        covisibility(renderer, intrinsics=k, cam_from_world_a=a, cam_from_world_b=turned, height=48, width=64)
        < 0.05
    )


def test_impossible_constraints_raise_sampling_error_with_reasons(renderer):
    k = pinhole_intrinsics(height=24, width=32, hfov_deg=60)
    config = CameraSamplingConfig(baseline_range=(0.3, 0.4), rotation_range_deg=(80.0, 90.0), max_tries=30)
    with pytest.raises(SamplingError, match="relative rotation out of range"):
        sample_camera_set(
            renderer, intrinsics=k, height=24, width=32, config=config, rng=np.random.default_rng(0)
        )
    with pytest.raises(ValueError, match="baseline_range"):
        CameraSamplingConfig(baseline_range=(1.0, 0.5))

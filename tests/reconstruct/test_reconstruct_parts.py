"""The reconstruction's parts on small exact inputs: COLMAP arrays, scale, view selection, consistency,
alignment, metrics."""

from __future__ import annotations

import numpy as np
import pytest

from equiperceiver.data.errors import DataError
from equiperceiver.data.synthetic.camera_sampling import look_at
from equiperceiver.reconstruct import (
    read_colmap_array,
    surface_metrics,
    umeyama,
    write_colmap_array,
)
from equiperceiver.reconstruct.consistency import agreeing_neighbours, consistency_masks
from equiperceiver.scenes.scale import estimate_scale
from equiperceiver.scenes.selection import select_partners

H, W = 24, 32
K = np.array([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]])


# --- COLMAP dense arrays ------------------------------------------------------------------------
def test_colmap_array_layout_and_round_trip(tmp_path):
    depth = np.arange(H * W, dtype=np.float32).reshape(H, W) / 7
    # written by hand as COLMAP does: header, then values with x fastest (row-major within the channel)
    (tmp_path / "a.geometric.bin").write_bytes(f"{W}&{H}&1&".encode() + depth.astype("<f4").tobytes())
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "a.geometric.bin"), depth)
    normals = np.random.default_rng(0).normal(size=(H, W, 3)).astype(np.float32)
    write_colmap_array(tmp_path / "n.bin", normals)
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "n.bin"), normals)
    # channel-planar on disk: the first H*W values are channel 0
    raw = (tmp_path / "n.bin").read_bytes()
    first = np.frombuffer(raw[raw.index(b"3&") + 2 :], "<f4", count=H * W).reshape(H, W)
    np.testing.assert_array_equal(first, normals[..., 0])


def test_colmap_array_bad_files(tmp_path):
    (tmp_path / "bad.bin").write_bytes(b"not an array at all")
    with pytest.raises(DataError, match="bad.bin: not a COLMAP dense array"):
        read_colmap_array(tmp_path / "bad.bin")
    (tmp_path / "short.bin").write_bytes(b"4&3&1&" + np.zeros(5, "<f4").tobytes())
    with pytest.raises(DataError, match="needs 48 bytes of data, found 20"):
        read_colmap_array(tmp_path / "short.bin")
    with pytest.raises(DataError, match="missing.bin: COLMAP dense array not found"):
        read_colmap_array(tmp_path / "missing.bin")


# --- a small exact scene: a fronto-parallel wall seen by 4 cameras ------------------------------
def _wall_views(num: int = 4, distance: float = 3.0):
    poses, depths = [], []
    for i in range(num):
        eye = np.array([0.3 * i, 0.0, 0.0])
        pose = look_at(eye, eye + [0, 0, 1.0], up=(0, -1.0, 0))
        poses.append(pose)
        depths.append(np.full((H, W), distance, np.float32))  # wall z = distance, cameras look along +z
    return np.stack(poses), np.stack(depths)


def _observations(poses, points):
    out = []
    for pose in poses:
        cam = points @ pose[:3, :3].T + pose[:3, 3]
        uv = cam @ K.T
        xy = uv[:, :2] / uv[:, 2:]
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < W) & (xy[:, 1] >= 0) & (xy[:, 1] < H) & (cam[:, 2] > 0)
        out.append((np.flatnonzero(inside), xy[inside]))
    return out


def test_scale_is_the_median_depth_ratio_and_ignores_outliers():
    poses, depths = _wall_views()
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-0.5, 1.4, 200), rng.uniform(-0.8, 0.8, 200), np.full(200, 3.0)]
    model_units = 0.25  # the "COLMAP" frame is the metric one shrunk 4x
    obs = _observations(poses, points)
    est = estimate_scale(depths, poses, points, obs)
    assert est.scale == pytest.approx(1.0) and est.log_mad == pytest.approx(0.0, abs=1e-9)
    scaled_poses = poses.copy()
    scaled_poses[:, :3, 3] *= model_units
    bad = depths.copy()
    bad[0, :, : W // 4] = 50.0  # a quarter of view 0 is wildly wrong
    est = estimate_scale(bad, scaled_poses, points * model_units, obs)
    assert est.scale == pytest.approx(model_units, rel=1e-6)
    assert all(c >= 5 for c in est.counts)
    with pytest.raises(ValueError, match="cannot estimate the scale"):
        estimate_scale(np.zeros_like(depths), poses, points, obs)


def test_view_selection_prefers_covisible_views_and_falls_back_to_pose():
    poses, _ = _wall_views(num=4)
    centres = np.stack([-p[:3, :3].T @ p[:3, 3] for p in poses])
    axes = np.stack([p[2, :3] for p in poses])
    rng = np.random.default_rng(1)
    points = np.c_[rng.uniform(-0.5, 1.4, 300), rng.uniform(-0.8, 0.8, 300), np.full(300, 3.0)]
    obs = [o[0] for o in _observations(poses, points)]
    obs[3] = obs[3][:5]  # view 3 shares too few points with anyone: pose distance picks its partners
    chosen = select_partners(centres, axes, obs, points, num=2, theta0_deg=10.0, min_shared=10)
    # at 3 m, baselines of 0.3 / 0.6 m are ~5.7 / 11.4 deg:
    # view 0 prefers view 2 (nearest to 10 deg) over view 1
    assert chosen.partners[0] == [2, 1] and chosen.method[0] == ["covisibility", "covisibility"]
    assert chosen.method[3] == ["pose", "pose"] and chosen.partners[3] == [2, 1]
    assert (0, 2) in chosen.pairs() and all(i < j for i, j in chosen.pairs())
    # each view's best partner only: every view is in a pair with its first partner, and nothing else
    best = chosen.pairs(1)
    assert set(best) == {(min(i, row[0]), max(i, row[0])) for i, row in enumerate(chosen.partners)}
    assert set(best) < set(chosen.pairs()) and chosen.pairs(2) == chosen.pairs()
    # no sparse points at all: everything by pose distance
    none = select_partners(centres, axes, [np.zeros(0, np.int64)] * 4, points, num=3)
    assert all(m == ["pose"] * 3 for m in none.method) and none.partners[0] == [1, 2, 3]


def test_consistency_keeps_agreeing_depths_and_rejects_a_wrong_view():
    poses, depths = _wall_views(num=3)
    ks = np.repeat(K[None], 3, axis=0)
    count = agreeing_neighbours(depths, ks, poses, 0, [1, 2])
    # the wall is 3 m away, f = 30 px: views 1 and 2 see view 0's pixels shifted 3 and 6 px left, so
    # columns < 3 leave both, columns 3-5 stay in view 1 only (bilinear taps need the next row/column too)
    assert (count[1:-1, 7:-1] == 2).all() and (count[:, :2] == 0).all() and (count[1:-1, 4:5] == 1).all()
    masks = consistency_masks(depths, ks, poses, [[1, 2], [0, 2], [0, 1]], min_consistent=1)
    assert masks[1].mean() > 0.9
    wrong = depths.copy()
    wrong[1] *= 1.05  # negative control: a view 5% off disagrees beyond the 1% tolerance
    count_wrong = agreeing_neighbours(wrong, ks, poses, 1, [0, 2])
    assert count_wrong.max() == 0
    masks = consistency_masks(wrong, ks, poses, [[1, 2], [0, 2], [0, 1]], min_consistent=1)
    assert not masks[1].any() and masks[0].any()


def test_umeyama_recovers_a_similarity_and_metrics_of_exact_points():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    target = 2.5 * source @ rotation.T + [1.0, -2.0, 0.5]
    s, r, t = umeyama(source, target)
    assert s == pytest.approx(2.5) and np.allclose(r, rotation) and np.allclose(t, [1.0, -2.0, 0.5])
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30)), -1).reshape(-1, 2)
    samples = np.c_[grid, np.zeros(len(grid))]
    exact = surface_metrics(samples, vertices, triangles, samples, threshold=0.01)
    assert exact["chamfer"] < 1e-6 and exact["fscore"] == 1.0
    lifted = surface_metrics(samples + [0, 0, 0.05], vertices, triangles, samples, threshold=0.01)
    assert lifted["accuracy_mean"] == pytest.approx(0.05, abs=1e-6) and lifted["fscore"] == 0.0


def test_orbit_camera_circles_the_centre_and_shows_depth_errors():
    from equiperceiver.reconstruct.preview import orbit_camera, render_points

    centre = np.array([0.3, -0.2, 4.0])
    cam_from_world = look_at(np.array([0.0, 0.0, 0.0]), centre, up=(0, -1.0, 0))
    side = orbit_camera(cam_from_world, centre, 35.0)
    rot = side[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    old_c = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    new_c = -rot.T @ side[:3, 3]
    # same distance to the centre, which stays on the optical axis; 35 degrees between the two viewpoints
    assert np.linalg.norm(new_c - centre) == pytest.approx(np.linalg.norm(old_c - centre))
    np.testing.assert_allclose((side[:3, :3] @ centre + side[:3, 3])[:2], 0.0, atol=1e-9)
    cos = np.dot(new_c - centre, old_c - centre) / np.linalg.norm(old_c - centre) ** 2
    assert np.degrees(np.arccos(cos)) == pytest.approx(35.0)
    np.testing.assert_allclose(orbit_camera(cam_from_world, centre, 0.0), cam_from_world, atol=1e-12)
    # a wrong depth along one pixel's ray looks the same from the input camera, not from the orbit
    k = np.array([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]])
    ray = centre - old_c
    right, wrong = old_c + ray, old_c + 1.5 * ray
    colour = np.ones((1, 3))
    for pose, same in ((cam_from_world, True), (side, False)):
        a = render_points(right[None], colour, k, pose, (60, 80), voxel=0.01)
        b = render_points(wrong[None], colour, k, pose, (60, 80), voxel=0.01)
        assert np.array_equal(a != a[0, 0], b != b[0, 0]) == same

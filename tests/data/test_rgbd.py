"""ScanNet and TUM RGB-D loaders on fixtures the tests write; every kind of bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import write_matrix, write_scannet_scene
from PIL import Image
from scipy.spatial.transform import Rotation

from equiperceiver.data import DataError, SkippedFramesWarning, load_scannet, load_tum
from equiperceiver.geometry import pixel_rays


# --- ScanNet ------------------------------------------------------------------------------------
@pytest.fixture
def scannet(tmp_path, renderer, small_set):
    k = write_scannet_scene(tmp_path / "scene0000_00", renderer, small_set.cam_from_world)
    return tmp_path / "scene0000_00", k, small_set.cam_from_world


def test_scannet_frames_load_at_depth_resolution_with_consistent_geometry(scannet, renderer):
    root, k_expected, poses = scannet
    seq = load_scannet(root)
    assert seq.layout == "scannet" and seq.names == ["0", "1", "2", "3"] and seq.skipped == []
    assert seq.image_size == (48, 64) and seq.color_size == (96, 128)
    np.testing.assert_allclose(seq.intrinsics, k_expected, atol=1e-6)
    np.testing.assert_allclose(seq.cam_from_world, poses, atol=1e-6)
    views = seq.load_views([0, 2])
    assert views.images.shape == (2, 3, 48, 64) and views.names == ["0", "2"]
    assert views.mask.all()
    # depth (mm PNG) unprojected with the loaded intrinsics and pose lies on the rendered mesh
    # (float64 geometry from the loader: float32 poses cast up fail check_rotation's 1e-8 tolerance)
    k64 = torch.from_numpy(np.repeat(seq.intrinsics[None], 2, axis=0))
    pose64 = torch.from_numpy(seq.cam_from_world[[0, 2]])
    rays, centres = pixel_rays(k64[None], pose64[None], 48, 64)
    axis = torch.linalg.inv(pose64)[:, :3, 2]
    cos = torch.einsum("vhwc,vc->vhw", rays[0], axis)
    points = centres[0][:, None, None] + rays[0] * (views.depth.double() / cos)[..., None]
    assert renderer.distance_to_surface(points.reshape(-1, 3).numpy()).max() < 2e-3
    # the resized colour matches a render made directly at depth resolution
    direct = renderer.render(intrinsics=k_expected, cam_from_world=poses[0], height=48, width=64).rgb
    assert np.abs(views.images[0].permute(1, 2, 0).numpy() - direct).mean() < 0.06


def test_scannet_infinite_pose_raises_or_is_skipped_and_reported(scannet):
    root, _, _ = scannet
    write_matrix(root / "pose" / "2.txt", np.full((4, 4), -np.inf))
    with pytest.raises(DataError, match=r"pose/2\.txt: pose is not finite"):
        load_scannet(root)
    with pytest.warns(SkippedFramesWarning, match=r"skipped 1 of 4 frames \(1 x pose is not finite"):
        seq = load_scannet(root, on_bad_frame="skip")
    assert seq.names == ["0", "1", "3"] and seq.skipped[0].name == "2"
    assert "pose is not finite" in seq.skipped[0].reason


def test_scannet_pose_that_is_not_a_rotation(scannet):
    root, _, _ = scannet
    bad = np.eye(4)
    bad[:3, :3] = [[1, 0.2, 0], [0, 1, 0], [0, 0, 1]]  # sheared
    write_matrix(root / "pose" / "1.txt", bad)
    with pytest.raises(DataError, match=r"pose/1\.txt: pose is not a rotation"):
        load_scannet(root)


def test_scannet_missing_and_unreadable_files(scannet):
    root, _, _ = scannet
    (root / "depth" / "3.png").unlink()
    with pytest.raises(DataError, match=r"depth/3\.png: image not found"):
        load_scannet(root)
    (root / "color" / "1.jpg").write_bytes(b"\xff\xd8 truncated")
    with pytest.raises(DataError, match=r"color/1\.jpg: unreadable image"):
        load_scannet(root)
    (root / "pose" / "0.txt").write_text("1 0 0\n")
    with pytest.raises(DataError, match=r"pose/0\.txt: expected a 4x4 matrix \(16 numbers\), got 3"):
        load_scannet(root)


def test_scannet_image_depth_size_mismatch(scannet):
    root, _, _ = scannet
    Image.fromarray(np.zeros((40, 64), np.uint16)).save(root / "depth" / "2.png")
    with pytest.raises(DataError, match=r"depth/2\.png: image/depth size mismatch"):
        load_scannet(root)
    for i in range(4):  # every depth map at a different aspect ratio than the colour
        Image.fromarray(np.zeros((64, 64), np.uint16)).save(root / "depth" / f"{i}.png")
    with pytest.raises(DataError, match="image/depth size mismatch: .* differ in aspect ratio"):
        load_scannet(root)


def test_scannet_bad_or_missing_intrinsics(scannet):
    root, _, _ = scannet
    write_matrix(root / "intrinsic" / "intrinsic_color.txt", np.diag([0.0, 100.0, 1.0, 1.0]))
    with pytest.raises(DataError, match=r"intrinsic_color\.txt: focal length must be positive"):
        load_scannet(root)
    (root / "intrinsic" / "intrinsic_color.txt").unlink()
    with pytest.raises(DataError, match=r"intrinsic_depth\.txt: ScanNet intrinsics .* not found"):
        load_scannet(root)


# --- TUM RGB-D ----------------------------------------------------------------------------------
def _true_world_from_cam(t: float) -> np.ndarray:
    """A smooth ground-truth trajectory: constant-rate rotation about a fixed axis, linear translation."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(np.array([0.1, 0.3, 0.05]) * t).as_matrix()
    pose[:3, 3] = [0.5 * t, -0.2 * t, 1.0 + 0.1 * t]
    return pose


def _write_tum(root, *, num_frames=5, t0=1305031102.0, gt_gap=None, size=(12, 16)):
    root.mkdir(parents=True, exist_ok=True)
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    rgb_lines, depth_lines, gt_lines = (
        ["# color images"],
        ["# depth maps"],
        ["# timestamp tx ty tz qx qy qz qw"],
    )
    for i in range(num_frames):
        t = t0 + i / 30
        Image.fromarray(np.full(size + (3,), 40 * i, np.uint8)).save(root / "rgb" / f"{t:.6f}.png")
        Image.fromarray(np.full(size, 5000 * (i + 1), np.uint16)).save(
            root / "depth" / f"{t + 0.004:.6f}.png"
        )
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
    for j in range(int(num_frames / 30 * 100) + 10):
        t = t0 - 0.02 + j / 100
        if gt_gap and gt_gap[0] <= t - t0 <= gt_gap[1]:
            continue
        pose = _true_world_from_cam(t - t0)
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()  # x y z w
        gt_lines.append(
            f"{t:.4f} {' '.join(f'{x:.9f}' for x in pose[:3, 3])} {' '.join(f'{x:.9f}' for x in q)}"
        )
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return root


def test_tum_sequence_associates_depth_interpolates_poses_and_scales_depth(tmp_path):
    root = _write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    seq = load_tum(root)
    assert seq.layout == "tum" and len(seq) == 5 and seq.skipped == []
    fx, fy, cx, cy = 517.3, 516.5, 318.6, 255.3
    np.testing.assert_allclose(seq.intrinsics, [[fx, 0, cx + 0.5], [0, fy, cy + 0.5], [0, 0, 1]])
    for i, frame in enumerate(seq.frames):
        truth = np.linalg.inv(_true_world_from_cam(i / 30))
        np.testing.assert_allclose(frame.cam_from_world, truth, atol=1e-6)
    views = seq.load_views([1, 3])
    torch.testing.assert_close(views.depth[0], torch.full((12, 16), 2.0))  # 10000 / 5000 units per metre
    torch.testing.assert_close(views.depth[1], torch.full((12, 16), 4.0))
    assert views.images.shape == (2, 3, 12, 16) and views.names == [seq.names[1], seq.names[3]]


def test_tum_frames_without_pose_or_depth_are_skipped_and_reported(tmp_path):
    root = _write_tum(tmp_path / "rgbd_dataset_freiburg2_desk", gt_gap=(0.015, 0.085))
    lines = (root / "depth.txt").read_text().splitlines()
    (root / "depth.txt").write_text("\n".join(lines[:-1]) + "\n")  # last frame loses its depth
    with pytest.warns(SkippedFramesWarning, match="skipped 3 of 5 frames"):
        seq = load_tum(root)
    assert len(seq) == 2
    reasons = sorted(s.reason.rsplit(": ", 1)[-1] for s in seq.skipped)
    assert reasons == [
        "no depth frame within 0.02 s",
        "no ground-truth pose within 0.02 s",
        "no ground-truth pose within 0.02 s",
    ]


def test_tum_bad_inputs(tmp_path):
    root = _write_tum(tmp_path / "rgbd_dataset_freiburg3_office")
    seq = load_tum(root, intrinsics=np.array([[100.0, 0, 8], [0, 100.0, 6], [0, 0, 1]]))
    assert seq.intrinsics[0, 2] == 8.5
    with pytest.raises(DataError, match="focal length must be positive"):
        load_tum(root, intrinsics=np.array([[-1.0, 0, 8], [0, 100.0, 6], [0, 0, 1]]))
    other = _write_tum(tmp_path / "my_recording")
    with pytest.raises(DataError, match="cannot tell which TUM camera"):
        load_tum(other)
    # image/depth size mismatch
    name = (root / "depth.txt").read_text().splitlines()[2].split()[1]
    Image.fromarray(np.zeros((10, 16), np.uint16)).save(root / name)
    with pytest.raises(DataError, match="image/depth size mismatch"):
        load_tum(root)


def test_tum_bad_ground_truth_and_lists(tmp_path):
    root = _write_tum(tmp_path / "rgbd_dataset_freiburg1_desk")
    gt = root / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    fields = lines[3].split()
    fields[-1] = "3.0"  # qw: not a unit quaternion
    lines[3] = " ".join(fields)
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt line 4: pose is not a rotation: quaternion norm"):
        load_tum(root)
    fields[-1] = "nan"
    lines[3] = " ".join(fields)
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt line 4: pose is not finite"):
        load_tum(root)
    with pytest.warns(SkippedFramesWarning):
        seq = load_tum(root, on_bad_frame="skip")
    assert len(seq) == 4
    gt.write_text("1.0 2.0 3.0\n")
    with pytest.raises(DataError, match=r"groundtruth\.txt: line 1: expected 8 fields, got 3"):
        load_tum(root)
    (root / "rgb.txt").unlink()
    with pytest.raises(DataError, match=r"rgb\.txt: TUM list file not found"):
        load_tum(root)


def test_tum_listed_file_missing(tmp_path):
    root = _write_tum(tmp_path / "rgbd_dataset_freiburg1_360")
    victim = (root / "rgb.txt").read_text().splitlines()[3].split()[1]
    (root / victim).unlink()
    with pytest.raises(DataError, match="image not found"):
        load_tum(root)

"""A fisheye (OPENCV_FISHEYE) COLMAP scene is undistorted and reconstructs with GT depth as well as its
pinhole twin.

Both scenes have the same GT poses, sparse points made the same way and the same focal length; the pinhole one
is rendered directly, the fisheye one rendered 1.5x finer by a wide pinhole and warped to the fisheye camera
(depth nearest neighbour). `reconstruct` undistorts the fisheye images and depth maps to PINHOLE (pycolmap),
takes the scale from the sparse points (observed at fisheye pixel coordinates) and fuses.

Tolerance: the fisheye's accuracy (mean distance of the fused points to the GT mesh) may exceed the pinhole's
by half a pixel's footprint at the median depth (~7 mm), its Chamfer distance be 1.5x, its F-score at 2 cm
0.05 lower. Why: the pinhole depth is exact (rendered at the pixel centres: accuracy ~0), while the fisheye
depth went through two nearest-neighbour resamplings (render -> fisheye, fisheye -> undistorted pinhole),
each handing a pixel the depth of a ray up to half a source pixel away, which on slanted surfaces and at
edges moves points by millimetres. Measured: accuracy 0.02 / 4.7 mm, Chamfer 1.73 / 2.53 cm, F-score
0.938 / 0.919 (pinhole / fisheye). Negative control: the depth maps only resized to the undistorted size
(the old behaviour) give 31 mm, 6.3 cm, 0.46, far outside.
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from data_helpers import write_camera_capture

from equiperceiver.cli import main
from equiperceiver.reconstruct import surface_metrics

WIDTH, HEIGHT, FOCAL = 256, 192, 160.0
NUM_VIEWS = 8
F_THRESHOLD = 0.02


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    import pycolmap

    from equiperceiver.data.synthetic.camera_sampling import sample_camera_set
    from equiperceiver.data.synthetic.render import Renderer
    from equiperceiver.data.synthetic.scene import make_scene
    from equiperceiver.reconstruct.synthetic import CAPTURE_CAMERAS

    root = tmp_path_factory.mktemp("fisheye")
    renderer = Renderer(make_scene(seed=3))
    k = np.array([[FOCAL, 0, WIDTH / 2], [0, FOCAL, HEIGHT / 2], [0, 0, 1.0]])
    cameras = sample_camera_set(
        renderer,
        intrinsics=k,
        height=HEIGHT,
        width=WIDTH,
        num_extra=NUM_VIEWS - 2,
        config=CAPTURE_CAMERAS,
        rng=np.random.default_rng(3),
    )
    poses = np.stack(cameras.cam_from_world)
    pinhole = pycolmap.Camera.create_from_model_name(1, "PINHOLE", FOCAL, WIDTH, HEIGHT)
    fisheye = pycolmap.Camera.create_from_model_name(1, "OPENCV_FISHEYE", FOCAL, WIDTH, HEIGHT)
    fisheye.params = [FOCAL, FOCAL, WIDTH / 2, HEIGHT / 2, 0.05, 0.01, 0.0, 0.0]
    out = {
        "pinhole": write_camera_capture(
            root / "pinhole", pinhole, renderer=renderer, cam_from_world=poses, supersample=None
        ),
        "fisheye": write_camera_capture(root / "fisheye", fisheye, renderer=renderer, cam_from_world=poses),
    }
    mesh = renderer.scene.mesh
    return out, np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _metrics(scene, out, capsys, vertices, triangles) -> tuple[dict, dict, list[str]]:
    code = main(
        [
            "reconstruct",
            str(scene["model_dir"]),
            "--images",
            str(scene["image_dir"]),
            "--depth-source",
            "gt",
            "--mesh",
            "none",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    lines = [line for line in capsys.readouterr().err.splitlines() if "undistorting" in line]
    report = json.loads((out / "report.json").read_text())
    points = np.asarray(o3d.io.read_point_cloud(str(out / "points.ply")).points)
    return (
        surface_metrics(points, vertices, triangles, scene["surface"], threshold=F_THRESHOLD),
        report,
        lines,
    )


def _within_tolerance(fish: dict, pin: dict, half_pixel: float) -> bool:
    return (
        fish["accuracy_mean"] <= pin["accuracy_mean"] + half_pixel
        and fish["chamfer"] <= 1.5 * pin["chamfer"]
        and fish["fscore"] >= pin["fscore"] - 0.05
    )


def test_fisheye_scene_reconstructs_like_its_pinhole_twin(scenes, tmp_path, capsys, monkeypatch):
    captures, vertices, triangles = scenes
    pin, pin_report, pin_lines = _metrics(
        captures["pinhole"], tmp_path / "pinhole", capsys, vertices, triangles
    )
    fish, fish_report, fish_lines = _metrics(
        captures["fisheye"], tmp_path / "fisheye", capsys, vertices, triangles
    )
    assert not pin_lines
    assert len(fish_lines) == 1 and "camera 1 (OPENCV_FISHEYE 256x192 -> PINHOLE" in fish_lines[0], fish_lines
    # pycolmap keeps the valid pixels: the undistorted image is larger than the fisheye one
    height, width = fish_report["inputs"]["image_size"]
    assert height > HEIGHT and width > WIDTH
    # the sparse points (observed at fisheye pixel coordinates, undistorted with the images) give the GT scale
    for report in (pin_report, fish_report):
        assert report["scale"]["scale"] == pytest.approx(1.0, rel=0.01) and report["scale"]["log_mad"] < 0.01
    half_pixel = (
        0.5 * float(np.median(captures["fisheye"]["depth"][captures["fisheye"]["depth"] > 0])) / FOCAL
    )
    with capsys.disabled():
        for kind, m in (("pinhole", pin), ("fisheye", fish)):
            print(f"\n{kind}:", json.dumps({k: round(v, 5) for k, v in m.items()}))
    assert pin["accuracy_mean"] < 0.001 and pin["fscore"] > 0.85, pin
    assert _within_tolerance(fish, pin, half_pixel), (fish, pin, half_pixel)

    # negative control: depth maps only resized to the undistorted size (the old behaviour) fail the tolerance
    from equiperceiver.data.transforms import resize_depth
    from equiperceiver.data.undistort import Undistortion

    monkeypatch.setattr(Undistortion, "depth", lambda self, depth: resize_depth(depth, self.pinhole_size))
    wrong, _, _ = _metrics(captures["fisheye"], tmp_path / "wrong", capsys, vertices, triangles)
    assert not _within_tolerance(wrong, pin, half_pixel), wrong
    assert wrong["accuracy_mean"] > 3 * fish["accuracy_mean"], (wrong, fish)

"""`equiperceiver sfm` on rendered views: most images register, rotations match the ground truth within 2
deg."""

from __future__ import annotations

import numpy as np
import pytest
from data_helpers import camera_centre, rotation_angle_deg
from PIL import Image

from equiperceiver.cli import main
from equiperceiver.data import load_colmap
from equiperceiver.data.synthetic.camera_sampling import (
    pinhole_intrinsics,
    sample_camera_set,
)
from equiperceiver.data.synthetic.render import Renderer
from equiperceiver.data.synthetic.scene import make_scene
from equiperceiver.reconstruct.synthetic import CAPTURE_CAMERAS

H, W, NUM_VIEWS = 240, 320, 10


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """10 views of one synthetic room around a common target, as PNGs, with their GT poses by file name."""
    root = tmp_path_factory.mktemp("sfm")
    renderer = Renderer(make_scene(seed=3))
    k = pinhole_intrinsics(height=H, width=W, hfov_deg=60)
    cameras = sample_camera_set(
        renderer,
        intrinsics=k,
        height=H,
        width=W,
        num_extra=NUM_VIEWS - 2,
        config=CAPTURE_CAMERAS,
        rng=np.random.default_rng(3),
    )
    (root / "images").mkdir()
    truth = {}
    for i, pose in enumerate(cameras.cam_from_world):
        rgb = renderer.render(intrinsics=k, cam_from_world=pose, height=H, width=W).rgb
        Image.fromarray((rgb * 255).round().astype(np.uint8)).save(root / "images" / f"{i:03d}.png")
        truth[f"{i:03d}.png"] = pose
    return root, truth


def _sim3(source: np.ndarray, target: np.ndarray):
    """Umeyama: scale s, rotation R, translation t minimising |s R source + t - target|."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    cov = (target - mu_t).T @ (source - mu_s) / len(source)
    u, d, vt = np.linalg.svd(cov)
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ sign @ vt
    scale = np.trace(np.diag(d) @ sign) / ((source - mu_s) ** 2).sum(1).mean()
    return scale, rotation, mu_t - scale * rotation @ mu_s


def test_sfm_registers_the_views_and_recovers_rotations(rendered, capsys):
    root, truth = rendered
    code = main(
        [
            "sfm",
            str(root / "images"),
            "--out",
            str(root / "colmap"),
            "--max-features",
            "2048",
            "--no-progress",
        ]
    )
    assert code == 0
    assert "registered" in capsys.readouterr().out
    assert (root / "colmap" / "database.db").exists() and (
        root / "colmap" / "sparse" / "0" / "cameras.bin"
    ).exists()
    scene = load_colmap(root / "colmap" / "sparse" / "0", root / "images")
    names = scene.views.names
    assert len(names) >= 8, f"only {len(names)}/{NUM_VIEWS} images registered"
    est = dict(zip(names, scene.views.cam_from_world.double().numpy()))
    # relative rotations do not depend on the (unknown) similarity between the frames
    worst = max(
        rotation_angle_deg((est[b][:3, :3] @ est[a][:3, :3].T) @ (truth[b][:3, :3] @ truth[a][:3, :3].T).T)
        for a in names
        for b in names
        if a < b
    )
    assert worst < 2.0, f"relative rotation error {worst:.2f} deg"
    # after a Sim(3) fit of the camera centres, absolute rotations and centres agree too
    est_c = np.stack([camera_centre(est[n]) for n in names])
    gt_c = np.stack([camera_centre(truth[n]) for n in names])
    scale, rotation, translation = _sim3(est_c, gt_c)
    aligned = scale * est_c @ rotation.T + translation
    extent = np.linalg.norm(gt_c - gt_c.mean(0), axis=1).max()
    assert np.linalg.norm(aligned - gt_c, axis=1).max() < 0.05 * extent
    for n in names:  # world_from_cam rotations map through the alignment: R_gt^T ~ R_align R_est^T
        assert rotation_angle_deg(truth[n][:3, :3] @ rotation @ est[n][:3, :3].T) < 2.0
    # the sparse points are consistent with the images they were triangulated from
    assert np.median(np.concatenate(scene.reprojection_errors())) < 1.0


def test_sfm_sequential_matching_and_bad_input(rendered, tmp_path):
    root, _ = rendered
    k = pinhole_intrinsics(height=H, width=W, hfov_deg=60)  # known intrinsics, kept fixed
    code = main(
        [
            "sfm",
            str(root / "images"),
            "--out",
            str(tmp_path / "seq"),
            "--matcher",
            "sequential",
            "--overlap",
            "5",
            "--max-features",
            "2048",
            "--no-progress",
            "--text",
            "--camera-model",
            "SIMPLE_PINHOLE",
            "--camera-params",
            f"{k[0, 0]},{k[0, 2]},{k[1, 2]}",
        ]
    )
    assert code == 0
    scene = load_colmap(tmp_path / "seq" / "sparse" / "0", root / "images")
    assert scene.views.num_views >= 8 and scene.camera_models[0] == "SIMPLE_PINHOLE"
    np.testing.assert_allclose(scene.views.intrinsics[0].double().numpy(), k, rtol=1e-6)
    assert (tmp_path / "seq" / "sparse" / "0" / "images.txt").exists()
    with pytest.raises(SystemExit, match="already holds database.db"):
        main(["sfm", str(root / "images"), "--out", str(tmp_path / "seq"), "--no-progress"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="SfM needs at least 2 images"):
        main(["sfm", str(tmp_path / "empty"), "--out", str(tmp_path / "out"), "--no-progress"])
    with pytest.raises(SystemExit, match="image folder not found"):
        main(["sfm", str(tmp_path / "missing"), "--out", str(tmp_path / "out"), "--no-progress"])
    for i in range(3):  # textureless images: no features, no model
        Image.fromarray(np.full((48, 64, 3), 90 + i, np.uint8)).save(tmp_path / "empty" / f"{i}.png")
    with pytest.raises(SystemExit, match="reconstructed no model from 3 images"):
        main(["sfm", str(tmp_path / "empty"), "--out", str(tmp_path / "out"), "--no-progress"])

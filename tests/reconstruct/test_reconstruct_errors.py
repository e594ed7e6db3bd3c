"""Bad input to `equiperceiver reconstruct`: every error names the file or folder and says what is wrong."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from equiperceiver.cli import main
from equiperceiver.data.synthetic.camera_sampling import look_at

W, H = 64, 48


def _write_model(root, *, num_images: int = 3, image_size=(W, H), write_images: bool = True):
    """A tiny consistent COLMAP text model (PINHOLE, cameras on a line looking at random points) and its
    images."""
    rng = np.random.default_rng(0)
    model, images = root / "sparse" / "0", root / "images"
    model.mkdir(parents=True)
    images.mkdir()
    points = rng.uniform([-1, -1, 4], [1, 1, 6], size=(60, 3))
    k = np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])
    lines, tracks = [], {i: [] for i in range(len(points))}
    for j in range(num_images):
        pose = look_at(np.array([0.3 * j, 0, 0]), np.array([0, 0, 5.0]), up=(0, -1.0, 0))
        uv = (points @ pose[:3, :3].T + pose[:3, 3]) @ k.T
        xy = uv[:, :2] / uv[:, 2:]
        obs = []
        for i, (u, v) in enumerate(xy):
            if 0 <= u < W and 0 <= v < H:
                tracks[i].append(f"{j + 1} {len(obs)}")
                obs.append(f"{u:.6f} {v:.6f} {i + 1}")
        x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
        t = pose[:3, 3]
        lines.append(f"{j + 1} {w} {x} {y} {z} {t[0]} {t[1]} {t[2]} 1 im{j:02d}.png\n{' '.join(obs)}\n")
        if write_images:
            Image.fromarray(rng.integers(0, 255, (image_size[1], image_size[0], 3), dtype=np.uint8)).save(
                images / f"im{j:02d}.png"
            )
    (model / "cameras.txt").write_text(f"1 PINHOLE {W} {H} 50 50 {W / 2} {H / 2}\n")
    (model / "images.txt").write_text("".join(lines))
    (model / "points3D.txt").write_text(
        "".join(
            f"{i + 1} {p[0]} {p[1]} {p[2]} 128 128 128 0.1 {' '.join(tr)}\n"
            for i, (p, tr) in enumerate(zip(points, tracks.values()))
            if tr
        )
    )
    return model, images


def _run(*args):
    return main(["reconstruct", *map(str, args), "--no-progress"])


def test_missing_and_empty_inputs(tmp_path):
    with pytest.raises(SystemExit, match="nowhere: COLMAP model or image folder not found"):
        _run(tmp_path / "nowhere", "--depth-source", "gt", "--out", tmp_path / "out")
    (tmp_path / "empty" / "sparse" / "0").mkdir(parents=True)
    with pytest.raises(SystemExit, match=r"sparse: the COLMAP model is empty"):
        _run(tmp_path / "empty", "--depth-source", "gt", "--out", tmp_path / "out")
    (tmp_path / "nothing").mkdir()
    with pytest.raises(SystemExit, match="nothing: neither a COLMAP model"):
        _run(tmp_path / "nothing", "--depth-source", "gt", "--out", tmp_path / "out")
    model, images = _write_model(tmp_path / "noimg")
    (model / "images.txt").write_text("")  # a model with a camera but no registered image
    (model / "points3D.txt").write_text("")
    with pytest.raises(SystemExit, match=r"images.txt: the COLMAP model is empty"):
        _run(model, "--images", images, "--depth-source", "gt", "--out", tmp_path / "out")


def test_missing_images_and_wrong_sizes(tmp_path):
    model, images = _write_model(tmp_path / "a")
    (images / "im01.png").unlink()
    with pytest.raises(SystemExit, match=r"im01.png: image not found"):
        _run(model, "--images", images, "--depth-source", "gt", "--out", tmp_path / "out")
    model, images = _write_model(tmp_path / "b", image_size=(80, 60))
    with pytest.raises(
        SystemExit, match=r"im00.png: image is 80x60 \(WxH\) but its camera 1 in cameras.txt is 64x48"
    ):
        _run(model, "--images", images, "--depth-source", "gt", "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match="missing_images: image folder not found"):
        _run(
            model, "--images", tmp_path / "missing_images", "--depth-source", "gt", "--out", tmp_path / "out"
        )


def test_missing_depth_and_checkpoint(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(
        "EQUIPERCEIVER_WEIGHTS", str(tmp_path / "no_weights")
    )  # as an install without shipped weights
    model, images = _write_model(tmp_path / "a")
    with pytest.raises(SystemExit, match=r"a/depth: ground-truth depth folder not found"):
        _run(model, "--images", images, "--depth-source", "gt", "--out", tmp_path / "out")
    (tmp_path / "a" / "depth").mkdir()
    np.save(tmp_path / "a" / "depth" / "im00.npy", np.full((H, W), 5.0, np.float32))
    with pytest.raises(SystemExit, match=r"depth/im01.png: no ground-truth depth for image im01.png"):
        _run(model, "--images", images, "--depth-source", "gt", "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match="no COLMAP dense depth maps found"):
        _run(model, "--images", images, "--depth-source", "colmap", "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match=r"no_run: no checkpoint here"):
        _run(model, "--images", images, "--checkpoint", tmp_path / "no_run", "--out", tmp_path / "out")
    # no checkpoint: the shipped default, which this install lacks
    with pytest.raises(SystemExit, match=r"pretrained:stereo-epio: not shipped in this install"):
        _run(model, "--images", images, "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match=r"pretrained:stereo-epio: not shipped in this install"):
        _run(model, "--images", images, "--depth-source", "model", "--out", tmp_path / "out")
    with pytest.raises(
        SystemExit,
        match=r"pretrained:nope: unknown shipped model; known names: pretrained:novel-view-epio, "
        r"pretrained:pointcloud-field-epio, pretrained:pose-epio, pretrained:stereo-define-ccj, "
        r"pretrained:stereo-epio",
    ):
        _run(model, "--images", images, "--checkpoint", "pretrained:nope", "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match="metric and scale exclude each other"):
        _run(model, "--images", images, "--metric", "--scale", "0.5", "--out", tmp_path / "out")
    with pytest.raises(SystemExit, match=r"min_confidence: expected a confidence in \[0, 1\], got 2"):
        _run(model, "--images", images, "--min-confidence", "2", "--out", tmp_path / "out")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        _run(model, "--images", images, "--resolutions", "1,-1", "--out", tmp_path / "out")
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and "argument --resolutions: expected comma-separated" in err[-1]
    from equiperceiver.reconstruct import ReconstructOptions

    with pytest.raises(ValueError, match=r"resolutions: expected one or more positive numbers, got \(\)"):
        ReconstructOptions(resolutions=())


def test_tiny_model_with_metric_depth_files(tmp_path):
    """The hand-written model is metric: --metric keeps scale 1, and the sparse points confirm it."""
    model, images = _write_model(tmp_path / "a")
    (tmp_path / "a" / "depth").mkdir()
    # the depth of a plane z_cam = 5 in every camera is not the random points' depth:
    # filter off, pipeline only
    for j in range(3):
        np.save(tmp_path / "a" / "depth" / f"im{j:02d}.npy", np.full((H, W), 5.0, np.float32))
    assert (
        _run(
            model,
            "--images",
            images,
            "--depth-source",
            "gt",
            "--metric",
            "--min-consistent",
            "0",
            "--mesh",
            "none",
            "--out",
            tmp_path / "out",
        )
        == 0
    )
    import json

    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["scale"]["scale"] == 1.0 and report["scale"]["method"].startswith("none (--metric)")
    assert report["filter"]["kept_fraction"] == 1.0 and report["points"]["fused"] > 0

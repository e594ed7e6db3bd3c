"""`equiperceiver predict`: explicit image files + cameras.json, and a COLMAP model with a --pairs file, write
every per-view file; the 16-bit PNG holds the .npy in millimetres (to 1 mm); the point clouds lie on the
depth; bad input is one line naming the file or flag."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from accuracy_bars import assert_predict_bar, best_constant_depth, constant_depth

from equiperceiver.cli import main
from equiperceiver.files import read_depth_png
from equiperceiver.reconstruct.synthetic import (
    write_capture_colmap_model,
    write_synthetic_capture,
)

H, W = 120, 160


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    cap = write_synthetic_capture(root / "scene", num_views=3, height=H, width=W, seed=3)
    model = write_capture_colmap_model(cap, root / "scene" / "sparse" / "0", units_per_metre=4.0)
    return cap, model


def _run(args, capsys):
    try:
        code = main(["predict", *args, "--no-progress", *([] if "--device" in args else ["--device", "cpu"])])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


def _check_view_files(out, stem, *, png_per_unit):
    depth_dir = out / "depth"
    for suffix in (".png", ".npy", ".json", ".color.png", ".confidence.png"):
        assert (depth_dir / f"{stem}{suffix}").is_file(), suffix
    assert (out / "points" / f"{stem}.ply").is_file()
    meta = json.loads((depth_dir / f"{stem}.json").read_text())
    assert meta["png_units_per_npy_unit"] == pytest.approx(png_per_unit)
    depth = np.load(depth_dir / f"{stem}.npy")
    assert depth.dtype == np.float32 and depth.shape == (H, W) and (depth > 0).all()
    from_png = read_depth_png(depth_dir / f"{stem}.png", units_per_metre=1000.0)  # millimetres -> metres
    np.testing.assert_allclose(from_png, depth * png_per_unit / 1000.0, atol=0.5e-3 + 1e-6)  # within 1 mm
    from PIL import Image

    colour = np.asarray(Image.open(depth_dir / f"{stem}.color.png"))
    assert (
        colour.shape[0] == H and colour.shape[1] > W and colour[:, :W].std() > 10
    )  # the map and its colour bar
    return meta, depth


def _check_points(out, stem, meta, depth):
    import open3d as o3d

    points = np.asarray(o3d.io.read_point_cloud(str(out / "points" / f"{stem}.ply")).points)
    assert len(points) == H * W == meta["points"]
    pose, k = np.array(meta["cam_from_world"]), np.array(meta["K"])
    cam = points @ pose[:3, :3].T + pose[:3, 3]
    uv = cam @ k.T
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    col, row = np.floor(u).astype(int), np.floor(v).astype(int)
    np.testing.assert_allclose(cam[:, 2], depth[row, col], rtol=1e-4)  # each point at its pixel's depth


def test_predict_image_files_with_cameras_json(capture, tmp_path, capsys):
    cap, _ = capture
    out = tmp_path / "out"
    images = [str(cap.image_dir / "0000.png"), str(cap.image_dir / "0002.png")]
    code, printed = _run(
        [
            "--image",
            images[0],
            "--image",
            images[1],
            "--cameras",
            str(cap.scene_dir / "cameras.json"),
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, printed.err
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["num_views"] == 2 and report["pairs"]["pairs"] == [["0000.png", "0002.png"]]
    assert report["scale"]["units"] == "metres" and report["model"]["confidence"] is True
    depths, gts = [], []
    for stem, gt_index in (("0000", 0), ("0002", 2)):
        meta, depth = _check_view_files(out, stem, png_per_unit=1000.0)
        assert meta["npy_units"] == "metres"
        _check_points(out, stem, meta, depth)
        gt = cap.depth[gt_index]
        ok = gt > 0
        assert np.median(np.abs(depth[ok] - gt[ok]) / gt[ok]) < 0.5  # metric depth of the right size
        depths.append(depth)
        gts.append(gt)
    # the depth's shape beats any constant (measured: 0.143 vs 0.233, 0.61x)
    print(
        "median-scaled abs_rel, model vs best constant:", assert_predict_bar(depths, gts, np.stack(gts) > 0)
    )
    # again without --overwrite: refused, nothing changed
    before = (out / "report.json").read_bytes()
    code, printed = _run(["--cameras", str(cap.scene_dir / "cameras.json"), "--out", str(out)], capsys)
    assert code == 1 and "--overwrite" in printed.err and (out / "report.json").read_bytes() == before


def test_predict_colmap_model_with_a_pairs_file(capture, tmp_path, capsys):
    cap, model = capture
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("# two pairs\n0000.png 0001.png\n\n0001.png 0002.png\n")
    out = tmp_path / "out"
    code, printed = _run(
        [str(model), "--images", str(cap.image_dir), "--pairs", str(pairs), "--out", str(out)], capsys
    )
    assert code == 0, printed.err
    report = json.loads((out / "report.json").read_text())
    assert report["pairs"]["pairs"] == [["0000.png", "0001.png"], ["0001.png", "0002.png"]]
    assert report["model"]["resolutions"] == [1.0]  # auto: the shipped model's own
    scale = report["scale"]
    assert scale["units"] == "COLMAP model units" and scale["normalisation"]["method"] == "scene-depth"
    depths = []
    for i, stem in enumerate(("0000", "0001", "0002")):
        meta, depth = _check_view_files(out, stem, png_per_unit=1000.0 * scale["metres_per_unit"])
        _check_points(out, stem, meta, depth)
        gt_units = cap.depth[i] * 4.0  # the model's units are 4 per metre
        ok = gt_units > 0
        assert np.median(np.abs(depth[ok] - gt_units[ok]) / gt_units[ok]) < 0.5
        depths.append(depth / 4.0)  # metres: the metrics' 0.1-10 m GT range
    # the depth's shape beats any constant (measured: 0.147 vs 0.247, 0.60x)
    gt = cap.depth[:3]
    print("median-scaled abs_rel, model vs best constant:", assert_predict_bar(depths, gt, gt > 0))
    assert json.loads((out / "depth" / "0001.json").read_text())["partners"] == ["0000.png", "0002.png"]


def test_a_constant_fails_the_predict_bar(capture):
    """Negative control of the bar above: constant depth maps (the shipped model's training median, each
    view's GT median) on the same views fail it."""
    cap, _ = capture
    gt = cap.depth
    for constant in (constant_depth(gt, 2.2), best_constant_depth(gt, gt > 0)):
        with pytest.raises(AssertionError):
            assert_predict_bar(constant, gt, gt > 0)


def test_predict_errors_are_one_line(capture, tmp_path, capsys):
    cap, model = capture
    cams = cap.scene_dir / "cameras.json"
    bad_pairs = tmp_path / "pairs.txt"
    bad_pairs.write_text("0000.png nope.png\n")
    bad_cams = tmp_path / "cameras.json"
    meta = json.loads(cams.read_text())
    del meta["views"][1]["cam_from_world"]
    bad_cams.write_text(json.dumps(meta))
    cases = [
        (
            [str(model), "--images", str(cap.image_dir), "--pairs", str(bad_pairs)],
            1,
            f"{bad_pairs}: line 1: unknown image 'nope.png'",
        ),
        (
            ["--cameras", str(bad_cams)],
            1,
            (
                f"{bad_cams}: views[1] (images/0001.png): expected exactly one of "
                "world_from_cam / cam_from_world, got none"
            ),
        ),
        (["--cameras", str(cams), "--image", str(tmp_path / "other.png")], 1, "no view for --image"),
        ([], 2, "give either COLMAP_DIR or --cameras"),
        (["--cameras", str(cams), "--metric"], 2, "--metric applies to a COLMAP model"),
        (
            ["--cameras", str(cams), "--resolutions", "1,0"],
            2,
            "argument --resolutions: expected comma-separated positive numbers such as 1,1.5, got '1,0'",
        ),
    ]
    if not torch.cuda.is_available():
        cases.append((["--cameras", str(cams), "--device", "cuda"], 2, "--device: cuda is not available"))
    for args, expected_code, message in cases:
        code, printed = _run([*args, "--out", str(tmp_path / "out")], capsys)
        lines = printed.err.strip().splitlines()
        assert code == expected_code and len(lines) == 1 and message in lines[0], (args, printed.err)
        assert lines[0].startswith("equiperceiver predict: error: ")
    assert not (tmp_path / "out" / "report.json").exists()


def test_wrong_format_version_is_one_line(capture, tmp_path, capsys):
    from equiperceiver import pretrained

    cap, _ = capture
    folder = tmp_path / "ckpt"
    shutil.copytree(pretrained.pretrained_folder("pretrained:stereo-epio"), folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["format_version"] = 99
    (folder / "manifest.json").write_text(json.dumps(manifest))
    code, printed = _run(
        [
            "--cameras",
            str(cap.scene_dir / "cameras.json"),
            "--checkpoint",
            str(folder),
            "--out",
            str(tmp_path / "out"),
        ],
        capsys,
    )
    lines = printed.err.strip().splitlines()
    assert code == 1 and len(lines) == 1
    assert lines[0] == (
        f"equiperceiver predict: error: {folder / 'manifest.json'}: checkpoint format version 99, "
        "this equiperceiver reads version 1 (written by a newer equiperceiver: upgrade it)"
    )

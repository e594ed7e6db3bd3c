"""`equiperceiver reconstruct` end to end on a rendered room: views -> `equiperceiver sfm` -> reconstruct.

Accuracy is measured in metres after the Sim(3) (Umeyama) that maps the SfM camera centres onto the
ground-truth ones. Thresholds (12 views, 320x240, auto voxel ~1.5 cm): with ground-truth depth the
Chamfer distance is below 3 cm and the F-score at 2 cm above 0.85 (measured: ~1.5 cm, ~0.95); with a
smoke-trained checkpoint only the pipeline and a physically possible scale are asserted.
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import trimesh
from PIL import Image

from equiperceiver.cli import main
from equiperceiver.data.colmap import read_colmap_model
from equiperceiver.reconstruct import (
    apply_sim3,
    surface_metrics,
    umeyama,
    write_colmap_array,
)
from equiperceiver.reconstruct.synthetic import write_synthetic_capture

NUM_VIEWS = 12
F_THRESHOLD = 0.02  # metres


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """12 rendered views written as a synthetic scene folder, and a COLMAP model from `equiperceiver sfm`."""
    root = tmp_path_factory.mktemp("recon")
    cap = write_synthetic_capture(root / "scene", num_views=NUM_VIEWS, seed=3)
    code = main(
        [
            "sfm",
            str(cap.image_dir),
            "--out",
            str(root / "colmap"),
            "--camera-model",
            "SIMPLE_PINHOLE",
            "--max-features",
            "2048",
            "--no-progress",
        ]
    )
    assert code == 0
    model_dir = root / "colmap" / "sparse" / "0"
    model = read_colmap_model(model_dir)
    assert len(model.images) >= NUM_VIEWS - 1, f"SfM registered {len(model.images)}/{NUM_VIEWS}"
    est = np.stack([-im.cam_from_world[:3, :3].T @ im.cam_from_world[:3, 3] for im in model.images])
    gt = np.stack(
        [-cap.cam_from_world[im.name][:3, :3].T @ cap.cam_from_world[im.name][:3, 3] for im in model.images]
    )
    sim3 = umeyama(est, gt)
    return cap, model_dir, sim3, model


def _accuracy(cap, out, sim3) -> dict:
    points = np.asarray(o3d.io.read_point_cloud(str(out / "points.ply")).points)
    return surface_metrics(
        apply_sim3(points, *sim3), cap.vertices, cap.triangles, cap.surface_samples(), threshold=F_THRESHOLD
    )


def _check_outputs(out, num_views: int, *, mesh: bool = True) -> dict:
    report = json.loads((out / "report.json").read_text())
    assert report["num_views"] == num_views and len(report["views_used"]) == num_views
    cloud = o3d.io.read_point_cloud(str(out / "points.ply"))
    assert len(cloud.points) == report["points"]["fused"] > 0 and cloud.has_colors() and cloud.has_normals()
    if mesh:
        o3d_mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
        tri_mesh = trimesh.load(out / "mesh.ply", force="mesh")
        assert len(o3d_mesh.triangles) == len(tri_mesh.faces) == report["mesh"]["triangles"] > 0
        assert o3d_mesh.has_vertex_colors()
    for name in report["views_used"]:
        stem = name.rsplit(".", 1)[0]
        depth = np.asarray(Image.open(out / "depth" / f"{stem}.png"))
        assert depth.dtype == np.uint16 and (depth > 0).any()
        assert (out / "depth" / f"{stem}.color.png").is_file()
    preview = np.asarray(Image.open(out / "preview.png"))
    assert preview.ndim == 3 and preview.std() > 10  # something was drawn
    panels = 3 if report["mesh"]["method"] != "none" else 2  # points | mesh | points from 35 degrees above
    assert preview.shape[1] == panels * 480 + (panels - 1) * 4
    assert 0 < report["filter"]["kept_fraction"] <= 1
    assert report["timings"]["total"] > 0 and set(report["timings"]) >= {
        "depth",
        "filter",
        "fuse",
        "mesh",
        "per_view",
    }
    return report


def test_gt_depth_reconstruction_is_accurate(capture, tmp_path, capsys):
    cap, model_dir, sim3, model = capture
    out = tmp_path / "gt"
    code = main(
        [
            "reconstruct",
            str(model_dir),
            "--images",
            str(cap.image_dir),
            "--depth-source",
            "gt",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    assert "points" in capsys.readouterr().out
    report = _check_outputs(out, len(model.images))
    # the scale from the sparse points is the inverse of the GT alignment's scale
    assert report["scale"]["scale"] * sim3[0] == pytest.approx(1.0, rel=0.02)
    assert report["scale"]["log_mad"] < 0.02
    assert all(m == "covisibility" for p in report["partners"].values() for m in p["method"])
    assert report["filter"]["kept_fraction"] > 0.6
    metrics = _accuracy(cap, out, sim3)
    print("gt depth:", json.dumps(metrics))
    assert metrics["chamfer"] < 0.03, metrics
    assert metrics["accuracy_mean"] < 0.01, metrics
    assert metrics["fscore"] > 0.85, metrics
    # the depth PNGs hold the filtered depth in millimetres (metric sources)
    png = np.asarray(Image.open(out / "depth" / "0000.png")).astype(np.float64)
    assert report["depth_png_units"] == pytest.approx(1000.0 / report["scale"]["scale"])
    gt = cap.depth[0]
    kept = png > 0
    assert np.median(np.abs(png[kept] / 1000.0 - gt[kept]) / gt[kept]) < 0.01
    with pytest.raises(SystemExit, match="already holds a reconstruction"):
        main(
            [
                "reconstruct",
                str(model_dir),
                "--images",
                str(cap.image_dir),
                "--depth-source",
                "gt",
                "--out",
                str(out),
                "--no-progress",
            ]
        )


def test_smoke_checkpoint_reconstruction_runs(capture, tmp_path):
    """The model path end to end with a 3-step checkpoint: its depth is untrained, so no consistency filter
    (which the GT-depth tests above and the parts tests check with exact inputs)."""
    from equiperceiver.train.runner import run_task

    cap, model_dir, sim3, model = capture
    run = run_task("tasks/stereo_depth", preset="smoke", out_dir=tmp_path / "run", progress=False)
    out = tmp_path / "model"
    code = main(
        [
            "reconstruct",
            str(model_dir),
            "--images",
            str(cap.image_dir),
            "--checkpoint",
            str(run),
            "--out",
            str(out),
            "--views",
            "3",
            "--min-consistent",
            "0",
            "--refine-partners",
            "1",
            "--refine-window",
            "7",
            "--no-progress",
        ]
    )
    assert code == 0
    report = _check_outputs(out, len(model.images), mesh=False)
    assert report["depth"]["source"] == "model" and report["depth"]["task"] == "stereo_depth"
    assert report["depth"]["model_resolution"] == [32, 32]
    # refined (the default), --refine-partners 1: each view against the views it shares a best-partner pair
    # with only; the model predicts every pair
    best = {tuple(sorted((n, p["views"][0]))) for n, p in report["partners"].items()}
    every = {tuple(sorted((n, m))) for n, p in report["partners"].items() for m in p["views"]}
    assert report["depth"]["refine"] is True and report["depth"]["refine_partners"] == 1
    assert report["depth"]["refine_window"] == 7 and report["options"]["refine_window"] == 7
    assert report["depth"]["refined_pairs"] == len(best) < report["depth"]["pairs"] == len(every)
    # metric depth in the head's [0.1, 10] m range against true depths of ~1-5 m: the scale can be off,
    # but by less than the ratio of those ranges
    metres_per_unit = sim3[0]
    assert 0.01 < report["scale"]["scale"] * metres_per_unit < 100
    metrics = _accuracy(cap, out, sim3)
    print("smoke checkpoint:", json.dumps(metrics))
    # the metrics' reference values (exact cloud: F 1, lifted by 5 threshold widths: F 0) are checked in
    # tests/reconstruct/test_reconstruct_parts.py; here the smoke depth only has to give a finite distance
    assert np.isfinite(metrics["chamfer"]) and np.isfinite(metrics["fscore"])


def test_colmap_depth_maps_and_poisson(capture, tmp_path):
    """COLMAP dense depth maps (written here from the GT depth in model units) fuse without a scale step."""
    cap, model_dir, sim3, model = capture
    units_per_metre = 1.0 / sim3[0]
    depth_maps = model_dir.parent.parent / "stereo" / "depth_maps"
    for i, name in enumerate(sorted(cap.cam_from_world)):
        write_colmap_array(depth_maps / f"{name}.geometric.bin", cap.depth[i] * units_per_metre)
    out = tmp_path / "colmap"
    code = main(
        [
            "reconstruct",
            str(model_dir),
            "--images",
            str(cap.image_dir),
            "--depth-source",
            "colmap",
            "--mesh",
            "poisson",
            "--poisson-depth",
            "7",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    report = _check_outputs(out, len(model.images))
    assert report["scale"]["scale"] == 1.0 and "model units" in report["scale"]["method"]
    assert set(report["depth"]["kinds"].values()) == {"geometric"}
    metrics = _accuracy(cap, out, sim3)
    assert metrics["chamfer"] < 0.03, metrics


def test_image_folder_runs_sfm_first(capture, tmp_path):
    cap, _, _, _ = capture
    out = tmp_path / "folder"
    code = main(
        [
            "reconstruct",
            str(cap.image_dir),
            "--depth-source",
            "gt",
            "--mesh",
            "none",
            "--views",
            "2",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    registered = len(read_colmap_model(out / "colmap" / "sparse" / "0").images)
    report = _check_outputs(out, registered, mesh=False)
    assert report["inputs"]["sfm_run"] and (out / "colmap" / "sparse" / "0").is_dir()
    assert not (out / "mesh.ply").exists() and report["mesh"]["triangles"] == 0

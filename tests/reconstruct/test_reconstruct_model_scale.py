"""Model depth in `reconstruct`: poses scaled to metres before inference, confidence, the shipped default.

A rendered capture (5 views, 96x128) gets two COLMAP models with its GT cameras: one in metres, one
whose units are 7x smaller (every length x 7). With the scene-depth normalisation the model sees the
same metric poses for both, so the depth maps (mapped back into model units) agree to 1e-4 relative
after dividing by 7; without it (`--metric`) they do not (negative control). These checks are of the
model's depth (``refine=False``); the refinement at the images' resolution (the default) is checked
separately: it sees the same metric poses up to float32 rounding, which may move a winning plane at a
few pixels. A smoke checkpoint trained in the test (3 steps) supplies depth; its numbers are not meant to
be good.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from equiperceiver.cli import main
from equiperceiver.reconstruct import ReconstructOptions, reconstruct
from equiperceiver.reconstruct.synthetic import (
    write_capture_colmap_model,
    write_synthetic_capture,
)

UNITS = 7.0


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from equiperceiver.train.runner import run_task

    root = tmp_path_factory.mktemp("scale")
    cap = write_synthetic_capture(root / "scene", num_views=5, height=96, width=128, seed=3)
    metric = write_capture_colmap_model(cap, root / "scene" / "metric" / "sparse" / "0")
    scaled = write_capture_colmap_model(
        cap, root / "scene" / "scaled" / "sparse" / "0", units_per_metre=UNITS
    )
    # a model without a confidence output: the CLI test below checks that such a model still works
    run = run_task(
        "tasks/stereo_depth",
        preset="smoke",
        overrides=["task.confidence=false"],
        out_dir=root / "run",
        progress=False,
    )
    return cap, metric, scaled, run


def _reconstruct(model_dir, cap, out, run, refine=False, **kw):
    options = ReconstructOptions(
        checkpoint=run, min_consistent=0, mesh="none", progress=False, refine=refine, **kw
    )
    return reconstruct(model_dir, images=cap.image_dir, out_dir=out, options=options)


def test_scaled_units_give_the_same_depth(scene, tmp_path):
    cap, metric, scaled, run = scene
    a = _reconstruct(metric, cap, tmp_path / "a", run)
    b = _reconstruct(scaled, cap, tmp_path / "b", run)
    norm_a, norm_b = a.report["scale"]["normalisation"], b.report["scale"]["normalisation"]
    assert norm_a["method"] == norm_b["method"] == "scene-depth"
    assert norm_a["metres_per_unit"] == pytest.approx(UNITS * norm_b["metres_per_unit"], rel=1e-9)
    ok = (a.depth > 0) & (b.depth > 0)
    assert ok.mean() > 0.99
    np.testing.assert_allclose(b.depth[ok] / UNITS, a.depth[ok], rtol=1e-4)
    # each view aligned to its own points the same way in both units (the shift in the model's units)
    fits_a, fits_b = (r.report["scale"]["alignment"] for r in (a, b))
    assert fits_a["mode"] == "auto" and len(fits_a["views"]) == 5
    for name, fit in fits_a["views"].items():
        other = fits_b["views"][name]
        assert fit["method"] == other["method"] in ("scale", "affine") and fit["points"] > 100
        assert other["scale"] == pytest.approx(fit["scale"], rel=1e-4)
        assert other["shift"] == pytest.approx(UNITS * fit["shift"], rel=1e-3, abs=1e-4)
    # model units per metre of predicted depth scale with the units; the agreement does not move
    assert b.report["scale"]["scale"] == pytest.approx(UNITS * a.report["scale"]["scale"], rel=1e-4)
    for name, view in a.report["sparse_agreement"]["views"].items():
        other = b.report["sparse_agreement"]["views"][name]
        assert view["points"] == other["points"] > 100
        assert other["abs_rel"] == pytest.approx(view["abs_rel"], rel=1e-4, abs=1e-6)
        assert other["spearman"] == pytest.approx(view["spearman"], abs=1e-4)


def test_refined_depth_follows_the_units(scene, tmp_path):
    """With the refinement (the default) the depth in 7x smaller units is 7x the metric one: to 1e-4 at all
    but 1% of the pixels (a rounding-sized change of the poses can move a winning plane to its neighbour
    there: one plane of that pair, tests/stereo), every pixel within 5% (a margin: a view's depth is the
    median over pairs whose planes are spaced differently), the median to float32 rounding."""
    cap, metric, scaled, run = scene
    a = _reconstruct(metric, cap, tmp_path / "a", run, refine=True)
    b = _reconstruct(scaled, cap, tmp_path / "b", run, refine=True)
    assert a.report["depth"]["refine"] is True
    ok = (a.depth > 0) & (b.depth > 0)
    assert ok.mean() > 0.99
    change = np.abs(b.depth[ok] / UNITS - a.depth[ok]) / a.depth[ok]
    assert (change > 1e-4).mean() < 0.01 and change.max() < 0.05
    assert np.median(change) < 1000 * np.finfo(np.float32).eps
    plain = _reconstruct(metric, cap, tmp_path / "plain", run)  # the refinement did change the depth
    assert np.median(np.abs(plain.depth[ok] - a.depth[ok]) / a.depth[ok]) > 1e-3


def test_without_normalisation_the_units_change_the_depth(scene, tmp_path):
    """Negative control: with --metric the model sees poses 7x apart, and its depth (x 7) differs."""
    cap, metric, scaled, run = scene
    a = _reconstruct(metric, cap, tmp_path / "a", run, metric=True)
    b = _reconstruct(scaled, cap, tmp_path / "b", run, metric=True)
    assert a.report["scale"]["scale"] == 1.0 and a.report["scale"]["normalisation"]["method"] == "metric"
    assert a.report["scale"]["alignment"] == {"mode": "none", "views": {}}  # metric depth is not aligned
    ok = (a.depth > 0) & (b.depth > 0)
    assert np.median(np.abs(b.depth[ok] / UNITS - a.depth[ok]) / a.depth[ok]) > 1e-2
    # --scale with the true metres per unit is the normalisation the metric model needs: same depth as metric
    c = _reconstruct(scaled, cap, tmp_path / "c", run, scale=1.0 / UNITS)
    assert c.report["scale"]["normalisation"]["method"] == "given"
    np.testing.assert_allclose(c.depth[ok] / UNITS, a.depth[ok], rtol=1e-4)


def test_cli_prints_scale_and_agreement_and_a_model_without_confidence_works(scene, tmp_path, capsys):
    cap, _, scaled, run = scene
    out = tmp_path / "cli"
    code = main(
        [
            "reconstruct",
            str(scaled),
            "--images",
            str(cap.image_dir),
            "--checkpoint",
            str(run),
            "--out",
            str(out),
            "--min-confidence",
            "0.5",
            "--min-consistent",
            "0",
            "--mesh",
            "none",
            "--no-progress",
        ]
    )
    assert code == 0
    printed = capsys.readouterr()
    assert "scale before inference: poses x" in printed.out and "-> 2.5 m" in printed.out
    assert sum(name in printed.out for name in [f"{i:04d}.png:" for i in range(5)]) == 5
    assert "min_confidence 0.5 ignored" in printed.err
    report = json.loads((out / "report.json").read_text())
    assert report["depth"]["confidence"] is False and report["outputs"]["confidence"] == []
    assert report["filter"]["confidence_note"].startswith("min_confidence 0.5 ignored")
    stages = report["filter"]["kept_fraction_of_pixels"]
    assert stages["depth"] == stages["confidence"] == stages["consistency"] > 0.99
    # the smoke model's depth does not order the points: each untrusted view is warned about (stderr, report)
    agreement = report["sparse_agreement"]
    for name, trusted in agreement["trustworthy"].items():
        warned = any(
            line.startswith(f"warning: {name}: depth not trustworthy") for line in agreement["warnings"]
        )
        assert (trusted is False) == warned
    assert all(line in printed.err for line in agreement["warnings"])


def test_confidence_filter_and_pngs(scene, tmp_path, monkeypatch):
    """A confidence output (here: attached to the smoke model's predictions) drops pixels before the
    consistency check."""
    from PIL import Image

    from equiperceiver.predict import DepthPredictor

    cap, metric, _, run = scene
    original = DepthPredictor.predict_pairs

    def with_confidence(self, views, pairs, **kw):
        out = original(self, views, pairs, **kw)
        w = out[0].depth.shape[-1]
        ramp = np.broadcast_to(
            ((np.arange(w) + 0.5) / w).astype(np.float32), out[0].depth.shape
        )  # 0 left .. 1 right
        for p in out:
            p.confidence = ramp.copy()
        return out

    monkeypatch.setattr(DepthPredictor, "predict_pairs", with_confidence)
    result = _reconstruct(metric, cap, tmp_path / "conf", run, min_confidence=0.75)
    report = result.report
    assert report["depth"]["confidence"] is True and report["filter"]["confidence_note"] is None
    stages = report["filter"]["kept_fraction_of_pixels"]
    assert stages["confidence"] == pytest.approx(0.25 * stages["depth"], abs=0.01)
    assert (result.depth[:, :, :96] == 0).all() and (result.depth[:, :, 97:] > 0).mean() > 0.99
    assert result.confidence.shape == result.depth.shape
    assert len(report["outputs"]["confidence"]) == 5
    picture = np.asarray(Image.open(tmp_path / "conf" / report["outputs"]["confidence"][0]))
    assert picture.shape[0] == 96 and picture.shape[1] > 128  # the map and its colour bar
    assert picture[:, :128].std() > 10


def test_shipped_default_is_used_without_a_checkpoint(scene, tmp_path, monkeypatch, capsys):
    cap, metric, _, run = scene
    weights = tmp_path / "weights"
    shutil.copytree(run / "checkpoint", weights / "stereo-epio")
    monkeypatch.setenv("EQUIPERCEIVER_WEIGHTS", str(weights))
    code = main(
        [
            "reconstruct",
            str(metric),
            "--images",
            str(cap.image_dir),
            "--out",
            str(tmp_path / "out"),
            "--min-consistent",
            "0",
            "--mesh",
            "none",
            "--no-progress",
        ]
    )
    assert code == 0
    assert "no --checkpoint: using the shipped model pretrained:stereo-epio" in capsys.readouterr().out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["depth"]["checkpoint"] == str(weights / "stereo-epio")


KAPTURE = (
    __import__("pathlib").Path(__file__).resolve().parents[2].parent
    / "shared"
    / "data"
    / "kapture_maupertuis_colmap"
)


@pytest.mark.skipif(
    not (KAPTURE / "sparse" / "0").is_dir(), reason="the real COLMAP test scene is not on this machine"
)
def test_real_colmap_scene_runs_and_reports_agreement(scene, tmp_path, capsys):
    """4 aerial photos, SIMPLE_PINHOLE, arbitrary SfM units (median sparse depth ~15): the pipeline runs and
    checks every view."""
    _, _, _, run = scene
    out = tmp_path / "kapture"
    code = main(
        [
            "reconstruct",
            str(KAPTURE / "sparse" / "0"),
            "--images",
            str(KAPTURE / "images"),
            "--checkpoint",
            str(run),
            "--out",
            str(out),
            "--max-image-side",
            "320",
            "--min-consistent",
            "1",
            "--consistency-depth",
            "0.05",
            "--mesh",
            "none",
            "--no-progress",
        ]
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    norm = report["scale"]["normalisation"]
    assert norm["method"] == "scene-depth" and 10 < norm["median_sparse_depth_units"] < 20
    assert norm["metres_per_unit"] * norm["median_sparse_depth_units"] == pytest.approx(2.5)
    views = report["sparse_agreement"]["views"]
    assert len(views) == 4 and all(v["points"] > 100 and v["spearman"] is not None for v in views.values())
    printed = capsys.readouterr().out
    assert all(f"  {name}: " in printed for name in views)
    assert (out / "points.ply").is_file() and len(report["outputs"]["depth"]) == 4

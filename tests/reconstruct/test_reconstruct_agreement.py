"""Sparse-point agreement and the confidence filter on small exact inputs."""

from __future__ import annotations

import numpy as np
import pytest

from equiperceiver.data.synthetic.camera_sampling import look_at
from equiperceiver.reconstruct.agreement import (
    MIN_SPEARMAN,
    agreement_warnings,
    depth_at,
    sparse_agreement,
    view_agreement,
)
from equiperceiver.reconstruct.confidence import confidence_filter, kept_fractions
from equiperceiver.reconstruct.normalise import (
    median_sparse_depth,
    scale_translations,
    scene_normalisation,
)

H, W = 24, 32
K = np.array([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]])


def _scene(num_views: int = 3, points_per_view: int = 40, seed: int = 0):
    """Random smooth GT depth maps, sparse points lifted from random pixel centres (observed exactly
    there)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    poses, depths, points, observations = [], [], [], []
    for i in range(num_views):
        poses.append(look_at(np.array([0.4 * i, 0.1 * i, 0.0]), np.array([0.0, 0.0, 4.0]), up=(0, -1.0, 0)))
        depths.append((2.0 + 0.05 * u + 0.03 * v + 0.3 * np.sin(u / 5.0 + i)).astype(np.float32))
    for i, (pose, depth) in enumerate(zip(poses, depths)):
        pick = rng.choice(H * W, size=points_per_view, replace=False)
        pu, pv = pick % W, pick // W
        xy = np.stack([pu + 0.5, pv + 0.5], axis=1)
        cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ np.linalg.inv(K).T * depth[pv, pu, None]
        world_from_cam = np.linalg.inv(pose)
        observations.append(
            (np.arange(len(points) * points_per_view, (len(points) + 1) * points_per_view), xy)
        )
        points.append(cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3])
    return np.stack(depths), np.stack(poses), np.concatenate(points), observations


def test_exact_depth_agrees_exactly():
    depths, poses, points, observations = _scene()
    result = sparse_agreement(depths, poses, points, observations, ["a", "b", "c"])
    for a in result.values():
        assert a["points"] == 40
        assert a["abs_rel"] == pytest.approx(0.0, abs=1e-6)
        assert a["abs_rel_median_scaled"] == pytest.approx(0.0, abs=1e-6)
        assert a["spearman"] == pytest.approx(1.0, abs=1e-12) and a["trustworthy"] is True
    assert agreement_warnings(result) == []


def test_scaled_depth_is_off_raw_but_not_median_scaled():
    depths, poses, points, observations = _scene()
    a = view_agreement(2.0 * depths[0], poses[0], points[observations[0][0]], observations[0][1])
    assert a["abs_rel"] == pytest.approx(1.0, abs=1e-6) and a["abs_rel_median_scaled"] == pytest.approx(
        0.0, abs=1e-6
    )
    assert a["spearman"] == pytest.approx(1.0) and a["trustworthy"]


def test_constant_and_reversed_depth_warn():
    depths, poses, points, observations = _scene()
    constant = np.full_like(depths, 3.0)
    reversed_ = (10.0 - depths).astype(np.float32)  # far is near: rank correlation -1
    broken = np.stack([constant[0], reversed_[1], depths[2]])
    result = sparse_agreement(broken, poses, points, observations, ["const", "rev", "ok"])
    assert result["const"]["spearman"] == 0.0 and result["const"]["trustworthy"] is False  # NaN -> 0
    assert result["rev"]["spearman"] == pytest.approx(-1.0) and result["rev"]["trustworthy"] is False
    assert result["ok"]["trustworthy"] is True
    lines = agreement_warnings(result)
    assert len(lines) == 2 and lines[0].startswith("warning: const: depth not trustworthy")
    assert f"0.00 < {MIN_SPEARMAN}" in lines[0] and "rev:" in lines[1]


def test_too_few_points_are_not_checked_and_holes_are_skipped():
    depths, poses, points, observations = _scene()
    index, xy = observations[0]
    a = view_agreement(depths[0], poses[0], points[index[:3]], xy[:3])
    assert a["trustworthy"] is None and a["spearman"] is None and a["points"] == 3
    assert "not checked" in agreement_warnings({"v": a})[0]
    holes = depths[0].copy()
    holes[:, : W // 2] = 0.0  # no depth on the left half: those points are not compared
    a = view_agreement(holes, poses[0], points[index], xy)
    assert a["points"] == int((xy[:, 0] >= W // 2 + 0.5).sum()) and a["abs_rel"] == pytest.approx(
        0.0, abs=1e-6
    )


def test_depth_at_is_bilinear_between_pixel_centres():
    depth = np.arange(H * W, dtype=np.float32).reshape(H, W) + 1.0
    xy = np.array([[0.5, 0.5], [1.0, 0.5], [1.5, 1.0], [W - 0.25, 0.5], [-1.0, 3.0]])
    # exact at a centre, halfway between two centres, between rows; nearest at the border; 0 outside
    np.testing.assert_allclose(depth_at(depth, xy), [1.0, 1.5, 2.0 + W / 2, W, 0.0])
    depth[0, 0] = 0.0  # a tap without depth: the nearest pixel instead
    np.testing.assert_allclose(depth_at(depth, xy[1:2]), [2.0])


def test_scene_normalisation_puts_the_median_sparse_depth_at_the_scene_depth():
    _, poses, points, observations = _scene()
    median, _ = median_sparse_depth(poses, points, observations)
    norm = scene_normalisation(poses, points, observations, scene_depth=2.5)
    assert norm.method == "scene-depth" and norm.metres_per_unit == pytest.approx(2.5 / median)
    # the same cameras in the scaled world see the points at scaled depths
    scaled_median, _ = median_sparse_depth(
        scale_translations(poses, norm.metres_per_unit), points * norm.metres_per_unit, observations
    )
    assert scaled_median == pytest.approx(2.5)
    assert scene_normalisation(poses, points, observations, metric=True).metres_per_unit == 1.0
    assert scene_normalisation(poses, points, observations, metres_per_unit=0.2).method == "given"
    with pytest.raises(ValueError, match="no view sees a sparse point"):
        scene_normalisation(poses, points, [(np.zeros(0, int), np.zeros((0, 2)))] * 3)


def test_confidence_filter_drops_low_confidence_only():
    rng = np.random.default_rng(1)
    depths = rng.uniform(1, 3, size=(2, H, W)).astype(np.float32)
    depths[0, 0, 0] = 0.0  # no depth stays no depth
    confidence = rng.uniform(0, 1, size=(2, H, W)).astype(np.float32)
    out = confidence_filter(depths, confidence, 0.4)
    keep = (confidence >= 0.4) & (depths > 0)
    np.testing.assert_array_equal(out > 0, keep)
    np.testing.assert_array_equal(out[keep], depths[keep])
    assert confidence_filter(depths, None, 0.4) is depths  # a model without confidence keeps everything
    np.testing.assert_array_equal(confidence_filter(depths, confidence, 0.0), depths)
    with pytest.raises(ValueError, match="does not match depth"):
        confidence_filter(depths, confidence[:1], 0.4)
    total, per_view = kept_fractions({"depth": depths > 0, "confidence": out > 0})
    assert total["depth"] == pytest.approx(1 - 1 / (2 * H * W)) and total["confidence"] == pytest.approx(
        keep.mean()
    )
    assert per_view["confidence"] == pytest.approx([keep[0].mean(), keep[1].mean()])

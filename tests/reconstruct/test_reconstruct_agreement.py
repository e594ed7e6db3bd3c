"""Sparse-point agreement, the per-view alignment to the sparse points and the confidence filter on small
exact inputs."""

from __future__ import annotations

import numpy as np
import pytest

from equiperceiver.data.synthetic.camera_sampling import look_at
from equiperceiver.reconstruct.confidence import confidence_filter, kept_fractions
from equiperceiver.reconstruct.options import ReconstructOptions
from equiperceiver.reconstruct.view_alignment import align_views
from equiperceiver.scenes.agreement import (
    MIN_SPEARMAN,
    agreement_warnings,
    depth_at,
    sparse_agreement,
    view_agreement,
)
from equiperceiver.scenes.normalise import (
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


def _distorted(depths):
    """View 0 scaled by 1.3, view 1 affinely (0.5 d + 1), view 2 as it is."""
    return np.stack([1.3 * depths[0], 0.5 * depths[1] + 1.0, depths[2]]).astype(np.float32)


def test_per_view_alignment_undoes_each_views_scale_or_affine_error():
    depths, poses, points, observations = _scene()
    aligned, fits = align_views(_distorted(depths), poses, points, observations, "auto")
    assert [f.method for f in fits] == ["scale", "affine", "scale"]
    assert fits[0].scale == pytest.approx(1 / 1.3, rel=1e-6) and fits[0].shift == 0.0
    assert fits[1].scale == pytest.approx(2.0, rel=1e-5) and fits[1].shift == pytest.approx(-2.0, rel=1e-5)
    assert fits[2].scale == pytest.approx(1.0, rel=1e-6) and all(f.points == 40 for f in fits)
    np.testing.assert_allclose(aligned, depths, rtol=1e-5)
    # the affine fit was chosen on held-out points; a scale alone cannot undo view 1 (negative control)
    assert fits[1].heldout_error["affine"] < 1e-5 < fits[1].heldout_error["scale"]
    scaled, scale_fits = align_views(_distorted(depths), poses, points, observations, "scale")
    assert scale_fits[1].method == "scale" and np.median(np.abs(scaled[1] - depths[1]) / depths[1]) > 0.02
    np.testing.assert_allclose(scaled[[0, 2]], depths[[0, 2]], rtol=1e-5)
    unaligned, none = align_views(_distorted(depths), poses, points, observations, "global")
    np.testing.assert_array_equal(unaligned, _distorted(depths))
    assert {f.method for f in none} == {"none"}


def test_per_view_alignment_ignores_outliers_and_the_units():
    depths, poses, points, observations = _scene()
    moved = points.copy()
    index = observations[1][0]
    rng = np.random.default_rng(3)
    bad = rng.choice(index, size=8, replace=False)  # 20% of view 1's points moved off its depth
    moved[bad] += rng.normal(scale=1.0, size=(8, 3))
    aligned, fits = align_views(_distorted(depths), poses, moved, observations, "affine")
    np.testing.assert_allclose(aligned[1], depths[1], rtol=1e-4)
    # every length x 7: the same choices, slopes and relative depth; shifts in the new units
    big = poses.copy()
    big[:, :3, 3] *= 7.0
    big_aligned, big_fits = align_views(7.0 * _distorted(depths), big, 7.0 * moved, observations, "auto")
    small_aligned, small_fits = align_views(_distorted(depths), poses, moved, observations, "auto")
    assert [f.method for f in big_fits] == [f.method for f in small_fits]
    for b, s in zip(big_fits, small_fits):
        assert b.scale == pytest.approx(s.scale, rel=1e-6)
        assert b.shift == pytest.approx(7.0 * s.shift, rel=1e-6)
    np.testing.assert_allclose(big_aligned / 7.0, small_aligned, rtol=1e-5)


def test_per_view_alignment_keeps_views_without_enough_points_and_drops_non_positive_depth():
    depths, poses, points, observations = _scene()
    few = [(i[:10], xy[:10]) for i, xy in observations]
    aligned, fits = align_views(2.0 * depths, poses, points, few, "auto")
    assert {f.method for f in fits} == {"none"} and np.array_equal(aligned, 2.0 * depths)
    # view 1's fit is 2 d - 2: a depth of 0.8 there (no point observes it) would map below 0 and is dropped
    distorted = _distorted(depths)
    observed = set(map(tuple, np.floor(observations[1][1]).astype(int)[:, ::-1]))
    row, col = next((r, c) for r in range(H) for c in range(W) if (r, c) not in observed)
    distorted[1, row, col] = 0.8
    aligned, fits = align_views(distorted, poses, points, observations, "affine")
    assert fits[1].shift == pytest.approx(-2.0, rel=1e-5) and aligned[1, row, col] == 0.0
    assert (aligned >= 0).all() and (aligned > 0).sum() == distorted.size - 1
    with pytest.raises(ValueError, match="align: expected one of"):
        align_views(depths, poses, points, observations, "median")
    with pytest.raises(ValueError, match="align: expected one of"):
        ReconstructOptions(align="median")


def test_refined_depth_is_kept_unless_the_sparse_points_find_it_clearly_less_accurate():
    """Per view: a refined depth as accurate at the sparse points as the model's (view a, both exact up to
    scale) or more (view b) is kept; one that matched wrongly (view c: scrambled) gives way to the model's
    own depth; with fewer than REFINE_MIN_POINTS points (view d) the refined depth stays whatever the points
    say; one about as accurate in median-scaled abs_rel but ordering the points at random (view e, against a
    model depth that orders them exactly) gives way too."""
    from types import SimpleNamespace

    from equiperceiver.reconstruct.pipeline import (
        REFINE_MARGIN,
        REFINE_MIN_POINTS,
        REFINE_SLACK,
        _refined_or_model,
    )

    true, poses, points, observations = _scene(num_views=5)
    rng = np.random.default_rng(1)
    noisy = true * rng.uniform(0.8, 1.25, size=true.shape).astype(np.float32)
    scrambled = rng.permutation(true.reshape(-1)).reshape(true.shape)
    median = np.median(true[4])
    exaggerated = (true[4] / median) ** 2 * median  # orders the points exactly, doubles their log spread
    flat = median * rng.uniform(0.97, 1.03, size=true[4].shape).astype(np.float32)  # near, ordered at random
    refined = np.stack([true[0] * 1.01, true[1], scrambled[2], scrambled[3], flat])
    model = np.stack([true[0], noisy[1], true[2], true[3], exaggerated])
    index, xy = observations[3]
    few = REFINE_MIN_POINTS - 1
    observations[3] = (index[:few], xy[:few])
    loaded = SimpleNamespace(
        scene=SimpleNamespace(points_xyz=points, observations=observations),
        cam_from_world=poses,
        names=["a", "b", "c", "d", "e"],
    )
    chosen, report = _refined_or_model(refined, model, loaded)
    assert [report[n]["refined"] for n in "abcde"] == [True, True, False, True, False]
    np.testing.assert_array_equal(chosen[[0, 1, 3]], refined[[0, 1, 3]])
    np.testing.assert_array_equal(chosen[[2, 4]], model[[2, 4]])
    e = report["e"]  # the abs_rel alone would keep it: the ordering decides
    assert (
        e["abs_rel_median_scaled_refined"] <= REFINE_MARGIN * e["abs_rel_median_scaled_model"] + REFINE_SLACK
    )
    assert e["spearman_model"] == pytest.approx(1.0) and e["spearman_refined"] < 0.5
    c = report["c"]
    assert c["abs_rel_median_scaled_refined"] > REFINE_MARGIN * c["abs_rel_median_scaled_model"]


def test_sparse_depth_bounds_are_the_quantiles_of_each_views_point_depths():
    """What the refinement's search must also cover: per view the 2nd/98th percentiles of the z-depths of the
    sparse points it observes, None for a view with fewer than ``min_points``."""
    from equiperceiver.scenes.normalise import sparse_depth_bounds

    true, poses, points, observations = _scene(num_views=3)
    index, xy = observations[2]
    observations[2] = (index[:5], xy[:5])
    bounds = sparse_depth_bounds(poses, points, observations, min_points=20)
    for v in range(2):
        pu, pv = (observations[v][1] - 0.5).astype(int).T
        z = true[v][pv, pu].astype(np.float64)
        np.testing.assert_allclose(bounds[v], np.quantile(z, [0.02, 0.98]), rtol=1e-5)
    assert bounds[2] is None


def test_rank_correlation_is_spearmans():
    """The agreement's rank correlation equals ``scipy.stats.spearmanr`` (ties given mean ranks) on data
    with many ties, and is 1 for any increasing relation, where the values' own (Pearson) correlation is
    not."""
    from scipy.stats import spearmanr

    from equiperceiver.scenes.agreement import average_ranks, rank_correlation

    rng = np.random.default_rng(0)
    for n in (5, 100, 5000):
        a = rng.integers(0, 20, n).astype(float)
        b = a + rng.normal(0, 5, n)
        b[::3] = np.round(b[::3])
        assert rank_correlation(a, b) == pytest.approx(float(spearmanr(a, b)[0]), abs=1e-12)
    assert list(average_ranks(np.array([3.0, 1.0, 3.0, 2.0]))) == [3.5, 1.0, 3.5, 2.0]
    x = rng.uniform(0.1, 5, 200)
    assert rank_correlation(x, np.exp(3 * x)) == pytest.approx(1.0, abs=1e-12)
    assert np.corrcoef(x, np.exp(3 * x))[0, 1] < 0.9

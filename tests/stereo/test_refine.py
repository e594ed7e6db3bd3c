"""Classical refinement at the photo's resolution (equiperceiver/stereo): the fused ops equal the PyTorch
reference (bounds derived from float32 rounding), the refinement recovers a generated pair's depth from a
biased coarse one and falls back to it where nothing matches (negative control), a view's several partners
combine by the better half of their costs (a partner of noise is outvoted), and it depends on relative poses
only: the same output in a moved world frame, a different one when only one camera moves."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from equiperceiver.data.synthetic.dataset import SyntheticDataset
from equiperceiver.data.synthetic.generate import photo_synth_config
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.nn import kernels
from equiperceiver.stereo import matching
from equiperceiver.stereo.refine import (
    RefineOptions,
    coarse_bounds,
    cost_volume,
    fill_unreliable,
    grey,
    kept_partners,
    multi_view_costs,
    partner_pixels,
    plane_depths,
    push_pull,
    refine_pair,
    refine_views,
    relative_pose,
    weighted_quantiles,
)
from equiperceiver.testing import partner_shift

EPS32 = torch.finfo(torch.float32).eps


@pytest.fixture(scope="module")
def pair():
    """A generated photo-like pair at 96x128 (images, K, cam_from_world, GT depth, valid)."""
    data = SyntheticDataset(
        config=photo_synth_config(height=96, width=128), num_scenes=1, sets_per_scene=1, seed=424_242
    )
    v = data[0]
    gt = v.depth[:2].double()
    return v.images[:2], v.intrinsics[:2], v.cam_from_world[:2], gt, v.mask[:2] & (gt > 0.25) & (gt < 10)


@pytest.fixture(scope="module")
def four_views():
    """Four generated photo-like views of one scene at 96x128 (images, K, cam_from_world, GT depth, valid)."""
    data = SyntheticDataset(
        config=photo_synth_config(height=96, width=128, num_extra_views=2),
        num_scenes=1,
        sets_per_scene=1,
        seed=424_242,
    )
    v = data[0]
    gt = v.depth.double()
    return v.images, v.intrinsics, v.cam_from_world, gt, v.mask & (gt > 0.25) & (gt < 10)


def _volume_inputs(pair):
    images, K, cam_from_world, gt, _ = pair
    src_from_ref = relative_pose(cam_from_world[0], cam_from_world[1])
    depths = plane_depths(gt[0].float(), K[0], K[1], src_from_ref, images.shape[-2:], RefineOptions())
    return images, K, src_from_ref, depths


@pytest.mark.parametrize(
    "window, crop",
    [
        (5, (0, 0, 96, 128)),
        (11, (0, 0, 96, 128)),
        (3, (0, 0, 90, 121)),
        (9, (0, 0, 90, 121)),
        (17, (0, 0, 90, 121)),
        (5, (64, 100, 4, 3)),
    ],
)
def test_fused_costs_meet_the_float32_bound(ops, pair, window, crop):
    """Both the float32 reference and the fused op are within a bound of the float64 reference: 8 times the
    float64 result's spread when every input (images, geometry) is perturbed by a relative float32 epsilon,
    plus ``16 eps32 kappa`` for the ZNCC's own arithmetic (its conditioning ``kappa = (mean|r w| +
    |mu_r mu_w|) / (sd_r sd_w) + mean(w^2) / sd_w^2 + mean(r^2) / sd_r^2``: the covariance's and the
    variances' cancellations). Pixels next to the texture threshold (where a rounding flips the cost to 0.5)
    are left out. Windows 3 to 17 (the fused op's fixed-radius row sums and its general loop), a reference
    image whose rows and columns are no multiple of the fused op's tiles and one smaller than the window
    (``crop``: top, left, height, width of the reference view, its ``K`` shifted to match; the partner
    whole)."""
    images, K, src_from_ref, depths = _volume_inputs(pair)
    top, left, h, w = crop
    ref, src = grey(images[0])[top : top + h, left : left + w], grey(images[1])
    K_ref = K[0].double().clone()
    K_ref[:2, 2] -= torch.tensor([left, top], dtype=torch.float64)
    inputs = [ref, src, *partner_pixels(K_ref, K[1], src_from_ref, h, w), depths]
    inputs = [x.float() for x in inputs]
    exact = matching.zncc_costs_reference(*(x.double() for x in inputs), window, 0.01)
    gen = torch.Generator().manual_seed(1)
    spread = torch.zeros_like(exact)
    for _ in range(3):
        moved = [
            x.double() * (1 + EPS32 * (2 * torch.rand(x.shape, generator=gen, dtype=torch.float64) - 1))
            for x in inputs
        ]
        spread = torch.maximum(spread, (matching.zncc_costs_reference(*moved, window, 0.01) - exact).abs())
    box = lambda x: matching._box(x, window)  # noqa: E731
    r64, s64, dirs, tr, d64 = (x.double() for x in inputs)
    mu_r = box(r64[None])[0]
    sd_r = (box(r64[None] ** 2)[0] - mu_r**2).clamp_min(0).sqrt()
    kappa = torch.empty_like(exact)
    near_threshold = torch.zeros_like(exact, dtype=torch.bool)  # a patch's sd within 1% of min_texture
    for k, d in enumerate(d64):
        a, b, c = (dirs[i] * d + tr[i] for i in range(3))
        warped = matching.sample_bilinear(s64[None], (a / c).reshape(1, h, w), (b / c).reshape(1, h, w))[:, 0]
        mu_w = box(warped)[0]
        sd_w = (box(warped**2)[0] - mu_w**2).clamp_min(0).sqrt()
        m2_w, m2_r = box(warped**2)[0], box(r64[None] ** 2)[0]
        near_threshold[..., k] = ((sd_w / 0.01 - 1).abs() < 0.01) | ((sd_r / 0.01 - 1).abs() < 0.01)
        kappa[..., k] = (box((warped * r64).abs())[0] + (mu_r * mu_w).abs()) / (sd_r * sd_w + 1e-12) + (
            m2_w / (sd_w**2 + 1e-12) + m2_r / (sd_r**2 + 1e-12)
        )
    decided = (exact != 0.5) & ~near_threshold & (spread < 0.01)
    bound = 8 * spread + 16 * EPS32 * kappa
    ref, src, directions, translation, depths = inputs
    fused = torch.ops.equiperceiver.plane_sweep_zncc(
        ref, [src], [directions], [translation], depths, window, 0.01, 1
    )
    reference = matching.zncc_costs_reference(*inputs, window, 0.01)
    for name, got in (("reference", reference), ("fused", fused)):
        err = (got.double() - exact).abs()
        worst = torch.where(decided, err / bound, torch.zeros_like(err)).argmax()
        where = [int(i) for i in torch.unravel_index(worst, err.shape)]
        assert (err[decided] <= bound[decided]).all(), (
            name,
            float((err / bound).flatten()[worst]),
            where,
            float(err.flatten()[worst]),
            float(spread.flatten()[worst]),
            float(kappa.flatten()[worst]),
            float(exact.flatten()[worst]),
        )
    assert decided.float().mean() > 0.15  # the textured, seen part of the volume
    assert not torch.equal(fused, torch.full_like(fused, 0.5))


def test_fused_aggregation_and_winner_equal_the_reference(ops, pair):
    images, K, src_from_ref, depths = _volume_inputs(pair)
    costs = cost_volume(grey(images[0]), grey(images[1]), K[0], K[1], src_from_ref, depths, RefineOptions())
    fused = torch.ops.equiperceiver.sgm_aggregate(costs, 0.03, 0.25)
    exact = matching.aggregate_reference(costs.double(), 0.03, 0.25)
    # each path step adds one cost and rounds values bounded by the path's largest: a relative float32 epsilon
    # per step, over at most H + W steps of the 4 paths
    bound = 4 * (costs.shape[0] + costs.shape[1]) * EPS32 * exact.abs().max()
    assert (fused.double() - exact).abs().max() <= bound
    assert (matching.aggregate_reference(costs, 0.03, 0.25).double() - exact).abs().max() <= bound
    depth, ratio = torch.ops.equiperceiver.sgm_winner(fused, (1.0 / depths).float(), 0.03)
    ref_depth, ref_ratio = matching.winner_reference(fused, depths.float(), 0.03)
    assert torch.allclose(depth, ref_depth, rtol=64 * EPS32)
    assert torch.allclose(ratio, ref_ratio, rtol=4 * EPS32)
    assert ratio.min() < 0.9 and ratio.max() <= 1.0


def _abs_rel(depth, gt, valid):
    return float(((depth.double() - gt).abs() / gt)[valid].mean())


def test_refinement_recovers_depth_from_a_biased_coarse_one(pair):
    """A coarse depth 1.3x too far and blurred to the model's matching grid (4x4 blocks of 96x128's quarter):
    the refined depth's abs_rel is at most half the coarse one's. Negative control: with the partner image
    replaced by noise nothing matches, so the output stays the coarse depth rescaled (no gain)."""
    images, K, cam_from_world, gt, valid = pair
    coarse = torch.nn.functional.avg_pool2d(gt[:, None].float() * 1.3, 16)
    coarse = torch.nn.functional.interpolate(coarse, size=gt.shape[-2:], mode="bilinear")[:, 0]
    refined, weight = refine_pair(images, K, cam_from_world, coarse)
    reliable = weight > 0.5
    before, after = _abs_rel(coarse, gt, valid), _abs_rel(refined, gt, valid)
    print(f"abs_rel coarse {before:.3f}, refined {after:.3f}, reliable {reliable.float().mean():.2f}")
    assert after <= 0.5 * before
    noise = images.clone()
    noise[1] = torch.rand(noise[1].shape, generator=torch.Generator().manual_seed(0))
    blind, blind_weight = refine_pair(noise, K, cam_from_world, coarse)
    print(f"noise partner: reliable {(blind_weight > 0.5).float().mean():.3f}")
    assert (blind_weight > 0.5).float().mean() < 0.2 * reliable.float().mean()
    assert _abs_rel(blind, gt, valid) > 0.8 * before


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_refinement_depends_on_relative_poses_only(pair, dtype):
    """Moving the world frame (both cameras by one SE(3)) leaves the refined depth as it is: to 1e-10 in
    float64 (the reliability weights are continuous in the costs, so a rounding-sized change moves little);
    in float32, where the moved poses themselves round, the median pixel by under 1000 eps32 and no pixel's
    match by more than one plane (``plane_step_px`` of epipolar motion: where two planes' costs tie, a
    rounding can flip the winner to its neighbour). Moving one camera changes it (negative control)."""
    images, K, cam_from_world, gt, valid = pair
    images, cam_from_world = images.to(dtype), cam_from_world.double()
    # float32: the largest moves sit at depth edges, where the consistency weight interpolates between
    # two depths and a rounding-sized change of either weight moves it
    coarse = (gt * 1.2).to(dtype)
    refined, _ = refine_pair(images, K.double(), cam_from_world.to(dtype), coarse)
    g = random_se3(1, generator=torch.Generator().manual_seed(3), dtype=torch.float64)[0]
    moved = cam_from_world @ torch.linalg.inv(g)
    again, _ = refine_pair(images, K.double(), moved.to(dtype), coarse)
    change = ((again - refined).abs() / refined)[valid]
    print(f"{dtype}: world-frame change median {float(change.median()):.1e}, max {float(change.max()):.1e}")
    if dtype == torch.float64:
        assert change.max() <= 1e-10, float(change.max())
    else:
        shift = partner_shift(again, refined, K, cam_from_world)
        print(f"float32: largest move of a match in the partner {shift:.2f} px")
        assert shift <= RefineOptions().plane_step_px, shift
    # float32 median: the moved poses round at eps32 relative to their translations (up to ~10x the baseline
    # here), and the costs' changes reach the weights through ramps ~20-50x steeper: ~1000 eps32
    assert float(change.median()) <= (1e-12 if dtype == torch.float64 else 1000 * EPS32)
    one = cam_from_world.clone()
    one[1] = moved[1]  # the partner alone moves
    other, _ = refine_pair(images, K.double(), one.to(dtype), coarse)
    assert ((other - refined).abs() / refined)[valid].median() > 0.01
    assert partner_shift(other, refined, K, cam_from_world) > RefineOptions().plane_step_px


def test_snapped_planes_do_not_follow_small_changes_of_the_coarse_depth(pair):
    images, K, cam_from_world, gt, _ = pair
    src_from_ref = relative_pose(cam_from_world[0], cam_from_world[1])
    a = plane_depths(gt[0].float(), K[0], K[1], src_from_ref, images.shape[-2:], RefineOptions())
    b = plane_depths(gt[0].float() * (1 + 1e-5), K[0], K[1], src_from_ref, images.shape[-2:], RefineOptions())
    c = plane_depths(gt[0].float() * 1.1, K[0], K[1], src_from_ref, images.shape[-2:], RefineOptions())
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="window"):
        RefineOptions(window=4)
    with pytest.raises(ValueError, match="p1"):
        RefineOptions(p1=0.5, p2=0.1)


def test_push_pull_keeps_known_values_and_spreads_them():
    """Pixels of weight 1 keep their value; the unknown pixels beside each known region take about its
    value, not the mean of both, and every filled value is a weighted mean of the known ones."""
    value = torch.zeros(64, 96, dtype=torch.float64)
    weight = torch.zeros_like(value)
    value[:, :8], weight[:, :8] = 1.0, 1.0  # known at the left edge: 1
    value[:, -8:], weight[:, -8:] = 3.0, 1.0  # known at the right edge: 3
    filled = push_pull(value, weight)
    assert torch.equal(filled[weight == 1], value[weight == 1])
    assert abs(float(filled[:, 12].mean()) - 1.0) < 0.3 and abs(float(filled[:, -13].mean()) - 3.0) < 0.3
    assert float(filled.min()) >= 1.0 - 1e-12 and float(filled.max()) <= 3.0 + 1e-12  # a weighted mean


def test_fill_takes_the_scale_of_the_matches_nearby():
    """A model depth 1.5x too far on the left half and 0.8x on the right, matched (weight 1) in a strip near
    each edge: the 16 unmatched columns beside each strip are within 10% of the truth, the unmatched pixels
    on average within 15% (the ratio is interpolated smoothly between the strips). Negative control: one
    scale for the whole image (the matched pixels' geometric mean ratio) is >= 25% off beside both strips
    and twice as far off on average."""
    gt = torch.full((64, 128), 2.0, dtype=torch.float64)
    model = gt.clone()
    model[:, :64] *= 1.5
    model[:, 64:] *= 0.8
    weight = torch.zeros_like(gt)
    weight[:, 4:12] = 1.0
    weight[:, 116:124] = 1.0
    filled = fill_unreliable(gt, weight, model)  # the refined depth equals the truth where matched
    beside = torch.zeros_like(weight, dtype=torch.bool)
    beside[:, 12:28] = True
    beside[:, 100:116] = True
    error = (filled - gt).abs() / gt
    assert float(error[beside].max()) < 0.1 and float(error[weight == 0].mean()) < 0.15
    one_scale = model * torch.exp(torch.log(gt / model)[weight > 0].mean())
    control = (one_scale - gt).abs() / gt
    assert float(control[beside].min()) > 0.25
    assert float(control[weight == 0].mean()) > 2 * float(error[weight == 0].mean())


@pytest.mark.parametrize("factor", [2.5, 0.4], ids=["2.5x too near", "2.5x too far"])
def test_bounds_set_the_search_where_the_model_misses(pair, factor):
    """A coarse depth 2.5x too near or too far (as a model's scale can be on photos unlike its training
    data): its planes (``range_factor`` 1.6 around it) miss most of the true depths; with ``bounds`` = the
    true depths' 2nd-98th percentiles (what reconstruct takes from the view's sparse points) the planes lie
    about them instead (covering them, within ``range_factor`` and one snapping step of them) and the refined
    depth's median-scaled abs_rel is lower by at least a tenth (with a 5x5 window, as suits a 96x128 image:
    the default 11 is meant for photos); bad bounds are refused."""
    images, K, cam_from_world, gt, valid = pair
    coarse = torch.nn.functional.avg_pool2d(gt[:, None].float() / factor, 16)
    coarse = torch.nn.functional.interpolate(coarse, size=gt.shape[-2:], mode="bilinear")[:, 0]
    levels = torch.tensor([0.02, 0.98]).double()
    bounds = [tuple(float(q) for q in torch.quantile(gt[v][valid[v]], levels)) for v in range(2)]
    src_from_ref = relative_pose(cam_from_world[0], cam_from_world[1])
    size, options = images.shape[-2:], RefineOptions(window=5, coarse_side=0)  # given bounds only
    planes = plane_depths(coarse[0], K[0], K[1], src_from_ref, size, options, bounds[0])
    own = plane_depths(coarse[0], K[0], K[1], src_from_ref, size, options)
    near, far = bounds[0]
    assert float(planes.min()) <= near and float(planes.max()) >= far
    snap = 1.006  # one step of the plane grid, and a margin
    assert near / options.range_factor / snap <= float(planes.min())
    assert float(planes.max()) <= far * options.range_factor * snap
    assert float(own.max()) < far if factor > 1 else float(own.min()) > near

    def scaled_error(depth):
        d, g = depth.double()[valid], gt[valid]
        return float(((d * g.median() / d.median() - g).abs() / g).mean())

    without, _ = refine_pair(images, K, cam_from_world, coarse, options)
    found, _ = refine_pair(images, K, cam_from_world, coarse, options, bounds=bounds)
    print(
        f"median-scaled abs_rel: without bounds {scaled_error(without):.3f}, with {scaled_error(found):.3f}"
    )
    assert scaled_error(found) <= 0.9 * scaled_error(without)
    with pytest.raises(ValueError, match=r"refine: bounds: expected 0 < near <= far"):
        plane_depths(coarse[0], K[0], K[1], src_from_ref, size, options, (2.0, 1.0))


def _biased(gt, factor):
    """A smooth coarse depth ``factor`` x too near (``gt / factor``, 16-pixel blocks, bilinear)."""
    coarse = torch.nn.functional.avg_pool2d(gt[:, None].float() / factor, 16)
    return torch.nn.functional.interpolate(coarse, size=gt.shape[-2:], mode="bilinear")[:, 0]


@pytest.mark.parametrize("factor", [2.5, 0.4])
def test_coarse_bounds_widen_the_search_without_given_bounds(pair, factor):
    """Without bounds (the API without sparse points), a coarse depth 2.5x too near or too far: the coarse
    sweep over ``coarse_range_factor`` about it finds where the views match, and the fine sweep that also
    covers those depths has a median-scaled abs_rel lower by at least a tenth than with the model's range
    alone (``coarse_side=0``, the negative control; measured 0.82x and 0.64x on this pair, whose 128 pixels
    the default ``coarse_side`` keeps). The coarse bounds lie inside the true depths' 1st-99th percentiles
    widened by the sweep's plane spacing."""
    images, K, cam_from_world, gt, valid = pair
    coarse = _biased(gt, factor)
    on = RefineOptions(window=5)
    off = replace(on, coarse_side=0)

    def scaled_error(depth):
        d, g = depth.double()[valid], gt[valid]
        return float(((d * g.median() / d.median() - g).abs() / g).mean())

    found, _ = refine_pair(images, K, cam_from_world, coarse, on)
    without, _ = refine_pair(images, K, cam_from_world, coarse, off)
    print(
        f"median-scaled abs_rel: model range {scaled_error(without):.3f}, "
        f"with coarse bounds {scaled_error(found):.3f}"
    )
    assert scaled_error(found) <= 0.9 * scaled_error(without)
    bounds = coarse_bounds(images, K, cam_from_world, coarse, [[1], [0]], on)
    for v, (near, far) in enumerate(bounds):
        lo, hi = (float(q) for q in torch.quantile(gt[v][valid[v]], torch.tensor([0.01, 0.99]).double()))
        assert lo / 1.5 <= near < far <= hi * 1.5


def test_coarse_bounds_shrink_the_images_and_yield_to_given_bounds(pair):
    """At a ``coarse_side`` below the image's longer side the coarse sweep runs on shrunk images (with the
    intrinsics scaled) and its bounds are ordered and near the truth's range; a view without partners gets
    none; a view with given bounds is refined exactly as without the coarse sweep (it does not run for it);
    the refinement is then unchanged where the model's own range already covers the truth (a model of the
    right scale); options out of range are refused."""
    images, K, cam_from_world, gt, valid = pair
    options = RefineOptions(window=5, coarse_side=64)  # 96x128 -> 48x64
    bounds = coarse_bounds(images, K, cam_from_world, _biased(gt, 1.0), [[1], [0]], options)
    for v, (near, far) in enumerate(bounds):
        lo, hi = (float(q) for q in torch.quantile(gt[v][valid[v]], torch.tensor([0.01, 0.99]).double()))
        assert lo / 1.5 <= near < far <= hi * 1.5
    assert coarse_bounds(images, K, cam_from_world, _biased(gt, 1.0), [[1], []], options)[1] is None
    given = [(0.5, 5.0), (0.5, 5.0)]
    with_coarse = refine_pair(images, K, cam_from_world, _biased(gt, 2.5), options, bounds=given)
    no_coarse = refine_pair(
        images, K, cam_from_world, _biased(gt, 2.5), replace(options, coarse_side=0), given
    )
    assert all(torch.equal(a, b) for a, b in zip(with_coarse, no_coarse))
    for bad in ({"coarse_side": 8}, {"coarse_range_factor": 1.2}):
        with pytest.raises(ValueError, match=f"invalid {next(iter(bad))}"):
            RefineOptions(**bad)


def test_weighted_quantiles_follow_the_weights_continuously():
    """Equal weights give the ordinary quantiles to within one value's spacing; a value of weight 0 counts
    for nothing; a small change of the weights moves the quantiles by about as little."""
    gen = torch.Generator().manual_seed(3)
    values = torch.rand(2000, generator=gen, dtype=torch.float64) * 10
    weights = torch.ones_like(values)
    got = weighted_quantiles(values, weights, (0.02, 0.5, 0.98))
    expected = torch.quantile(values, torch.tensor([0.02, 0.5, 0.98]).double())
    assert all(abs(g - float(e)) < 0.05 for g, e in zip(got, expected))
    outliers = torch.cat([values, torch.full((500,), 1e6, dtype=torch.float64)])
    ignored = weighted_quantiles(
        outliers, torch.cat([weights, torch.zeros(500, dtype=torch.float64)]), (0.98,)
    )
    assert ignored == weighted_quantiles(values, weights, (0.98,))
    nudged = weights + 1e-9 * torch.rand(2000, generator=gen, dtype=torch.float64)
    moved = weighted_quantiles(values, nudged, (0.02, 0.5, 0.98))
    assert max(abs(a - b) for a, b in zip(got, moved)) < 1e-6


def test_multi_view_costs_average_the_better_half_in_any_order(four_views):
    """A view against three partners: per pixel and plane the mean of the two lowest of the three partners'
    own cost volumes (the highest, e.g. a partner that does not see the point or a false match's odd one out,
    left out), the same for the partners in any order."""
    images, K, cam_from_world, gt, _ = four_views
    options = RefineOptions()
    poses = [relative_pose(cam_from_world[0], cam_from_world[j]) for j in (1, 2, 3)]
    depths = plane_depths(gt[0].float(), K[0], K[1], poses[0], images.shape[-2:], options)
    ref, partners = grey(images[0]), [grey(images[j]) for j in (1, 2, 3)]
    own = torch.stack(
        [
            cost_volume(ref, src, K[0], K[j], pose, depths, options)
            for j, src, pose in zip((1, 2, 3), partners, poses)
        ]
    )
    lowest = own.sort(dim=0).values
    assert kept_partners(3) == 2 and [kept_partners(n) for n in (1, 2, 4)] == [1, 1, 2]
    expected = (lowest[0] + lowest[1]) / 2
    for order in ((0, 1, 2), (2, 0, 1), (1, 2, 0)):
        got = multi_view_costs(
            ref,
            [partners[k] for k in order],
            K[0],
            K[[k + 1 for k in order]],
            [poses[k] for k in order],
            depths,
            options,
        )
        torch.testing.assert_close(got, expected, rtol=0, atol=2 * EPS32)
    assert (lowest[2] - lowest[0]).mean() > 0.05  # the partners do differ


@pytest.mark.parametrize("partners, keep", [(3, 2), (5, 3), (2, 1), (2, 5)])
def test_the_fused_multi_view_op_equals_the_partner_by_partner_reference(four_views, partners, keep):
    """The fused op over several partners (one pass, one volume) gives, to the bit, what the reference does
    with each partner's own fused volume: the sorted insertion and the ascending sum of
    :func:`matching.lowest_mean_reference` (a partner repeated, so there are ties; keep above the partners
    keeps them all). Negative control: the mean of the ``keep`` partners given first differs."""
    if not kernels.available():
        pytest.skip("fused kernels not built here")
    images, K, cam_from_world, gt, _ = four_views
    options = RefineOptions(window=5)
    views = [1, 2, 3, 1, 2][:partners]
    poses = [relative_pose(cam_from_world[0], cam_from_world[j]) for j in views]
    depths = plane_depths(gt[0].float(), K[0], K[1], poses[0], images.shape[-2:], options).float()
    ref = grey(images[0])
    srcs = [grey(images[j]) for j in views]
    pixels = [partner_pixels(K[0], K[j], pose, *ref.shape) for j, pose in zip(views, poses)]
    dirs, trans = [d.float() for d, _ in pixels], [t.float() for _, t in pixels]
    fused = torch.ops.equiperceiver.plane_sweep_zncc(ref, srcs, dirs, trans, depths, 5, 0.01, keep)
    own = [
        torch.ops.equiperceiver.plane_sweep_zncc(ref, [s], [d], [t], depths, 5, 0.01, 1)
        for s, d, t in zip(srcs, dirs, trans)
    ]
    first = torch.stack(own[:keep]).mean(dim=0)
    expected = matching.lowest_mean_reference([v.clone() for v in own], keep)
    assert torch.equal(fused, expected)
    if keep < partners:
        assert (fused - first).abs().max() > 0.05
    with pytest.raises(RuntimeError, match="expected keep >= 1"):
        torch.ops.equiperceiver.plane_sweep_zncc(ref, srcs, dirs, trans, depths, 5, 0.01, 0)
    with pytest.raises(RuntimeError, match="expected one or more partners"):
        torch.ops.equiperceiver.plane_sweep_zncc(ref, srcs, dirs[:1], trans, depths, 5, 0.01, 1)


def test_a_partner_of_noise_is_outvoted(four_views):
    """View 0 against views 1, 2 and a partner of noise: about as accurate at its matched pixels as against
    views 1 and 2 alone (the noise's costs are the highest of three and left out), and most of them matched
    (measured 0.83x: where only one of views 1, 2 sees the point, the noise's cost is kept); against the
    noise alone nothing matches (the control)."""
    images, K, cam_from_world, gt, valid = four_views
    noisy = images.clone()
    noisy[3] = torch.rand(noisy[3].shape, generator=torch.Generator().manual_seed(0))
    coarse = (gt * 1.2).float()
    clean, w_clean = refine_views(noisy, K, cam_from_world, coarse, [[1, 2], [0, 2], [0, 1], []])
    mixed, w_mixed = refine_views(noisy, K, cam_from_world, coarse, [[1, 2, 3], [0, 2], [0, 1], []])
    _, w_blind = refine_views(noisy, K, cam_from_world, coarse, [[3], [], [], [0]])

    def matched_error(depth, weight):
        m = (weight[0] > 0.5) & valid[0]
        return float(((depth[0].double() - gt[0]).abs() / gt[0])[m].mean()), float(m.float().mean())

    (e_clean, n_clean), (e_mixed, n_mixed) = matched_error(clean, w_clean), matched_error(mixed, w_mixed)
    print(
        f"matched abs_rel: partners 1, 2 {e_clean:.4f} ({n_clean:.2f}), with noise {e_mixed:.4f} "
        f"({n_mixed:.2f})"
    )
    assert e_mixed <= 1.25 * e_clean and n_mixed >= 0.7 * n_clean
    assert float((w_blind[0] > 0.5).float().mean()) < 0.2 * n_clean


@pytest.mark.parametrize("coarse_side", [160, 48])
def test_multi_view_refinement_depends_on_relative_poses_only(four_views, coarse_side):
    """Three views each against the other two (float64), with the coarse sweep at the images' size (160)
    and on shrunk images (48): moving the world frame leaves every view's refined depth and match weight as
    they are to 1e-10; moving one camera changes them (negative control)."""
    images, K, cam_from_world, gt, valid = four_views
    images, K, poses = images[:3].double(), K[:3].double(), cam_from_world[:3].double()
    partners = [[1, 2], [0, 2], [0, 1]]
    coarse = gt[:3] * 1.2
    options = RefineOptions(coarse_side=coarse_side)
    refined, weight = refine_views(images, K, poses, coarse, partners, options)
    g = random_se3(1, generator=torch.Generator().manual_seed(3), dtype=torch.float64)[0]
    again, again_weight = refine_views(images, K, poses @ torch.linalg.inv(g), coarse, partners, options)
    change = ((again - refined).abs() / refined)[valid[:3]]
    assert change.max() <= 1e-10, float(change.max())
    # the weight (in the confidence) too, to the depth's bound times its steepest ramp: the agreement's, of
    # slope 1 / consistency in the relative depth
    moved = float((again_weight - weight).abs().max())
    assert moved <= 1e-10 / options.consistency, moved
    one = poses.clone()
    one[2] = (poses @ torch.linalg.inv(g))[2]
    other, other_weight = refine_views(images, K, one, coarse, partners, options)
    assert ((other - refined).abs() / refined)[valid[:3]].median() > 0.01
    assert (other_weight - weight).abs().max() > 0.1


def test_refine_views_names_bad_partners(four_views):
    images, K, cam_from_world, gt, _ = four_views
    with pytest.raises(ValueError, match=r"partners\[1\] = \[1\]: expected other views' indices in \[0, 4\)"):
        refine_views(images, K, cam_from_world, gt.float(), [[1], [1], [], []])
    with pytest.raises(ValueError, match="expected partners for each of the 4 views, got 2"):
        refine_views(images, K, cam_from_world, gt.float(), [[1], [0]])

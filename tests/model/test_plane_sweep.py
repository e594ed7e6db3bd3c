"""Plane-sweep costs: the mean and best pairwise similarity, their invariance, and the best pair itself."""

import itertools

import torch
import torch.nn.functional as F

from equiperceiver.geometry.se3 import cam_from_world_in_new_world, random_se3
from equiperceiver.model.matching import MatchingContext, PlaneSweepCost, best_pair
from equiperceiver.testing import random_views_and_queries


def _context_and_rays(views: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    v, q = random_views_and_queries(
        views=views, height=16, width=20, query_stride=4, dtype=torch.float64, generator=gen
    )
    features = F.normalize(torch.randn(1, views, 8, 4, 5, generator=gen, dtype=torch.float64), dim=2)
    context = MatchingContext(features, v.intrinsics, v.cam_from_world, (16, 20))
    return context, q.origins, q.directions


def test_best_pair_is_the_largest_similarity_over_pairs_that_see_the_point():
    gen = torch.Generator().manual_seed(0)
    sampled = F.normalize(torch.randn(2, 4, 6, 5, 3, generator=gen), dim=2)
    inside = torch.rand(2, 4, 5, 3, generator=gen) > 0.4
    got = best_pair(sampled, inside)
    for b, q, k in itertools.product(range(2), range(5), range(3)):
        sims = [
            float((sampled[b, i, :, q, k] * sampled[b, j, :, q, k]).sum())
            for i, j in itertools.combinations(range(4), 2)
            if inside[b, i, q, k] and inside[b, j, q, k]
        ]
        assert abs(float(got[b, q, k]) - (max(sims) if sims else 0.0)) < 1e-6


def test_pair_max_adds_the_best_pair_and_equals_the_mean_with_two_views():
    context, origins, directions = _context_and_rays(2)
    plain = PlaneSweepCost(hypotheses=6, min_depth=0.5, max_depth=5.0)
    both = PlaneSweepCost(hypotheses=6, min_depth=0.5, max_depth=5.0, pair_max=True)
    assert both.out_dim == 18 and plain.out_dim == 12
    a, b = plain(context, origins, directions), both(context, origins, directions)
    assert torch.equal(b[..., :12], a)  # the first 2K features are unchanged
    seen_by_both = a[..., 6:12] == 1.0
    assert seen_by_both.any()
    # one pair: its similarity is the mean similarity
    assert torch.allclose(b[..., 12:][seen_by_both], a[..., :6][seen_by_both], atol=1e-12)


def test_pair_max_is_invariant_to_the_world_frame_and_not_to_moving_only_the_rays():
    context, origins, directions = _context_and_rays(3, seed=1)
    cost = PlaneSweepCost(hypotheses=8, min_depth=0.5, max_depth=5.0, pair_max=True)
    base = cost(context, origins, directions)
    assert (base[..., 16:] != base[..., :8]).any()  # with three views best and mean differ
    g = random_se3(1, translation_scale=2.0, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    rot, trans = g[:, :3, :3], g[:, :3, 3]
    moved_origins = origins @ rot.transpose(-1, -2) + trans[:, None]
    moved_directions = directions @ rot.transpose(-1, -2)
    moved = MatchingContext(
        context.features,
        context.intrinsics,
        cam_from_world_in_new_world(context.cam_from_world, g),
        context.image_size,
    )
    assert (cost(moved, moved_origins, moved_directions) - base).abs().max() < 1e-9
    # negative control: the rays moved, the cameras not
    assert (cost(context, moved_origins, moved_directions) - base).abs().max() > 1e-2

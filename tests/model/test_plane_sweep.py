"""Plane-sweep costs: the pairwise form, the sum-of-squares form and a per-pair reference agree; a view's
share fades continuously where a sample leaves its image; chunked inference equals one pass; the fused
float32 op meets a derived bound."""

import pytest
import torch
import torch.nn.functional as F

from equiperceiver.model.matching import MatchingContext, PlaneSweepCost
from equiperceiver.testing import random_views_and_queries


def _setup(views: int, gen):
    posed, queries = random_views_and_queries(
        batch=2, views=views, height=48, width=64, query_stride=4, generator=gen
    )
    feats = F.normalize(torch.randn(2, views, 8, 12, 16, generator=gen, dtype=posed.images.dtype), dim=2)
    return MatchingContext(feats, posed.intrinsics, posed.cam_from_world, (48, 64)), queries


def _reference(cost: PlaneSweepCost, context: MatchingContext, origins, directions) -> torch.Tensor:
    """Every view sampled on its own, with its share of the point: the bilinear weight of its sample on the
    feature map (grid_sample of a map of ones); the cost is the share-weighted mean over pairs of views."""
    b, q, _ = origins.shape
    v = context.features.shape[1]
    points = origins[:, :, None] + cost.depths[None, None, :, None] * directions[:, :, None]  # (B, Q, K, 3)
    samples, shares = [], []
    for i in range(v):
        cam = (
            points @ context.cam_from_world[:, i, None, :3, :3].transpose(-1, -2)
            + context.cam_from_world[:, i, None, None, :3, 3]
        )
        pix = cam @ context.intrinsics[:, i, None].transpose(-1, -2)
        z = cam[..., 2]
        uv = pix[..., :2] / z.clamp_min(1e-6)[..., None]
        grid = uv / torch.tensor([64 / 2.0, 48 / 2.0], dtype=uv.dtype) - 1.0
        kw = dict(mode="bilinear", padding_mode="zeros", align_corners=False)
        ones = torch.ones_like(context.features[:, i, :1])
        share = F.grid_sample(ones, grid, **kw)[:, 0] * (z > 1e-6)  # (B, Q, K)
        samples.append(F.grid_sample(context.features[:, i], grid, **kw) * (z > 1e-6)[:, None])
        shares.append(share)
    total = torch.zeros(b, q, cost.depths.numel(), dtype=origins.dtype)
    weight = torch.zeros_like(total)
    for i in range(v):
        for j in range(i + 1, v):
            total = total + (samples[i] * samples[j]).sum(1)
            weight = weight + shares[i] * shares[j]
    return torch.cat([total / weight.clamp_min(1.0), torch.stack(shares).sum(0) / v], dim=-1)


@pytest.mark.parametrize("views", [2, 3, 4])
def test_costs_match_the_per_pair_reference(float64, views):
    gen = torch.Generator().manual_seed(views)
    context, queries = _setup(views, gen)
    cost = PlaneSweepCost(hypotheses=6, min_depth=0.5, max_depth=6.0)
    expected = _reference(cost, context, queries.origins, queries.directions)
    got = cost(context, queries.origins, queries.directions)
    assert expected[..., :6].abs().max() > 0.05  # the test sees real overlap
    share = expected[..., 6:] * views
    assert ((share % 1 > 0.01) & (share % 1 < 0.99)).any()  # and samples on the border strips
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
    cost.PAIRWISE_VIEWS = 0  # the sum-of-squares form
    torch.testing.assert_close(
        cost(context, queries.origins, queries.directions), expected, rtol=0, atol=1e-12
    )


def test_chunked_inference_equals_one_pass(float64):
    gen = torch.Generator().manual_seed(7)
    context, queries = _setup(2, gen)
    whole = PlaneSweepCost(hypotheses=5, min_depth=0.5, max_depth=6.0, inference_chunk=10**9)
    chunked = PlaneSweepCost(hypotheses=5, min_depth=0.5, max_depth=6.0, inference_chunk=7)
    with torch.no_grad():
        a = whole(context, queries.origins, queries.directions)
        b = chunked(context, queries.origins, queries.directions)
    assert queries.num_queries > 7
    torch.testing.assert_close(a, b, rtol=0, atol=1e-14)


EPS32 = torch.finfo(torch.float32).eps


@pytest.mark.parametrize("views", [2, 3])
def test_fused_op_meets_the_float32_bound(ops, views):
    """Without a gradient, float32 takes the fused op (``nn/kernels/matching.cpp``). It and the float32
    PyTorch code are both within a bound of the float64 result: 8 times that result's spread when every
    input (features, poses, intrinsics, rays) is perturbed by a relative float32 epsilon (how far rounding
    the inputs alone moves it: large where a sample crosses a feature edge), plus
    ``2 C eps32`` for the dot products of C-channel unit features. Negative control: the fused op on
    features rounded to bfloat16 exceeds the bound."""
    gen = torch.Generator().manual_seed(10 + views)
    context, queries = _setup(views, gen)
    cost = PlaneSweepCost(hypotheses=8, min_depth=0.5, max_depth=6.0)
    fields = [
        context.features,
        context.intrinsics,
        context.cam_from_world,
        queries.origins,
        queries.directions,
    ]
    inputs32 = [x.float() for x in fields]

    def run(xs, fused_off=False):
        ctx = MatchingContext(xs[0], xs[1], xs[2], context.image_size)
        with torch.no_grad():
            if fused_off:
                return cost.to(xs[0].dtype).reference(ctx, xs[3], xs[4])
            return cost.to(xs[0].dtype)(ctx, xs[3], xs[4])

    exact = run([x.double() for x in inputs32])
    spread = torch.zeros_like(exact)
    for _ in range(3):
        moved = [
            x.double() * (1 + EPS32 * (2 * torch.rand(x.shape, generator=gen, dtype=torch.float64) - 1))
            for x in inputs32
        ]
        spread = torch.maximum(spread, (run(moved) - exact).abs())
    bound = 8 * spread + 2 * context.features.shape[2] * EPS32
    fused, reference = run(inputs32), run(inputs32, fused_off=True)
    assert exact[..., :8].abs().max() > 0.05  # real overlap
    for name, got in (("fused", fused), ("reference", reference)):
        err = (got.double() - exact).abs()
        assert (err <= bound).all(), (name, float((err / bound).max()))
    coarse = [inputs32[0].bfloat16().float(), *inputs32[1:]]
    assert ((run(coarse).double() - exact).abs() > bound).any()


@pytest.mark.parametrize("fused", [False, True])
def test_a_view_fades_out_continuously_at_its_image_border(fused, request):
    """Constant features, two views with parallel axes: a point seen fully by view 0 and at image column
    ``u`` of view 1 has cost = view 1's share = its bilinear weight on the 1/4-resolution map: 1 up to the
    last feature-pixel centre (``u = W - 2``), 1/2 on the border, 0 from ``u = W + 2`` (linear between), and
    visibility (1 + share) / 2. A hard cut at the border (the cost dropping from 1/2 to 0 there) fails it."""
    height, width, stride, depth = 48, 64, 4, 2.0
    k = torch.tensor([[50.0, 0.0, width / 2], [0.0, 50.0, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    baseline = -(width / 2) * depth / 50.0  # view 1's centre: its right border is view 0's centre column
    cam_from_world = torch.eye(4, dtype=torch.float64).repeat(1, 2, 1, 1)
    cam_from_world[0, 1, 0, 3] = -baseline
    feats = torch.zeros(1, 2, 8, height // stride, width // stride, dtype=torch.float64)
    feats[:, :, 0] = 1.0
    context = MatchingContext(feats, k.repeat(1, 2, 1, 1), cam_from_world, (height, width))
    u = torch.linspace(width - 4, width + 4, 33, dtype=torch.float64)
    points = torch.stack(
        [baseline + (u - width / 2) * depth / 50.0, torch.zeros_like(u), torch.full_like(u, depth)], -1
    )
    cost = PlaneSweepCost(
        hypotheses=2, min_depth=1.0, max_depth=depth
    )  # depths 1 and 2: the point at index 1
    directions = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(1, len(u), 3)
    origins = points[None] - depth * directions
    if fused:  # float32 without a gradient: the fused op
        request.getfixturevalue("ops")
        context = MatchingContext(
            feats.float(), context.intrinsics.float(), cam_from_world.float(), (height, width)
        )
        origins, directions = origins.float(), directions.float()
    with torch.no_grad():
        got = cost(context, origins, directions)[0].double()
    share = ((width + stride / 2 - u) / stride).clamp(0.0, 1.0)
    tol = 1e-12 if not fused else 1e-5
    torch.testing.assert_close(got[:, 1], share, rtol=0, atol=tol)
    torch.testing.assert_close(got[:, 3], (1 + share) / 2, rtol=0, atol=tol)
    assert (got[(u > width) & (u < width + 2), 1] > 0.05).all()  # the strip a hard cut zeroes

"""Depth refined at the photo's resolution: a plane sweep of classical matching costs around a model's
depth, aggregated semi-globally, with sub-plane precision.

A stereo model runs at its training resolution (e.g. 96x128) and matches features at a quarter of that, so
on a 741x500 photo one matching cell covers ~20 pixels. Here, for one view (the reference) and one or more
partners, as multi-view stereo does:

1. **Hypotheses**: planes of constant depth in the reference camera, uniform in inverse depth over ``[p2 /
   range_factor, p98 * range_factor]`` of the model's depth, or over ``[near / range_factor, far *
   range_factor]`` of given ``bounds`` instead (the depths of the view's sparse SfM points, or a range the
   user knows; without them, those the views match at a coarse level: :func:`coarse_bounds`): a model's scale
   can be far off on photos unlike its training data, and planes where the scene is not only invite false
   matches. Snapped to a fixed grid (so a slightly different depth range gives the same planes), as many as
   make one plane about ``plane_step_px`` pixels of epipolar motion in the partner that moves most (at most
   ``max_planes``).
2. **Costs** of the raw pixels, independent of appearance statistics: ``(1 - ZNCC) / 2`` of ``window``
   x ``window`` patches of the grey images (the partner warped onto each plane, bilinear), in [0, 1];
   ``0.5`` where the partner does not see the point or the reference patch has no texture. With several
   partners, per pixel and plane the mean of the better half of theirs (:func:`kept_partners`): a false
   match one partner's texture allows, or a partner that does not see the point, is outvoted. The default
   11x11 window is for photos: on compressed aerial JPEGs a 5x5 one orders the sparse points far worse,
   on a clean pair it is a little better (docs/benchmarks.md: ``reconstruct_aerial``, ``real_stereo``).
3. **Aggregation** along 4 image paths (left, right, up, down), as semi-global matching does: a change of
   one plane between neighbours costs ``p1``, a larger jump ``p2``.
4. **Winner and sub-plane refinement**: the best plane per pixel, then the vertex of the parabola through
   its aggregated cost and its neighbours' (uniform in inverse depth; its curvature at least ``p1``).
5. **Reliability**, a weight in [0, 1] continuous in the costs (so a rounding-sized change of the input
   moves the output by about as much): the best aggregated cost clearly below the best beyond its
   neighbours (ratio under ``uniqueness``), the raw cost at the refined depth under ``max_cost``, and (in
   :func:`refine_views`) the view's depth agreeing within ``consistency`` with at least one partner's when
   projected into it. The output blends the refined depth with the model's, the latter times the ratio of
   refined to model depth spread from the matched pixels over the image (a weighted push-pull pyramid), so
   each region without matches takes the model's scale error measured nearest to it.

Only the relative pose and the intrinsics enter, so the refined depth does not change with the world frame
(the relative pose is formed in float64). Shapes: images ``(3, H, W)`` float in [0, 1], ``K (3, 3)`` of the
images (pixel centres at +0.5), depth ``(H, W)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from equiperceiver.geometry.cameras import pixel_grid
from equiperceiver.stereo.matching import (
    aggregate,
    multi_view_zncc_costs,
    sample_bilinear,
    winner,
    zncc_costs,
)

#: inverse-depth search bounds are snapped to multiples of this factor (0.5% steps)
_SNAP = math.log(1.005)


@dataclass(frozen=True)
class RefineOptions:
    """The refinement's parameters (see the module docstring)."""

    window: int = 11
    max_planes: int = 160
    plane_step_px: float = 1.0
    range_factor: float = 1.6
    p1: float = 0.03
    p2: float = 0.25
    uniqueness: float = 0.97
    max_cost: float = 0.3
    consistency: float = 0.02
    min_texture: float = 0.01
    coarse_side: int = 160
    coarse_range_factor: float = 4.0

    def __post_init__(self):
        checks = {
            "window": self.window >= 3 and self.window % 2 == 1,
            "max_planes": self.max_planes >= 8,
            "plane_step_px": self.plane_step_px > 0,
            "range_factor": self.range_factor >= 1.0,
            "p1": 0 <= self.p1 <= self.p2,
            "uniqueness": 0.05 < self.uniqueness <= 1,
            "max_cost": 0 < self.max_cost <= 1,
            "consistency": self.consistency > 0,
            "coarse_side": self.coarse_side == 0 or self.coarse_side >= 16,
            "coarse_range_factor": self.coarse_range_factor >= self.range_factor,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"refine options: invalid {', '.join(bad)} ({self})")


def refine_options(window: int | None = None) -> RefineOptions:
    """The defaults with a ZNCC ``window`` of the user's (None: the default's)."""
    return RefineOptions() if window is None else RefineOptions(window=window)


def grey(image: torch.Tensor) -> torch.Tensor:
    """``(3, H, W)`` -> ``(H, W)`` luma."""
    r, g, b = image.unbind(0)
    return 0.299 * r + 0.587 * g + 0.114 * b


def relative_pose(cam_from_world_ref: torch.Tensor, cam_from_world_src: torch.Tensor) -> torch.Tensor:
    """``src_from_ref (4, 4)`` in float64 (world-frame independent up to float64 rounding)."""
    world_from_ref = torch.linalg.inv(cam_from_world_ref.double())
    return cam_from_world_src.double() @ world_from_ref


def check_bounds(bounds, name: str) -> tuple[float, float]:
    """``bounds`` as floats ``(near, far)``; ValueError naming ``name`` unless ``0 < near <= far < inf``."""
    try:
        near, far = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected (near, far), got {bounds!r}") from None
    if not (0 < near <= far and math.isfinite(far)):
        raise ValueError(f"{name}: expected 0 < near <= far, got {bounds!r}")
    return near, far


def plane_depths(
    model_depth: torch.Tensor, K_ref, K_src, src_from_ref, size, options: RefineOptions, bounds=None
) -> torch.Tensor:
    """``(D,)`` ascending-in-inverse-depth plane depths for the reference view (module docstring, step 1):
    about the model depth's 2nd-98th percentiles, or about ``bounds`` ``(near, far)`` instead where given
    (depths measured by matching, the sparse points or the user: the model's own range can be far off)."""
    valid = model_depth[torch.isfinite(model_depth) & (model_depth > 0)]
    if valid.numel() == 0:
        raise ValueError("refine: the model depth has no positive finite value")
    if bounds is not None:
        lo, hi = check_bounds(bounds, "refine: bounds")
    else:
        lo, hi = torch.quantile(
            valid.double()[:: max(1, valid.numel() // 100_000)], torch.tensor([0.02, 0.98]).double()
        )
        lo, hi = float(lo), float(hi)
    inv_near = 1.0 / (lo / options.range_factor)
    inv_far = 1.0 / (hi * options.range_factor)
    inv_near = math.exp(math.ceil(math.log(inv_near) / _SNAP) * _SNAP)
    inv_far = math.exp(math.floor(math.log(inv_far) / _SNAP) * _SNAP)
    h, w = size
    # epipolar motion between the bounds at the image's corners and centre, in partner pixels
    u = torch.tensor([0.5, w - 0.5, 0.5, w - 0.5, w / 2], dtype=torch.float64)
    v = torch.tensor([0.5, 0.5, h - 0.5, h - 0.5, h / 2], dtype=torch.float64)
    rays = torch.linalg.solve(K_ref.double(), torch.stack([u, v, torch.ones_like(u)]))  # (3, 5)
    ends = []
    for inv in (inv_near, inv_far):
        x = src_from_ref[:3, :3] @ (rays / inv) + src_from_ref[:3, 3:]
        p = K_src.double() @ x
        ends.append(p[:2] / p[2:].clamp_min(1e-9))
    motion = float((ends[0] - ends[1]).norm(dim=0).max())
    planes = int(min(options.max_planes, max(8, math.ceil(motion / options.plane_step_px) + 1)))
    inverse = torch.linspace(inv_far, inv_near, planes, dtype=torch.float64)
    return 1.0 / inverse


def camera_rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``(3, H W)`` float64 rays ``K^-1 (u, v, 1)`` of the pixel centres (z = 1), row-major."""
    uv = pixel_grid(height, width, dtype=torch.float64).reshape(-1, 2)
    return torch.linalg.solve(K.double(), torch.cat([uv, torch.ones_like(uv[:, :1])], dim=-1).T)


def partner_pixels(K_ref, K_src, src_from_ref, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the reference pixels land in the partner: float64 ``directions (3, H W)`` and ``translation
    (3,)``, so pixel ``p`` at depth ``d`` is the homogeneous partner pixel ``directions[:, p] d +
    translation`` (what the cost volume's ops take)."""
    rays = camera_rays(K_ref, height, width)
    return K_src.double() @ src_from_ref[:3, :3] @ rays, K_src.double() @ src_from_ref[:3, 3]


def cost_volume(ref, src, K_ref, K_src, src_from_ref, depths, options) -> torch.Tensor:
    """``(H, W, D)`` costs of the reference grey image ``ref (H, W)`` against the partner's ``src (H', W')``
    on the planes ``depths (D,)`` (module docstring, step 2)."""
    directions, translation = partner_pixels(K_ref, K_src, src_from_ref, *ref.shape)
    return zncc_costs(ref, src, directions, translation, depths, options.window, options.min_texture)


def _ramp(x: torch.Tensor, good: float, bad: float) -> torch.Tensor:
    """1 at ``x <= good``, 0 at ``x >= bad``, linear between: a weight continuous in ``x``."""
    return ((bad - x) / (bad - good)).clamp(0.0, 1.0)


def _sample(volume: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """``volume (H, W, D)`` at the fractional plane index ``position (H, W)`` (linear)."""
    d = volume.shape[-1]
    k0 = position.floor().clamp(0, d - 1)
    frac = (position - k0).clamp(0, 1)
    lo = volume.gather(-1, k0.long()[..., None])[..., 0]
    hi = volume.gather(-1, (k0.long() + 1).clamp_max(d - 1)[..., None])[..., 0]
    return lo + frac * (hi - lo)


def kept_partners(num_partners: int) -> int:
    """How many partners' costs a plane's cost averages: the better half, rounded up (1 of 1 or 2, 2 of 3
    or 4): a false match that one partner's texture allows is outvoted, a partner that does not see the
    point (cost 0.5) is left out."""
    return (num_partners + 1) // 2


def multi_view_costs(ref, partners, K_ref, K_partners, partners_from_ref, depths, options) -> torch.Tensor:
    """``(H, W, D)``: per pixel and plane the mean of the :func:`kept_partners` lowest of the partners'
    :func:`cost_volume` costs (``ref (H, W)`` grey, ``partners``: a sequence of grey ``(H', W')``, with their
    ``K`` and ``src_from_ref`` poses); continuous in each cost and independent of the partners' order."""
    pixels = [
        partner_pixels(K_ref, K_src, src_from_ref, *ref.shape)
        for K_src, src_from_ref in zip(K_partners, partners_from_ref)
    ]
    return multi_view_zncc_costs(
        ref,
        list(partners),
        [directions for directions, _ in pixels],
        [translation for _, translation in pixels],
        depths,
        options.window,
        options.min_texture,
        kept_partners(len(partners)),
    )


def refine_view(
    ref_image,
    partner_images,
    K_ref,
    K_partners,
    cam_from_world_ref,
    cam_from_world_partners,
    model_depth,
    options=None,
    bounds=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference view's refined depth ``(H, W)`` (before the fallback) and its match weight ``(H, W)``
    in [0, 1] against one or more partners (``partner_images (P, 3, H', W')``, ``K_partners (P, 3, 3)``,
    ``cam_from_world_partners (P, 4, 4)``; their costs combined by :func:`multi_view_costs`): 1 for a
    distinct (``uniqueness``) and good (``max_cost``) match, 0 for none, continuous between; ``bounds`` as
    :func:`plane_depths`, whose planes are those of the partner with the most (the widest epipolar
    motion)."""
    options = options or RefineOptions()
    partners_from_ref = [relative_pose(cam_from_world_ref, c) for c in cam_from_world_partners]
    size = ref_image.shape[-2:]
    depths = max(
        (
            plane_depths(model_depth, K_ref, K, pose, size, options, bounds)
            for K, pose in zip(K_partners, partners_from_ref)
        ),
        key=len,
    )
    partners = [grey(image) for image in partner_images]
    costs = multi_view_costs(grey(ref_image), partners, K_ref, K_partners, partners_from_ref, depths, options)
    total = aggregate(costs, options.p1, options.p2)
    depth, ratio = winner(total, depths, options.p1)
    del total
    inverse = 1.0 / depths.to(depth.dtype)
    position = (1.0 / depth - inverse[0]) / ((inverse[-1] - inverse[0]) / max(len(depths) - 1, 1))
    matched = _sample(costs, position)  # the combined raw cost at the refined depth
    weight = _ramp(ratio, options.uniqueness - 0.05, options.uniqueness) * _ramp(
        matched, 0.5 * options.max_cost, options.max_cost
    )
    return depth, weight


def _agreement(depth_a, depth_b, weight_b, K_a, K_b, b_from_a, tolerance: float) -> torch.Tensor:
    """Weight ``(H, W)`` of view a's depth agreeing with view b's where it lands there: 1 within
    ``tolerance`` (relative), 0 beyond twice that, times b's own weight there and a one-pixel ramp at b's
    border (b's weight and weighted depth sampled bilinearly: continuous in both views' costs)."""
    h, w = depth_a.shape
    hb, wb = depth_b.shape
    rays = camera_rays(K_a, h, w)
    x = b_from_a[:3, :3] @ (rays * depth_a.double().reshape(1, -1)) + b_from_a[:3, 3:]
    p = K_b.double() @ x
    z = p[2].clamp_min(1e-12)
    u, v = p[0] / z, p[1] / z
    margin = torch.minimum(torch.minimum(u - 0.5, wb - 0.5 - u), torch.minimum(v - 0.5, hb - 0.5 - v))
    inside = (margin.clamp(0, 1) * (p[2] > 0)).reshape(h, w).to(depth_a.dtype)
    # b's depth interpolated with its weights (a depth of weight 0, which may jump, adds nothing)
    stack = torch.stack([weight_b * depth_b, weight_b])
    found = sample_bilinear(stack, u.reshape(1, h, w), v.reshape(1, h, w))[0]
    depth_found = found[0] / found[1].clamp_min(1e-12)
    rel = ((depth_found.double() - z.reshape(h, w)).abs() / z.reshape(h, w)).to(depth_a.dtype)
    return _ramp(rel, tolerance, 2 * tolerance) * found[1].clamp(0, 1) * inside


def push_pull(value: torch.Tensor, weight: torch.Tensor, gain: float = 4.0) -> torch.Tensor:
    """``value (H, W)`` known with ``weight (H, W) >= 0`` -> ``(H, W)`` filled everywhere: the weighted
    means of a pyramid of 2x2 blocks (push), blended from the coarsest level back to the pixels (pull), each
    level trusting its own mean by ``min(1, gain x its mean weight)`` and the upsampled coarser estimate for
    the rest. Continuous in the weights; a pixel of weight at least ``1 / gain`` keeps its value."""
    num, den = [(weight * value)[None, None]], [weight[None, None]]
    while min(num[-1].shape[-2:]) > 1:
        num.append(F.avg_pool2d(num[-1], 2, ceil_mode=True))
        den.append(F.avg_pool2d(den[-1], 2, ceil_mode=True))
    estimate = num[-1] / den[-1].clamp_min(1e-12)
    for n, d in zip(num[-2::-1], den[-2::-1]):
        coarse = F.interpolate(estimate, size=n.shape[-2:], mode="bilinear", align_corners=False)
        trust = (d * gain).clamp(0.0, 1.0)
        estimate = trust * (n / d.clamp_min(1e-12)) + (1 - trust) * coarse
    return estimate[0, 0]


def fill_unreliable(refined: torch.Tensor, weight: torch.Tensor, model_depth: torch.Tensor) -> torch.Tensor:
    """``weight`` x ``refined`` + (1 - ``weight``) x the model depth rescaled locally: times the ratio of
    refined to model depth spread from the matched pixels by :func:`push_pull` (in log, weighted), so a
    region without matches takes the scale error of the model measured nearest to it (module docstring,
    step 5); the model depth alone where the weights sum to under 100 pixels."""
    if float(weight.double().sum()) < 100:
        return model_depth.to(refined.dtype)
    model_depth = model_depth.to(refined.dtype)
    ok = (weight > 0) & (model_depth > 0) & (refined > 0)
    log_ratio = torch.log(refined.clamp_min(1e-12) / model_depth.clamp_min(1e-12))
    log_ratio = torch.where(ok, log_ratio, torch.zeros_like(log_ratio))
    ratio = torch.exp(push_pull(log_ratio, weight * ok))
    return weight * refined + (1 - weight) * model_depth * ratio


def weighted_quantiles(values: torch.Tensor, weights: torch.Tensor, q) -> list[float]:
    """Quantiles ``q`` of ``values`` with ``weights >= 0`` (flattened): the weighted CDF through the sorted
    values' weight midpoints, interpolated (``numpy.interp``, the end values beyond it), so they move
    continuously with the weights (a value of weight 0 counts for nothing)."""
    v, w = values.reshape(-1).double(), weights.reshape(-1).double().clamp_min(0)
    order = torch.argsort(v)
    v, w = v[order], w[order]
    cdf = (torch.cumsum(w, 0) - 0.5 * w) / w.sum()
    keep = w > 0
    return [float(x) for x in np.interp(list(q), cdf[keep].numpy(), v[keep].numpy())]


#: the fewest matched pixels (summed weight) of a coarse view, and as a share of its pixels, for its bounds
COARSE_MIN_MATCHED = 50
COARSE_MIN_SHARE = 0.01


def coarse_bounds(images, K, cam_from_world, model_depth, partners, options: RefineOptions) -> list:
    """Per view ``(near, far)``: the weighted 2nd and 98th percentiles of the depth it matches against its
    partners at a coarse level (the images shrunk to a longer side of about ``options.coarse_side``, the
    planes over ``coarse_range_factor`` about the model's depth, a window of at least 3 about as wide in
    the photo as ``window``), weighted by the match weight of :func:`refine_views`; None for a view without
    partners or with too few matches (:data:`COARSE_MIN_MATCHED`, :data:`COARSE_MIN_SHARE`). What the
    model's depth range misses (its scale can be far off on photos unlike its training data) the fine
    sweep then searches instead. Shapes as :func:`refine_views`."""
    v, _, h, w = images.shape
    factor = max(1, round(max(h, w) / options.coarse_side))
    hc, wc = max(1, h // factor), max(1, w // factor)
    small = F.interpolate(images, size=(hc, wc), mode="bilinear", antialias=True, align_corners=False)
    K_small = K.double().clone()
    K_small[:, 0] *= wc / w
    K_small[:, 1] *= hc / h
    depth_small = F.interpolate(model_depth[:, None], size=(hc, wc), mode="nearest")[:, 0]
    coarse = replace(
        options,
        window=max(3, (options.window // factor) | 1),
        range_factor=options.coarse_range_factor,
        coarse_side=0,
    )
    depth, weight = refine_views(small, K_small, cam_from_world, depth_small, partners, coarse)
    out = []
    for i in range(v):
        matched = float(weight[i].double().sum())
        if not partners[i] or matched < max(COARSE_MIN_MATCHED, COARSE_MIN_SHARE * hc * wc):
            out.append(None)
            continue
        near, far = weighted_quantiles(depth[i], weight[i], (0.02, 0.98))
        out.append((near, far))
    return out


def refine_views(
    images: torch.Tensor,
    K: torch.Tensor,
    cam_from_world: torch.Tensor,
    model_depth: torch.Tensor,
    partners: list[list[int]],
    options: RefineOptions | None = None,
    bounds=None,
    progress=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Views refined against their partners, as multi-view stereo does: ``images (V, 3, H, W)``, ``K (V, 3,
    3)``, ``cam_from_world (V, 4, 4)``, ``model_depth (V, H, W)``; ``partners[v]``: the views view ``v`` is
    matched against (:func:`refine_view`; an empty list keeps the model depth, weight 0). Returns depth
    ``(V, H, W)`` and its weight ``(V, H, W)`` in [0, 1]: distinct, good and consistent with at least one
    partner's refined depth (the largest agreement of :func:`_agreement` over the partners); the rest of the
    depth is the model depth rescaled (:func:`fill_unreliable`). ``bounds``: per view ``(near, far)`` or
    None, about which its planes lie instead of the model depth's range (:func:`plane_depths`); a view of
    None takes its :func:`coarse_bounds` (unless ``options.coarse_side`` is 0). In float64 when the images
    are float64 (the PyTorch reference throughout), else float32. ``progress``: a tqdm-like bar,
    ``update(1)`` per view."""
    options = options or RefineOptions()
    v = images.shape[0]
    if len(partners) != v:
        raise ValueError(f"refine: expected partners for each of the {v} views, got {len(partners)}")
    for i, row in enumerate(partners):
        if any(not (0 <= j < v) or j == i for j in row):
            raise ValueError(f"refine: partners[{i}] = {row}: expected other views' indices in [0, {v})")
    bounds = list(bounds) if bounds is not None else [None] * v
    dtype = torch.float64 if images.dtype == torch.float64 else torch.float32
    images, model_depth = images.to(dtype), model_depth.to(dtype)
    if options.coarse_side and any(b is None and row for b, row in zip(bounds, partners)):
        found = coarse_bounds(images, K, cam_from_world, model_depth, partners, options)
        bounds = [b if b is not None else c for b, c in zip(bounds, found)]
    depth, weight = model_depth.clone(), torch.zeros_like(model_depth)
    for i, row in enumerate(partners):
        if row:
            depth[i], weight[i] = refine_view(
                images[i], images[row], K[i], K[row], cam_from_world[i], cam_from_world[row],
                model_depth[i], options, bounds[i],
            )  # fmt: skip
        if progress is not None:
            progress.update(1)
    consistent = torch.zeros_like(weight)
    for i, row in enumerate(partners):
        for j in row:
            j_from_i = relative_pose(cam_from_world[i], cam_from_world[j])
            found = _agreement(depth[i], depth[j], weight[j], K[i], K[j], j_from_i, options.consistency)
            consistent[i] = torch.maximum(consistent[i], found)
    weight = weight * consistent
    filled = torch.stack([fill_unreliable(depth[i], weight[i], model_depth[i]) for i in range(v)])
    return filled, weight


def refine_pair(
    images: torch.Tensor,
    K: torch.Tensor,
    cam_from_world: torch.Tensor,
    model_depth: torch.Tensor,
    options: RefineOptions | None = None,
    bounds=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Both views of a pair refined, each against the other (:func:`refine_views` of two views):
    ``images (2, 3, H, W)``, ``K (2, 3, 3)``, ``cam_from_world (2, 4, 4)``, ``model_depth (2, H, W)`` -> depth
    ``(2, H, W)`` and its weight ``(2, H, W)``."""
    return refine_views(images, K, cam_from_world, model_depth, [[1], [0]], options, bounds)

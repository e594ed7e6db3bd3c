"""The heavy steps of :mod:`equiperceiver.stereo.refine`: the plane-sweep ZNCC cost volume (of one or more
partners), its semi-global aggregation and the winning plane. The ``*_reference`` functions are the PyTorch
definitions; on CPU in float32 the fused ops ``torch.ops.equiperceiver.plane_sweep_zncc`` /
``sgm_aggregate`` / ``sgm_winner`` (``nn/kernels/stereo.cpp``) compute the same, 4-15x faster
(benchmarks/bench_refine.py); float64 runs the reference. tests/stereo compares them. Volumes are ``(H, W,
D)``: a pixel's ``D`` plane costs contiguous.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from equiperceiver.nn import kernels


def _box(x: torch.Tensor, window: int) -> torch.Tensor:
    """Window means of ``(N, H, W)`` over the pixels inside the image."""
    return F.avg_pool2d(x[:, None], window, stride=1, padding=window // 2, count_include_pad=False)[:, 0]


def sample_bilinear(maps: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``maps (C, H', W')`` at pixel positions ``u, v (N, H, W)`` (pixel centres at +0.5, zeros outside,
    bilinear) -> ``(N, C, H, W)``; the positions are cast to ``maps``' dtype after normalising."""
    c, hs, ws = maps.shape
    grid = torch.stack([u / ws * 2 - 1, v / hs * 2 - 1], dim=-1).to(maps.dtype)
    return F.grid_sample(maps[None].expand(u.shape[0], c, hs, ws), grid, align_corners=False)


def zncc_costs_reference(ref, src, directions, translation, depths, window: int, min_texture: float, chunk=8):
    """``(H, W, D)`` costs in [0, 1]: ``(1 - ZNCC) / 2`` of ``window`` x ``window`` patches of ``ref (H, W)``
    and ``src (H', W')`` warped onto each plane of ``depths (D,)``; pixel ``p`` at depth ``d`` lands at the
    homogeneous partner pixel ``directions[:, p] d + translation``. ``0.5`` where the partner does not see
    the point or a patch's standard deviation is below ``min_texture``. All float32."""
    h, w = ref.shape
    hs, ws = src.shape
    mu_r = _box(ref[None], window)[0]
    var_r = (_box((ref * ref)[None], window)[0] - mu_r * mu_r).clamp_min(0)
    tex2 = min_texture * min_texture
    out = torch.empty(h, w, len(depths), dtype=ref.dtype)
    for start in range(0, len(depths), chunk):
        d = depths[start : start + chunk].reshape(-1, 1)
        a, b, c = (directions[i][None] * d + translation[i] for i in range(3))  # (n, HW)
        cz = c.clamp_min(1e-12)
        u, v = (a / cz).reshape(-1, h, w), (b / cz).reshape(-1, h, w)
        seen = (c.reshape(-1, h, w) > 1e-9) & (u >= 0.5) & (u <= ws - 0.5) & (v >= 0.5) & (v <= hs - 0.5)
        warped = sample_bilinear(src[None], u, v)[:, 0]
        mu_w = _box(warped, window)
        var_w = (_box(warped * warped, window) - mu_w * mu_w).clamp_min(0)
        cov = _box(warped * ref[None], window) - mu_w * mu_r[None]
        zncc = cov / (var_r[None] * var_w + 1e-12).sqrt()
        cost = ((1.0 - zncc) * 0.5).clamp(0.0, 1.0)
        ok = seen & (var_r[None] > tex2) & (var_w > tex2)
        out[..., start : start + len(d)] = torch.where(ok, cost, torch.full_like(cost, 0.5)).permute(1, 2, 0)
    return out


def _path(costs: torch.Tensor, p1: float, p2: float, reverse: bool) -> torch.Tensor:
    """The semi-global path costs of ``costs (L, N, D)`` along its first axis."""
    out = torch.empty_like(costs)
    steps = range(costs.shape[0] - 1, -1, -1) if reverse else range(costs.shape[0])
    prev = None
    for i in steps:
        if prev is None:
            cur = costs[i].clone()
        else:
            best = prev.min(dim=-1, keepdim=True).values
            up = F.pad(prev[:, 1:], (0, 1), value=float("inf"))
            down = F.pad(prev[:, :-1], (1, 0), value=float("inf"))
            cur = (
                costs[i] + torch.minimum(torch.minimum(prev, torch.minimum(up, down) + p1), best + p2)
            ) - best
        out[i] = cur
        prev = cur
    return out


def aggregate_reference(costs: torch.Tensor, p1: float, p2: float) -> torch.Tensor:
    """``(H, W, D)`` -> the sum of the 4 semi-global paths ``(H, W, D)``: (down + up) + (right + left); a
    change of one plane between neighbours costs ``p1``, a larger one ``p2``."""
    rows = _path(costs, p1, p2, reverse=False) + _path(costs, p1, p2, reverse=True)
    across = costs.transpose(0, 1)
    cols = _path(across, p1, p2, reverse=False) + _path(across, p1, p2, reverse=True)
    return rows + cols.transpose(0, 1)


def winner_reference(total: torch.Tensor, depths: torch.Tensor, min_curvature: float):
    """The best plane per pixel of ``total (H, W, D)`` (planes ``depths (D,)``, uniform in inverse depth),
    refined by the vertex of the parabola through its neighbours' costs (its curvature at least
    ``min_curvature``, so a flat minimum's vertex does not swing with rounding): depth ``(H, W)``; and the
    ratio of the best cost to the best more than one plane away ``(H, W)`` (1 where there is none)."""
    d = total.shape[-1]
    best, k = total.min(dim=-1)
    c0 = total.gather(-1, (k - 1).clamp_min(0)[..., None])[..., 0]
    c2 = total.gather(-1, (k + 1).clamp_max(d - 1)[..., None])[..., 0]
    offset = (0.5 * (c0 - c2) / (c0 - 2 * best + c2).clamp_min(min_curvature)).clamp(-0.5, 0.5)
    offset = torch.where((k > 0) & (k < d - 1), offset, torch.zeros_like(offset))
    inverse = (1.0 / depths).to(total.dtype)
    step = (inverse[-1] - inverse[0]) / max(d - 1, 1)
    far = (torch.arange(d) - k[..., None]).abs() > 1
    second = torch.where(far, total, torch.full_like(total, float("inf"))).min(dim=-1).values
    ratio = torch.where(torch.isfinite(second) & (second > 0), best / second, torch.ones_like(best))
    return 1.0 / (inverse[k] + offset * step), ratio


def lowest_mean_reference(volumes, keep: int) -> torch.Tensor:
    """Per element, the mean of the ``keep`` lowest of ``volumes`` (an iterable of equal-shape tensors, each
    used once: they are overwritten): a sorted insertion volume by volume (each level keeps the lower and
    passes the higher on, in place), then the kept levels summed in ascending order. Continuous in each value
    and independent of the volumes' order."""
    lowest: list[torch.Tensor] = []  # ascending per element
    for cost in volumes:
        for kept in lowest:
            higher = torch.maximum(kept, cost)
            torch.minimum(kept, cost, out=kept)
            cost = higher
        if len(lowest) < keep:
            lowest.append(cost)
        del cost
    total = lowest[0]
    for kept in lowest[1:]:
        total.add_(kept)
    return total.div_(len(lowest)) if len(lowest) > 1 else total


def multi_view_zncc_costs_reference(
    ref, srcs, directions, translations, depths, window: int, min_texture: float, keep: int
) -> torch.Tensor:
    """:func:`multi_view_zncc_costs` partner by partner: each partner's :func:`zncc_costs_reference`, then
    :func:`lowest_mean_reference`."""
    volumes = (
        zncc_costs_reference(ref, src, d, t, depths, window, min_texture)
        for src, d, t in zip(srcs, directions, translations)
    )
    return lowest_mean_reference(volumes, keep)


def multi_view_zncc_costs(
    ref, srcs, directions, translations, depths, window: int, min_texture: float, keep: int
) -> torch.Tensor:
    """``(H, W, D)``: per pixel and plane the mean of the ``keep`` lowest of the partners'
    :func:`zncc_costs_reference` costs (``srcs``, ``directions``, ``translations``: one per partner), by the
    fused op where it runs (float32 CPU: one pass, one volume), else partner by partner
    (:func:`multi_view_zncc_costs_reference`)."""
    if not srcs or keep < 1:
        raise ValueError(f"zncc costs: expected one or more partners and keep >= 1, got {len(srcs)}, {keep}")
    dtype = torch.float64 if ref.dtype == torch.float64 else torch.float32
    ref, depths = ref.to(dtype).contiguous(), depths.to(dtype).contiguous()
    srcs, directions, translations = (
        [t.to(dtype).contiguous() for t in group] for group in (srcs, directions, translations)
    )
    if kernels.fused_float32(ref, depths, *srcs, *directions, *translations):
        return kernels.ops.plane_sweep_zncc(
            ref, srcs, directions, translations, depths, int(window), float(min_texture), int(keep)
        )
    return multi_view_zncc_costs_reference(
        ref, srcs, directions, translations, depths, window, min_texture, keep
    )


def zncc_costs(ref, src, directions, translation, depths, window: int, min_texture: float) -> torch.Tensor:
    """:func:`zncc_costs_reference` of one partner, by the fused op where it runs (float32 CPU)."""
    return multi_view_zncc_costs(ref, [src], [directions], [translation], depths, window, min_texture, 1)


def aggregate(costs: torch.Tensor, p1: float, p2: float) -> torch.Tensor:
    """:func:`aggregate_reference`, by the fused op where it runs (float32 CPU)."""
    costs = costs.contiguous()
    if kernels.fused_float32(costs):
        return kernels.ops.sgm_aggregate(costs, float(p1), float(p2))
    return aggregate_reference(costs, p1, p2)


def winner(total: torch.Tensor, depths: torch.Tensor, min_curvature: float):
    """:func:`winner_reference`, by the fused op where it runs (float32 CPU)."""
    inverse = (1.0 / depths).to(total.dtype).contiguous()
    if kernels.fused_float32(total, inverse):
        return kernels.ops.sgm_winner(total.contiguous(), inverse, float(min_curvature))
    return winner_reference(total, depths, min_curvature)

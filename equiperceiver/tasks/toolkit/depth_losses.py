"""The depth tasks' losses on :class:`~equiperceiver.tasks.toolkit.depth_rays.DepthRays`: log-L1 of
z-depth per sample, its two-part (primary + weighted secondary rays) form, and the Laplace NLL that trains a
confidence head."""

from __future__ import annotations

import torch

from equiperceiver.tasks.toolkit.depth_rays import DepthRays


def log_l1_per_sample(
    range_pred: torch.Tensor, rays: DepthRays, select: torch.Tensor, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Mean over the selected valid rays of ``|log z_pred - log z_gt|``, per sample: ``(B, Q)`` -> ``(B,)``.

    ``range_pred (B, Q)`` is the model's depth along each ray; ``select (B, Q)`` bool picks the rays."""
    err, valid = log_depth_errors(range_pred, rays, min_depth=min_depth, max_depth=max_depth)
    valid = valid & select
    return (err * valid).sum(-1) / valid.sum(-1).clamp_min(1)


def log_depth_errors(range_pred: torch.Tensor, rays: DepthRays, *, min_depth: float, max_depth: float):
    """``|log z_pred - log z_gt|`` of every ray and whether its GT is usable, both ``(B, Q)``."""
    depth = range_pred * rays.zfac
    valid = (rays.gt > min_depth) & (rays.gt < max_depth)
    return (depth.clamp_min(1e-6).log() - rays.gt.clamp_min(1e-6).log()).abs(), valid


def laplace_scale_nll(
    scale: torch.Tensor, range_pred: torch.Tensor, rays: DepthRays, *, min_depth: float, max_depth: float
) -> torch.Tensor:
    """Mean over valid rays of ``|e| / s + log s`` with ``e`` the DETACHED log-depth error and ``s (B, Q)``
    the predicted scale: trains the confidence to predict the error without reweighting the depth loss."""
    err, valid = log_depth_errors(range_pred.detach(), rays, min_depth=min_depth, max_depth=max_depth)
    nll = (err / scale + scale.log()) * valid
    return nll.sum() / valid.sum().clamp_min(1)


def two_part_log_l1(
    range_pred: torch.Tensor,
    rays: DepthRays,
    primary: torch.Tensor,
    *,
    secondary_weight: float,
    min_depth: float,
    max_depth: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The depth tasks' loss: per sample, the mean log-L1 over the ``primary (B, Q)`` rays plus
    ``secondary_weight`` x the mean over the others (0 when there are none), then the mean over samples.

    Returns ``(loss, primary (B,), secondary (B,))``."""
    kw = dict(min_depth=min_depth, max_depth=max_depth)
    first = log_l1_per_sample(range_pred, rays, primary, **kw)
    second = (
        log_l1_per_sample(range_pred, rays, ~primary, **kw)
        if bool((~primary).any())
        else torch.zeros_like(first)
    )
    return (first + secondary_weight * second).mean(), first, second

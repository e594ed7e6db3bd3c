"""Depth metrics exactly as the depth literature computes them (Eigen et al.; DeFiNe / DPSNet protocols).

Per image, over valid GT pixels with ``min_depth < gt < max_depth``; predictions clamped to
``[min_depth, max_depth]``:

* ``abs_rel = mean(|p - g| / g)``, ``sq_rel = mean((p - g)^2 / g)``,
* ``rmse = sqrt(mean((p - g)^2))``, ``rmse_log = sqrt(mean((log p - log g)^2))``,
* ``a1, a2, a3``: fraction with ``max(p/g, g/p) < 1.25, 1.25^2, 1.25^3``.

Each is reported raw (metric depth, as DPSNet) and median-scaled (``p * median(g) / median(p)``
before clamping, as DeFiNe's evaluation) with the suffix ``_median_scaled``. Images are averaged
by the caller (mean over images, not over pixels).
"""

from __future__ import annotations

import torch

DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _metrics(pred: torch.Tensor, gt: torch.Tensor) -> dict[str, float]:
    ratio = torch.maximum(pred / gt, gt / pred)
    diff = pred - gt
    return {
        "abs_rel": float((diff.abs() / gt).mean()),
        "sq_rel": float((diff * diff / gt).mean()),
        "rmse": float(torch.sqrt((diff * diff).mean())),
        "rmse_log": float(torch.sqrt(((pred.log() - gt.log()) ** 2).mean())),
        "a1": float((ratio < 1.25).double().mean()),
        "a2": float((ratio < 1.25**2).double().mean()),
        "a3": float((ratio < 1.25**3).double().mean()),
    }


def depth_metrics(
    pred: torch.Tensor,
    gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    *,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
) -> dict[str, float]:
    """One image: ``pred``, ``gt`` any shape (same), ``valid`` optional bool mask. NaN metrics if no valid
    pixel."""
    pred = pred.detach().double().reshape(-1)
    gt = gt.detach().double().reshape(-1)
    mask = torch.isfinite(gt) & (gt > min_depth) & (gt < max_depth) & torch.isfinite(pred)
    if valid is not None:
        mask &= valid.reshape(-1).bool()
    if not mask.any():
        nan = float("nan")
        return {k: nan for k in DEPTH_METRICS} | {f"{k}_median_scaled": nan for k in DEPTH_METRICS}
    p, g = pred[mask], gt[mask]
    raw = _metrics(p.clamp(min_depth, max_depth), g)
    scaled = _metrics((p * (g.median() / p.median())).clamp(min_depth, max_depth), g)
    return raw | {f"{k}_median_scaled": v for k, v in scaled.items()}


SPARSIFICATION_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def scale_and_sparsification(
    pred: torch.Tensor,
    gt: torch.Tensor,
    valid: torch.Tensor | None,
    confidence: torch.Tensor | None,
    *,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
) -> dict[str, float]:
    """One image: ``pred_over_gt`` = median of ``pred / gt`` (1 for metric depth, below 1 when the model
    predicts too short), and with a ``confidence`` map ``abs_rel_conf_{25,50,75,100}``: abs_rel of the most
    confident 25/50/75/100% of the valid pixels (a useful confidence makes it fall from 100% to 25%)."""
    pred = pred.detach().double().reshape(-1)
    gt = gt.detach().double().reshape(-1)
    mask = torch.isfinite(gt) & (gt > min_depth) & (gt < max_depth) & torch.isfinite(pred)
    if valid is not None:
        mask &= valid.reshape(-1).bool()
    keys = ["pred_over_gt"] + (
        [f"abs_rel_conf_{round(100 * f)}" for f in SPARSIFICATION_FRACTIONS] if confidence is not None else []
    )
    if not mask.any():
        return {k: float("nan") for k in keys}
    p, g = pred[mask].clamp(min_depth, max_depth), gt[mask]
    out = {"pred_over_gt": float((pred[mask] / g).median())}
    if confidence is not None:
        order = torch.argsort(confidence.detach().double().reshape(-1)[mask], descending=True)
        err = ((p - g).abs() / g)[order]
        for f in SPARSIFICATION_FRACTIONS:
            out[f"abs_rel_conf_{round(100 * f)}"] = float(err[: max(1, round(f * len(err)))].mean())
    return out

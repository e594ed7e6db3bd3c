"""Accuracy bars of the depth tests and of .ci/wheel_check, relative to constant-depth predictors scored on
the same pixels (the repository's protocol: `depth_metrics` per image, then the mean over images).

Each bar is a plain function, so a negative control can feed it a constant depth map, which must fail it
(tests/train/test_shipped_models.py, tests/predict/test_predict_command.py, .ci/wheel_check). Depth, GT and
validity are arrays or tensors of shape ``(..., H, W)``; every leading index is one image."""

from __future__ import annotations

import numpy as np
import torch

from equiperceiver.metrics import depth_metrics


def _images(x) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    return t.reshape(-1, *t.shape[-2:])


def mean_image_metric(depth, gt, valid, key: str = "abs_rel") -> float:
    """The mean over images of ``depth_metrics(depth, gt, valid)[key]``."""
    depth, gt, valid = _images(depth), _images(gt), _images(valid).bool()
    return float(np.mean([depth_metrics(d, g, v)[key] for d, g, v in zip(depth, gt, valid)]))


def constant_depth(gt, value: float) -> torch.Tensor:
    """``value`` everywhere, shaped like ``gt``: the constant predictor."""
    return torch.full(np.shape(gt), float(value), dtype=torch.float64)


def best_constant_depth(gt, valid) -> torch.Tensor:
    """Each image's median valid GT depth everywhere: the best constant without training statistics (its
    abs_rel is any constant's median-scaled abs_rel)."""
    g, v = _images(gt).double(), _images(valid).bool()
    maps = [torch.full_like(gi, float(gi[vi & (gi > 0.1) & (gi < 10.0)].median())) for gi, vi in zip(g, v)]
    return torch.stack(maps).reshape(np.shape(gt))


def assert_beats(depth, reference, gt, valid, *, ratio: float, key: str = "abs_rel") -> tuple[float, float]:
    """``key`` of ``depth`` at most ``ratio`` x that of the ``reference`` depth maps on the same pixels;
    returns both scores."""
    ours = mean_image_metric(depth, gt, valid, key)
    ref = mean_image_metric(reference, gt, valid, key)
    assert ours <= ratio * ref, f"{key} {ours:.4f} > {ratio} x the reference's {ref:.4f} ({ours / ref:.3f}x)"
    return ours, ref


# Shipped stereo models: abs_rel at most (this x the training-median constant's, this x each image's GT
# median's). Documented on the 80 held-out images (docs/models.md, dataset frame; the constant row's abs_rel
# and abs_rel_median_scaled): EPIO 0.367 = 0.47x / 0.72x, DeFiNe + CCJ 0.436 = 0.56x / 0.85x. The margins,
# ~0.08-0.1 of the constant (~0.06 abs_rel), are 5x the spread between documented held-out sets of 30-40
# pairs (EPIO 0.346-0.370, DeFiNe + CCJ 0.415-0.436); both constants fail them (each image's GT median
# scores 0.65x the training median's abs_rel there, so the second bar is the one that stops it).
STEREO_BARS = {"pretrained:stereo-epio": (0.55, 0.80), "pretrained:stereo-define-ccj": (0.65, 0.95)}


def assert_stereo_bar(name: str, depth, gt, valid, *, median_depth: float) -> dict:
    """The bar of the shipped stereo model ``name`` (:data:`STEREO_BARS`); returns the scores."""
    to_median, to_best = STEREO_BARS[name]
    ours, const = assert_beats(depth, constant_depth(gt, median_depth), gt, valid, ratio=to_median)
    _, best = assert_beats(depth, best_constant_depth(gt, valid), gt, valid, ratio=to_best)
    return {"abs_rel": ours, "constant": const, "best_constant": best}


# `equiperceiver predict` on the plain-room captures of tests/predict, where the shipped EPIO's metric scale
# is off (pred/GT 0.58-0.66, raw abs_rel worse than a constant's): the shape, median-scaled abs_rel, at most
# 0.75x the best constant's (any constant, median-scaled, is each image's GT median). Documented on the
# held-out photo-like images: 0.66x (docs/models.md: 0.338 vs the constant's 0.510).
PREDICT_SHAPE_RATIO = 0.75


def assert_predict_bar(depth, gt, valid) -> tuple[float, float]:
    """The shape bar of `equiperceiver predict`'s depth (:data:`PREDICT_SHAPE_RATIO`); returns the scores."""
    best = best_constant_depth(gt, valid)
    return assert_beats(depth, best, gt, valid, ratio=PREDICT_SHAPE_RATIO, key="abs_rel_median_scaled")

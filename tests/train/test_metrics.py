"""Depth metrics against a hand-computed example."""

import math

import torch

from equiperceiver.metrics import depth_metrics


def test_depth_metrics_hand_computed(float64):
    gt = torch.tensor([1.0, 2.0, 4.0, 0.0, 20.0])  # 0 and 20 m are outside the 0.1-10 m caps: ignored
    pred = torch.tensor([1.1, 1.5, 4.0, 3.0, 5.0])
    m = depth_metrics(pred, gt)
    p, g = torch.tensor([1.1, 1.5, 4.0]), torch.tensor([1.0, 2.0, 4.0])
    assert math.isclose(m["abs_rel"], (0.1 / 1 + 0.5 / 2 + 0) / 3)
    assert math.isclose(m["sq_rel"], (0.01 / 1 + 0.25 / 2 + 0) / 3)
    assert math.isclose(m["rmse"], math.sqrt((0.01 + 0.25) / 3))
    assert math.isclose(m["rmse_log"], math.sqrt(((math.log(1.1)) ** 2 + (math.log(0.75)) ** 2) / 3))
    # ratios 1.1, 1.333, 1.0 -> a1 = 2/3; all below 1.5625
    assert math.isclose(m["a1"], 2 / 3) and m["a2"] == 1.0 and m["a3"] == 1.0
    # median scaling: median(g) / median(p) = 2 / 1.5
    s = p * (2.0 / 1.5)
    assert math.isclose(m["abs_rel_median_scaled"], float(((s - g).abs() / g).mean()))


def test_predictions_are_clamped_and_masks_respected(float64):
    gt = torch.tensor([[2.0, 2.0], [2.0, 2.0]])
    pred = torch.tensor([[50.0, 2.0], [0.001, 2.0]])
    valid = torch.tensor([[True, True], [False, True]])
    m = depth_metrics(pred, gt, valid)
    assert math.isclose(
        m["abs_rel"], ((10.0 - 2.0) / 2.0) / 3
    )  # 50 m clamped to 10 m; the 0.001 pixel is masked
    nan = depth_metrics(pred, torch.zeros(2, 2))
    assert all(v != v for v in nan.values())

"""The stereo checkpoints shipped in the package: they load by name, beat the constant predictor on a
fixed held-out synthetic pair, and their depth and confidence do not move in random world frames."""

from __future__ import annotations

import pytest
import torch

from equiperceiver.data.collate import collate_views
from equiperceiver.data.synthetic.dataset import SyntheticDataset
from equiperceiver.data.synthetic.generate import photo_synth_config
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.metrics import depth_metrics
from equiperceiver.train.trained import load_trained

NAMES = ["pretrained:stereo-epio", "pretrained:stereo-define-ccj"]


@pytest.fixture(scope="module", params=NAMES)
def shipped(request):
    return request.param, load_trained(request.param)


@pytest.fixture(scope="module")
def pair():
    """A pair from scenes no shipped model trained on (seed far from the training and evaluation seeds)."""
    views = [
        SyntheticDataset(config=photo_synth_config(height=96, width=128), num_scenes=1, seed=987_654 + i)[0]
        for i in range(3)
    ]
    return collate_views([{"views": v.select([0, 1]), "index": i} for i, v in enumerate(views)])


def test_shipped_models_load_by_name(shipped):
    name, trained = shipped
    assert trained.spec.name == "stereo_depth"
    assert trained.saved["model"]["kind"] == ("epio" if name.endswith("epio") else "define")
    assert trained.saved["run"]["task"]["jitter"] == name.endswith("ccj")


def test_shipped_models_beat_the_constant_predictor(shipped, pair):
    _, trained = shipped
    with torch.no_grad():
        pred = trained.task.predict(trained.model, pair)
    median = trained.saved["train_statistics"]["median_depth"]
    model_err, const_err = [], []
    for b in range(pred["depth"].shape[0]):
        for v in range(pred["depth"].shape[1]):
            gt, valid = pred["gt"][b, v], pred["valid"][b, v]
            model_err.append(depth_metrics(pred["depth"][b, v], gt, valid)["abs_rel"])
            const_err.append(depth_metrics(torch.full_like(gt, median), gt, valid)["abs_rel"])
    assert sum(model_err) / len(model_err) < 0.8 * sum(const_err) / len(const_err)


def test_shipped_epio_is_invariant_to_the_world_frame(pair):
    """Float64, DeFiNe + CCJ as the negative control. The pair's poses are float32-rounded (orthonormal to
    ~3e-8); the trained EPIO still moves by only ~3e-14 (relative): pose inversion uses R^-1, not R^T (with
    R^T it moved by 3e-6). DeFiNe's change is 1e-1."""
    batch = dict(pair, views=pair["views"].to(torch.float64))
    changes = {}
    for name in NAMES:
        trained = load_trained(name)
        model = trained.model.double()
        with torch.no_grad():
            ref = trained.task.predict(model, batch)
            worst = 0.0
            for seed in range(2):
                g = random_se3(
                    translation_scale=2.0, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
                )
                moved = trained.task.predict(model, batch, new_from_old=g)
                for key in ("depth", "confidence"):
                    worst = max(worst, float((moved[key] - ref[key]).abs().max() / ref[key].abs().max()))
        changes[name] = worst
    assert changes[NAMES[0]] < 1e-10
    assert changes[NAMES[1]] > 1e-3

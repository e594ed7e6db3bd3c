"""The stereo checkpoints shipped in the package: they load by name, beat the constant predictors by bars
set from their documented results on held-out generated pairs (tests/data/accuracy_bars.py; constants as the
negative control), EPIO beats DeFiNe + CCJ in random world frames, and EPIO's depth and confidence do not
move in random world frames."""

from __future__ import annotations

import pytest
import torch
from accuracy_bars import assert_stereo_bar, best_constant_depth, constant_depth, mean_image_metric

from equiperceiver.data.collate import collate_views
from equiperceiver.data.synthetic.dataset import SyntheticDataset
from equiperceiver.data.synthetic.generate import photo_synth_config
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.train.config import EvalConfig
from equiperceiver.train.evaluate import random_frames
from equiperceiver.train.trained import load_trained

NAMES = ["pretrained:stereo-epio", "pretrained:stereo-define-ccj"]
# the first 2 of the documented evaluation's random world frames (eval.seed 1234)
FRAMES = random_frames(EvalConfig(random_frames=2))


@pytest.fixture(scope="module")
def models():
    return {name: load_trained(name) for name in NAMES}


@pytest.fixture(scope="module", params=NAMES)
def shipped(request, models):
    return request.param, models[request.param]


@pytest.fixture(scope="module")
def pair():
    """A pair from scenes no shipped model trained on (seed far from the training and evaluation seeds)."""
    views = [
        SyntheticDataset(config=photo_synth_config(height=96, width=128), num_scenes=1, seed=987_654 + i)[0]
        for i in range(3)
    ]
    return collate_views([{"views": v.select([0, 1]), "index": i} for i, v in enumerate(views)])


@pytest.fixture(scope="module")
def held_out():
    """The first 12 pairs (6 scenes x 2 camera sets) of the documented held-out set (eval seed 100000, not
    trained on; docs/models.md's numbers are for all 40, at the 192x256 model size). Measured on them at
    96x128: abs_rel EPIO 0.399 (0.42x the training-median constant's 0.942, 0.76x each image's GT median's
    0.528), DeFiNe + CCJ 0.428 (0.45x / 0.81x)."""
    data = SyntheticDataset(
        config=photo_synth_config(height=96, width=128), num_scenes=6, sets_per_scene=2, seed=100_000
    )
    return collate_views([{"views": data[i], "index": i} for i in range(len(data))])


@pytest.fixture(scope="module")
def predictions(models, held_out):
    """``predict(name, k)``: the held-out prediction of model ``name`` in the dataset's frame (``k = None``)
    or in ``FRAMES[k]``, computed once."""
    done = {}

    def predict(name, k=None):
        if (name, k) not in done:
            trained = models[name]
            with torch.no_grad():
                done[name, k] = trained.task.predict(
                    trained.model, held_out, new_from_old=None if k is None else FRAMES[k]
                )
        return done[name, k]

    return predict


def test_shipped_models_load_by_name(shipped):
    name, trained = shipped
    assert trained.spec.name == "stereo_depth"
    assert trained.saved["model"]["kind"] == ("epio" if name.endswith("epio") else "define")
    assert trained.saved["run"]["task"]["jitter"] == name.endswith("ccj")


def test_shipped_models_beat_the_constant_predictor(shipped, predictions):
    name, trained = shipped
    pred = predictions(name)
    median = trained.saved["train_statistics"]["median_depth"]
    scores = assert_stereo_bar(name, pred["depth"], pred["gt"], pred["valid"], median_depth=median)
    print(name, {k: round(v, 4) for k, v in scores.items()})


def test_a_constant_fails_the_shipped_model_bars(models, predictions):
    """Negative control: the training-median constant and each image's GT median, on the same pixels, fail
    both models' bars."""
    pred = predictions(NAMES[0])
    gt, valid = pred["gt"], pred["valid"]
    for name, trained in models.items():
        median = trained.saved["train_statistics"]["median_depth"]
        for constant in (constant_depth(gt, median), best_constant_depth(gt, valid)):
            with pytest.raises(AssertionError):
                assert_stereo_bar(name, constant, gt, valid, median_depth=median)


def test_shipped_epio_beats_define_ccj_in_random_world_frames(predictions):
    """The same held-out pixels in 2 random SE(3) world frames: EPIO's abs_rel is the same in every frame,
    DeFiNe + CCJ's moves with the frame, and EPIO's is at most 0.85x DeFiNe + CCJ's in each. Documented over 3
    frames and all 80 images at 192x256 (docs/models.md): 0.280 vs 0.311; on these 24 images at 96x128
    0.67x and 0.79x (DeFiNe + CCJ 0.594, 0.505)."""
    epio, define = NAMES
    ref = predictions(epio)
    gt, valid = ref["gt"], ref["valid"]

    def score(name, k=None):
        return mean_image_metric(predictions(name, k)["depth"], gt, valid)

    epio_ref, define_ref = score(epio), score(define)
    epio_frames = [score(epio, k) for k in range(len(FRAMES))]
    define_frames = [score(define, k) for k in range(len(FRAMES))]
    print("abs_rel, dataset frame and random frames: EPIO", epio_ref, epio_frames)
    print("DeFiNe + CCJ", define_ref, define_frames)
    assert epio_frames == pytest.approx([epio_ref] * len(FRAMES), rel=1e-4)
    assert max(define_frames + [define_ref]) - min(define_frames + [define_ref]) > 0.01
    for ours, theirs in zip(epio_frames, define_frames):
        assert ours <= 0.85 * theirs, (epio_frames, define_frames)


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

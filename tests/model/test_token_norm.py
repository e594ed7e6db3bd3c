"""The encoder's input-token norm must keep the camera-offset magnitude |t - t̄|.

Tokens carry two channels per type (the ray and the offset embedding). The paper's "layer" vector
norm maps their two norms to about +-1: the offset magnitude is erased, and where both norms cross
(|t - t̄| = 1 m with the power radial) the channels flip sign, so predictions jump. "rms" (the default)
keeps the ratio of the norms. "layer" is the negative control of each check.
"""

import pytest
import torch

from equiperceiver.containers import Views
from equiperceiver.geometry.se3 import invert_se3, make_se3, random_se3
from equiperceiver.model import RAY_DEPTH, build_model
from equiperceiver.model.presets import load_model_config
from equiperceiver.testing import random_views_and_queries


def _model(mode: str):
    torch.manual_seed(0)
    return build_model(load_model_config("epio_small", [f"token_norm={mode}"]), RAY_DEPTH).eval()


def _with_offsets(views: Views, half_baseline: float) -> Views:
    """The same cameras moved along their mean-centred direction so that each is ``half_baseline`` from t̄."""
    world_from_cam = invert_se3(views.cam_from_world)
    centres = world_from_cam[..., :3, 3]
    mean = centres.mean(1, keepdim=True)
    direction = torch.nn.functional.normalize(centres - mean, dim=-1)
    moved = make_se3(world_from_cam[..., :3, :3], mean + half_baseline * direction)
    return Views(images=views.images, intrinsics=views.intrinsics, cam_from_world=invert_se3(moved))


def _consecutive_changes(mode: str) -> torch.Tensor:
    """Max change of the predictions between offsets 4 mm apart, across |t - t̄| = 1 m."""
    model = _model(mode)
    views, queries = random_views_and_queries(
        height=32, width=32, dtype=torch.float64, generator=torch.Generator().manual_seed(3)
    )
    model.double()
    preds = []
    with torch.no_grad():
        for d in torch.arange(0.96, 1.04, 0.004, dtype=torch.float64).tolist():
            preds.append(model(_with_offsets(views, d), queries).prediction[..., 0])
    p = torch.stack(preds)
    return (p[1:] - p[:-1]).abs().amax(dim=(1, 2))


def test_predictions_are_continuous_across_unit_offsets():
    changes = _consecutive_changes("rms")
    assert float(changes.max() / changes.median()) < 3.0
    # negative control: the paper's layer norm of the two token channels jumps at |t - t̄| = 1 m
    changes = _consecutive_changes("layer")
    assert float(changes.max() / changes.median()) > 10.0


@pytest.mark.parametrize("half_baseline", [5e-4, 2e-3])
def test_float32_invariance_at_millimetre_baselines(half_baseline):
    res = _float32_changes("rms", half_baseline)
    assert res["world_change"] < 1e-4, res
    # not a constant: other images in the same cameras change the prediction by 100x the bound
    assert res["other_images"] > 1e-2, res


def test_float32_layer_norm_fails_the_same_check():
    """Negative control: with the layer norm the eps floor amplifies round-off of the tiny offsets. 20 m world
    translations scale that round-off, and the error there is > 100x the 1e-4 bound, which the rms norm still
    meets."""
    assert _float32_changes("layer", 5e-4)["world_change"] > 1e-4
    assert _float32_changes("rms", 5e-4, translation_scale=20.0)["world_change"] < 1e-4
    assert _float32_changes("layer", 5e-4, translation_scale=20.0)["world_change"] > 1e-2


def _float32_changes(mode: str, half_baseline: float, translation_scale: float = 2.0) -> dict:
    """Relative changes of the float32 prediction: the largest over 3 random world changes (``world_change``)
    and, for the same cameras, with other random images (``other_images``)."""
    model = _model(mode)
    views, queries = random_views_and_queries(
        height=32, width=32, dtype=torch.float32, generator=torch.Generator().manual_seed(5)
    )
    views = _with_offsets(views, half_baseline)
    with torch.no_grad():
        ref = model(views, queries).prediction
        worst = 0.0
        for seed in range(3):
            g = random_se3(
                translation_scale=translation_scale,
                dtype=torch.float64,
                generator=torch.Generator().manual_seed(seed),
            ).float()
            out = model(views.with_world_change(g), queries.with_world_change(g)).prediction
            worst = max(worst, float((out - ref).abs().max() / ref.abs().max()))
        images = torch.rand(views.images.shape, generator=torch.Generator().manual_seed(6))
        other = Views(images=images, intrinsics=views.intrinsics, cam_from_world=views.cam_from_world)
        other_images = float((model(other, queries).prediction - ref).abs().max() / ref.abs().max())
    return {"world_change": worst, "other_images": other_images}

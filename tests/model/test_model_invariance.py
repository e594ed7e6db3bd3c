"""Whole-model behaviour: EPIO is invariant under world-frame changes, DeFiNe and the breaking ablations are
not."""

import pytest
import torch

from equiperceiver.containers import Views
from equiperceiver.model import RAY_DEPTH, build_model
from equiperceiver.model.presets import load_model_config
from equiperceiver.testing import TINY_MODEL, random_views_and_queries, relative_change, world_frame_check

TINY = list(TINY_MODEL)


def tiny(preset="epio_small", extra=()):
    return load_model_config(preset, TINY + list(extra))


INVARIANT = {
    "epio": tiny(),
    "epio_gate": tiny(extra=["nonlinearity=gate"]),
    "epio_rms_norm": tiny(extra=["norm_mode=rms"]),
    "epio_radial_basis": tiny("epio_small_radial_basis"),
    "epio_no_camera": tiny("epio_stereo_no_camera"),
    "epio_no_camera_latent": tiny("epio_stereo_no_camera_latent"),
    "epio_lmax4": tiny("epio_stereo_lmax4", ["hidden_irreps=16x0e+8x1o+8x2e+8x4e"]),
    "epio_equidecoder": tiny("epio_small_equidecoder"),
    "epio_lmax1": tiny("epio_stereo_lmax1", ["hidden_irreps=16x0e+8x1o"]),
    "epio_lmax2": tiny("epio_stereo_lmax2", ["hidden_irreps=16x0e+8x1o+8x2e"]),
}
BREAKING = {
    "define": tiny("define_small"),
    "epio_fourier": tiny("epio_stereo_fourier"),
    "epio_conventional_attention": tiny("epio_stereo_conventional_attention"),
}
TOL = {torch.float32: 1e-4, torch.float64: 1e-8}
# a breaking model must change by 100x the float32 tolerance (1e5x the float64 one)
CONTROL = {torch.float32: 1e-2, torch.float64: 1e-3}
# every model's output must change by 100x the float32 tolerance for other views: a constant-output model
# passes the invariance check trivially
CHANGE = 1e-2
# the models without a canonical frame: the equivariant decoder's and DeFiNe
WITHOUT_FRAME = {"epio_equidecoder", "define"}


def _check(cfg, dtype, trials=3, *, other_views=False, **views_kw):
    """``world_frame_check`` of the model on random views; with ``other_views`` also ``other_views_change``,
    the relative change of its prediction when other random views (images and cameras) replace them, for the
    same queries."""
    torch.manual_seed(0)
    model = build_model(cfg, RAY_DEPTH).to(dtype)
    gen = torch.Generator().manual_seed(1)
    v, q = random_views_and_queries(
        height=32, width=32, query_stride=4, dtype=dtype, generator=gen, **views_kw
    )
    res = world_frame_check(model, v, q, trials=trials, generator=gen)
    if not other_views:
        return res
    other, _ = random_views_and_queries(
        height=32,
        width=32,
        query_stride=4,
        dtype=dtype,
        generator=torch.Generator().manual_seed(2),
        **views_kw,
    )
    with torch.no_grad():
        res["other_views_change"] = relative_change(model(v, q).prediction, model(other, q).prediction)
    return res


@pytest.mark.parametrize("name", sorted(INVARIANT))
def test_equivariant_models_are_invariant(name, dtype):
    res = _check(INVARIANT[name], dtype, other_views=True)
    assert res["max_rel_change"] <= TOL[dtype], res
    assert (res["frame_error"] is None) == (name in WITHOUT_FRAME), res
    if res["frame_error"] is not None:
        assert res["frame_error"] <= TOL[dtype], res
    assert res["other_views_change"] > CHANGE, f"{name}: other views leave the output unchanged: {res}"


@pytest.mark.parametrize("name", sorted(BREAKING))
def test_negative_controls_change_under_world_frames(name, dtype):
    res = _check(BREAKING[name], dtype)
    assert res["max_rel_change"] > CONTROL[dtype], f"{name} should not be invariant: {res}"
    assert (res["frame_error"] is None) == (name in WITHOUT_FRAME), res
    if res["frame_error"] is not None:  # nor its canonical frame equivariant
        assert res["frame_error"] > CONTROL[dtype], f"{name} should not have an equivariant frame: {res}"


def test_canonical_frame_is_a_rotation(float64):
    model = build_model(INVARIANT["epio"], RAY_DEPTH).eval()
    v, q = random_views_and_queries(height=32, width=32, query_stride=8)
    frame = model(v, q).frame
    assert torch.allclose(frame.transpose(1, 2) @ frame, torch.eye(3).expand_as(frame), atol=1e-8)
    assert torch.allclose(torch.linalg.det(frame), torch.ones(1), atol=1e-8)


@pytest.mark.parametrize("name", ["epio", "define", "epio_equidecoder"])
def test_gradients_reach_every_parameter(name):
    cfg = {**INVARIANT, **BREAKING}[name]
    torch.manual_seed(0)
    model = build_model(cfg, RAY_DEPTH).train()
    v, q = random_views_and_queries(
        height=32, width=32, query_stride=4, generator=torch.Generator().manual_seed(0)
    )
    model(v, q).prediction.log().mean().backward()
    # a key bias adds the same q . b_K to every logit of a query: the softmax ignores it, so its gradient is
    # 0 (exactly so in the reassociated cross-attention); every other parameter must get a gradient
    params = dict(model.named_parameters())
    redundant = {n for n in params if n.endswith("to_k.bias")}
    dead = [
        n
        for n, p in params.items()
        if n not in redundant
        and (p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().max() == 0)
    ]
    assert not dead, f"parameters without gradient: {dead}"
    for n in redundant:
        p = params[n]
        assert p.grad is not None and p.grad.abs().max() <= 1e-6 * max(1.0, p.abs().max()), n


@pytest.mark.parametrize(
    "case",
    ["large_baseline_l8", "huge_baseline_radial_basis", "single_camera", "identical_cameras"],
)
def test_outputs_finite_for_extreme_valid_inputs(case):
    cfg = INVARIANT["epio_radial_basis"] if case == "huge_baseline_radial_basis" else INVARIANT["epio"]
    torch.manual_seed(0)
    model = build_model(cfg, RAY_DEPTH).eval()
    gen = torch.Generator().manual_seed(0)
    if case.startswith(("large", "huge")):
        v, q = random_views_and_queries(
            height=32,
            width=32,
            query_stride=4,
            baseline=100.0 if case.startswith("large") else 1e4,
            generator=gen,
        )
    elif case == "single_camera":  # 64 px: batch norm needs > 1 value per channel at the deepest stage
        v, q = random_views_and_queries(views=1, height=64, width=64, query_stride=8, generator=gen)
    else:
        v, q = random_views_and_queries(views=1, height=32, width=32, query_stride=4, generator=gen)
        v = Views(
            images=v.images.repeat(1, 2, 1, 1, 1),
            intrinsics=v.intrinsics.repeat(1, 2, 1, 1),
            cam_from_world=v.cam_from_world.repeat(1, 2, 1, 1),
        )
    model.train()  # token subsampling and batch-norm statistics paths too
    out_train = model(v, q)
    model.eval()
    out = model(v, q)
    assert torch.isfinite(out.prediction).all() and torch.isfinite(out_train.prediction).all()
    assert torch.isfinite(out.frame).all()
    assert (out.prediction >= 0.1 - 1e-6).all() and (out.prediction <= 10.0 + 1e-5).all()


def test_bad_inputs_raise_clear_errors():
    model = build_model(INVARIANT["epio"], RAY_DEPTH).eval()
    v, q = random_views_and_queries(height=32, width=32, query_stride=8)
    with pytest.raises(ValueError, match=r"intrinsics: expected \(B, V, 3, 3\)"):
        model.encoder(v.images, v.intrinsics[:, :1], v.cam_from_world)
    with pytest.raises(ValueError, match=r"Views.cam_from_world: expected \(1, 2, 4, 4\)"):
        Views(images=v.images, intrinsics=v.intrinsics, cam_from_world=v.cam_from_world[:, :1])
    with pytest.raises(ValueError, match=r"images: expected \(B, V, 3, H, W\)"):
        model.encoder(v.images[:, :, :2], v.intrinsics, v.cam_from_world)
    k0 = v.intrinsics.clone()
    k0[..., 0, 0] = 0.0
    with pytest.raises(ValueError, match="focal lengths fx, fy > 0"):
        Views(images=v.images, intrinsics=k0, cam_from_world=v.cam_from_world)
    with pytest.raises(ValueError, match="focal lengths fx, fy > 0"):
        model.encoder(v.images, k0, v.cam_from_world)
    with pytest.raises(ValueError, match="RayQueries: expected origins and directions of one shape"):
        type(q)(q.origins, q.directions[:, :3])

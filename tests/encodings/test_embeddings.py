"""Ray/camera and camera-rotation embeddings rotate with D(R) and ignore translations."""

import pytest
import torch
from e3nn import o3

from equiperceiver.encodings import CameraRotationEmbedding, FourierEncoding, RayCameraEmbedding
from equiperceiver.geometry import apply_world_change, invert_se3, pixel_rays, random_se3


def _cameras(b=2, v=3):
    world_from_cam = random_se3(b, v, translation_scale=0.5, dtype=torch.float64)
    k = torch.tensor([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]).expand(b, v, 3, 3)
    return k, world_from_cam


def _embed(embedding, k, world_from_cam, *, camera_frame_rays=False, centred=True):
    """Geometry in float64 (so the check isolates the embedding's own error), embedding in the test dtype.

    The negative controls: ``camera_frame_rays`` embeds the rays in each camera's frame, so the ray harmonics
    do not rotate with the world; ``centred=False`` embeds the camera centres instead of their offsets from
    the mean centre."""
    dtype = torch.get_default_dtype()
    rays, centres = pixel_rays(
        k.double(), invert_se3(world_from_cam.double()), 24, 32, stride=4
    )  # (B,V,h,w,3), (B,V,3)
    if camera_frame_rays:  # R^T r per camera
        rays = torch.einsum("bvji,bvhwj->bvhwi", world_from_cam[..., :3, :3].double(), rays)
    offsets = centres - centres.mean(dim=1, keepdim=True) if centred else centres
    return embedding(rays.to(dtype), offsets[:, :, None, None, :].to(dtype))


def _rel(out: torch.Tensor, expect: torch.Tensor) -> float:
    return float((out - expect).abs().max() / expect.abs().max())


def _world_change_errors(emb, **variant) -> dict:
    """Relative errors of the embedding of random cameras: ``rotation`` ``|PE(g x) - D(g) PE(x)|`` under a
    random world change ``g``, ``translation`` ``|PE(x + t) - PE(x)|`` under a pure translation, and
    ``moved``: how far ``PE(g x)`` is from ``PE(x)`` (the embedding is not constant)."""
    dtype = torch.get_default_dtype()
    k, world_from_cam = _cameras()
    g = random_se3(translation_scale=3.0, dtype=torch.float64)
    out = _embed(emb, k, world_from_cam, **variant)
    out_g = _embed(emb, k, apply_world_change(world_from_cam, g), **variant)
    d = emb.irreps_out.D_from_matrix(g[:3, :3].to(dtype))
    shift = random_se3(translation_scale=5.0, dtype=torch.float64)
    shift[:3, :3] = torch.eye(3)
    out_t = _embed(emb, k, apply_world_change(world_from_cam, shift), **variant)
    return {
        "rotation": float((out_g - out @ d.T).abs().max() / out.abs().max()),
        "translation": float((out_t - out).abs().max() / out.abs().max()),
        "moved": float((out_g - out).abs().max() / out.abs().max()),
    }


@pytest.mark.parametrize("radial", ["power", "basis"])
def test_ray_camera_embedding_rotates_and_ignores_translation(dtype, radial):
    err = _world_change_errors(RayCameraEmbedding(radial=radial))
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    assert err["rotation"] <= tol, err
    # a pure translation of the world leaves the embedding unchanged
    assert err["translation"] <= tol, err
    assert err["moved"] > 1e3 * tol, err  # while a rotation moves it


@pytest.mark.parametrize("radial", ["power", "basis"])
def test_ray_camera_embedding_controls_fail_the_same_checks(dtype, radial):
    """Camera-frame rays do not rotate with the world; uncentred camera centres move with translations."""
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    camera_frame = _world_change_errors(RayCameraEmbedding(radial=radial), camera_frame_rays=True)
    assert camera_frame["rotation"] > 1e3 * tol, camera_frame
    uncentred = _world_change_errors(RayCameraEmbedding(radial=radial), centred=False)
    assert uncentred["translation"] > 1e3 * tol, uncentred


def test_embedding_layout_matches_the_paper(float64):
    emb = RayCameraEmbedding()
    assert str(emb.irreps_out) == "2x1o+2x2e+2x4e+2x8e" and emb.irreps_out.dim == 68
    ray, off = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1), torch.randn(5, 3)
    out = emb(ray, off)
    # first 1o block: channel 0 = Y^1(ray), channel 1 = ||off|| Y^1(off/||off||)
    y1r = o3.spherical_harmonics(1, ray, normalize=False, normalization="component")
    y1o = o3.spherical_harmonics(1, off, normalize=False, normalization="component")
    assert torch.allclose(out[:, :3], y1r) and torch.allclose(out[:, 3:6], y1o)
    # the 'power' radial law: ||x||^l scaling at l = 8
    out2 = emb(ray, 2.0 * off)
    assert torch.allclose(out2[:, -17:], 2.0**8 * out[:, -17:])


def test_basis_radial_stays_bounded_where_power_explodes(float64):
    ray = torch.nn.functional.normalize(torch.randn(4, 3), dim=-1)
    far = torch.randn(4, 3) * 50.0
    power, basis = (
        RayCameraEmbedding(radial="power"),
        RayCameraEmbedding(radial="basis", num_radial=4, radial_max=100.0),
    )
    assert power(ray, far).abs().max() > 1e10
    assert basis(ray, far).abs().max() < 100.0
    assert torch.isfinite(basis(ray, torch.zeros(4, 3))).all()


def _camera_rotation_errors(*, cam_from_world=False) -> tuple[float, float]:
    """``(|E(g R) - D(g) E(R)|, |E(g R) - E(R)|)`` relative, for the embedding of random camera rotations
    ``R``; the negative control (``cam_from_world``) embeds the inverse rotations ``R^T``, which change to
    ``R^T g^T`` instead."""
    dtype = torch.get_default_dtype()
    emb = CameraRotationEmbedding()
    assert str(emb.irreps_out) == "3x1o+3x2e+3x4e+3x8e"
    _, world_from_cam = _cameras(2, 4)
    g = random_se3(translation_scale=2.0, dtype=torch.float64)

    def embed(w):
        rot = w[..., :3, :3]
        return emb((rot.transpose(-1, -2) if cam_from_world else rot).to(dtype))

    out, out_g = embed(world_from_cam), embed(apply_world_change(world_from_cam, g))
    d = emb.irreps_out.D_from_matrix(g[:3, :3].to(dtype))
    assert out.shape == (2, emb.irreps_out.dim)
    scale = out.abs().max()
    return float((out_g - out @ d.T).abs().max() / scale), float((out_g - out).abs().max() / scale)


def test_camera_rotation_embedding_rotates(dtype):
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    err, moved = _camera_rotation_errors()
    assert err <= tol and moved > 1e3 * tol, (err, moved)


def test_camera_rotation_embedding_of_inverse_rotations_fails_the_same_check(dtype):
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    err, _ = _camera_rotation_errors(cam_from_world=True)
    assert err > 1e3 * tol, err


def test_fourier_encoding_values(float64):
    enc = FourierEncoding(num_bands=3, max_frequency=4.0)
    x = torch.tensor([[0.25, -0.5]])
    out = enc(x)
    assert out.shape == (1, enc.output_dim(2)) == (1, 14)
    freqs = torch.tensor([1.0, 2.5, 4.0]) * torch.pi
    expect0 = torch.cat([x[:, :1], torch.sin(0.25 * freqs)[None], torch.cos(0.25 * freqs)[None]], dim=-1)
    assert torch.allclose(out[:, :7], expect0)
    log = FourierEncoding(num_bands=4, max_frequency=8.0, spacing="log", include_input=False)
    assert torch.allclose(log.frequencies / torch.pi, torch.tensor([1.0, 2.0, 4.0, 8.0]))


def test_fourier_encoding_gradient_is_the_plain_autograd_one(float64):
    """The sine/cosine backward reuses the forward's values; its gradient is autograd's of sin and cos."""
    enc = FourierEncoding(num_bands=6, max_frequency=8.0)
    x = torch.randn(2, 7, 3, requires_grad=True)
    weights = torch.randn(2, 7, enc.output_dim(3))
    (ours,) = torch.autograd.grad((enc(x) * weights).sum(), x)
    phase = x.unsqueeze(-1) * enc.frequencies
    plain = torch.cat([x.unsqueeze(-1), phase.sin(), phase.cos()], dim=-1).flatten(-2)
    (expect,) = torch.autograd.grad((plain * weights).sum(), x)
    assert torch.allclose(ours, expect, rtol=1e-12, atol=1e-12)
    assert torch.autograd.gradcheck(enc, (x,))


@pytest.mark.parametrize("bad", ["nan", "shape"])
def test_embedding_rejects_bad_rays(bad):
    emb = RayCameraEmbedding()
    rays = torch.randn(3, 3) if bad == "nan" else torch.randn(3, 2)
    if bad == "nan":
        rays[0, 0] = float("nan")
    with pytest.raises(ValueError, match="rays: expected"):
        emb(rays, torch.zeros(3, 3))


def _float32_end_to_end_errors(*, camera_frame_rays=False) -> tuple[float, float]:
    """Whole float32 path (pose arithmetic included): ``(|PE(g x) - D(g) PE(x)|, |PE(g x) - PE(x)|)``
    relative; ``camera_frame_rays`` is the negative control of :func:`_embed`."""
    emb = RayCameraEmbedding()
    k = torch.tensor([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]).expand(2, 3, 3, 3)
    world_from_cam = random_se3(2, 3, translation_scale=0.5)
    g = random_se3(translation_scale=3.0)

    def embed(w):
        rays, centres = pixel_rays(k, invert_se3(w), 24, 32, stride=4)
        if camera_frame_rays:
            rays = torch.einsum("bvji,bvhwj->bvhwi", w[..., :3, :3], rays)
        return emb(rays, (centres - centres.mean(dim=1, keepdim=True))[:, :, None, None, :])

    out, out_g = embed(world_from_cam), embed(apply_world_change(world_from_cam, g))
    d = emb.irreps_out.D_from_matrix(g[:3, :3])
    scale = out.abs().max()
    return float((out_g - out @ d.T).abs().max() / scale), float((out_g - out).abs().max() / scale)


def test_embedding_of_float32_cameras_end_to_end():
    """The error stays at float32 precision amplified by l = 8; the embedding does move (100x the bound)."""
    err, moved = _float32_end_to_end_errors()
    assert err <= 1e-4 and moved > 1e-2, (err, moved)
    # negative control: camera-frame rays fail the same check by 100x its bound
    err, _ = _float32_end_to_end_errors(camera_frame_rays=True)
    assert err > 1e-2, err

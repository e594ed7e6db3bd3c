"""Canonical-frame pieces: the Clebsch-Gordan Wigner-D equals e3nn's; Gram-Schmidt is equivariant, finite."""

import pytest
import torch
from e3nn import o3

from equiperceiver.geometry.wigner import l1_to_cartesian, rotate_irreps, wigner_d
from equiperceiver.model.frame import gram_schmidt, invariant_latents
from equiperceiver.testing import relative_change


@pytest.mark.parametrize("l", range(0, 9))
def test_wigner_d_matches_e3nn(float64, l):
    rot = o3.rand_matrix(6)
    expect = o3.Irrep(l, (-1) ** l).D_from_matrix(rot)
    assert (wigner_d(l, rot) - expect).abs().max() <= 1e-12
    if l > 0:  # negative control: the inverse rotation's matrices (a transposed-convention bug) differ
        assert (wigner_d(l, rot.transpose(-1, -2)) - expect).abs().max() > 1e-2


def test_wigner_d_float32_and_gradients_at_gimbal_lock():
    rot = torch.eye(3, requires_grad=True)  # Euler-angle parametrisations are singular here
    d = wigner_d(4, rot.unsqueeze(0))
    d.sum().backward()
    assert torch.isfinite(rot.grad).all()
    assert torch.allclose(d[0], torch.eye(9), atol=1e-5)


def test_rotate_irreps_per_type(float64):
    irreps = o3.Irreps("4x0e+3x1o+2x2e+1x8e")
    rot = o3.rand_matrix(2)
    x = irreps.randn(2, 5, -1)
    d = torch.stack([irreps.D_from_matrix(r) for r in rot])
    assert torch.allclose(rotate_irreps(x, irreps, rot), torch.einsum("bij,bnj->bni", d, x))
    # negative control: the inverse rotation is another map
    assert not torch.allclose(
        rotate_irreps(x, irreps, rot, transpose=True), torch.einsum("bij,bnj->bni", d, x)
    )
    assert torch.allclose(rotate_irreps(rotate_irreps(x, irreps, rot), irreps, rot, transpose=True), x)


IRREPS = o3.Irreps("4x0e+3x1o+2x2e+2x8e")


def _latent_frame_change(rotate_frame: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Invariant latents of random latents in a random frame ``R``, and of the latents rotated by a world
    rotation ``g`` in the frame ``g R`` (``rotate_frame``) or in ``R`` (a frame that does not follow the
    world: the negative control)."""
    x = IRREPS.randn(2, 5, -1)
    frame = o3.rand_matrix(2)
    g = o3.rand_matrix()
    x_g = x @ IRREPS.D_from_matrix(g).T
    return invariant_latents(x, IRREPS, frame), invariant_latents(
        x_g, IRREPS, g @ frame if rotate_frame else frame
    )


def test_invariant_latents_do_not_depend_on_the_world_frame(float64):
    ref, moved = _latent_frame_change()
    assert torch.allclose(moved, ref, atol=1e-12)
    assert relative_change(ref, moved) <= 1e-12
    # not a constant: other latents in the same frame give other invariants
    assert relative_change(ref, invariant_latents(IRREPS.randn(2, 5, -1), IRREPS, o3.rand_matrix(2))) > 0.1


def test_invariant_latents_in_a_frame_that_does_not_rotate_fail_the_same_check(float64):
    assert relative_change(*_latent_frame_change(rotate_frame=False)) > 0.1


WORLD_UP = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


def _frame_equivariance_error(frame_fn, v1: torch.Tensor, v2: torch.Tensor, g: torch.Tensor) -> float:
    """``max |F(g v1, g v2) - g F(v1, v2)|`` of a frame function ``F: (B, 3), (B, 3) -> (B, 3, 3)``."""
    return float((frame_fn(v1 @ g.T, v2 @ g.T) - g @ frame_fn(v1, v2)).abs().max())


def test_gram_schmidt_equivariant_and_safe(float64):
    v1, v2 = torch.randn(4, 3), torch.randn(4, 3)
    g = o3.rand_matrix()
    r = gram_schmidt(v1, v2)
    assert torch.allclose(gram_schmidt(v1 @ g.T, v2 @ g.T), g @ r, atol=1e-12)
    assert _frame_equivariance_error(gram_schmidt, v1, v2, g) <= 1e-12
    assert (gram_schmidt(v1 @ g.T, v2 @ g.T) - r).abs().max() > 0.1  # the frame does rotate
    # negative control: a frame from v1 and a fixed world "up" axis does not follow the world
    up_frame = lambda a, b: gram_schmidt(a, WORLD_UP.expand_as(a))  # noqa: E731
    assert _frame_equivariance_error(up_frame, v1, v2, g) > 0.1
    assert torch.allclose(torch.linalg.det(r), torch.ones(4))
    degenerate = [
        (torch.zeros(2, 3), torch.randn(2, 3)),
        (v1[:2], 3.0 * v1[:2]),
        (torch.zeros(2, 3), torch.zeros(2, 3)),
    ]
    for a, b in degenerate:
        a, b = a.clone().requires_grad_(True), b.clone().requires_grad_(True)
        out = gram_schmidt(a, b)
        out.sum().backward()
        assert torch.isfinite(out).all() and torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()


def test_l1_features_are_cartesian_after_conversion(float64):
    x = torch.randn(5, 3)
    y = o3.spherical_harmonics(1, x, normalize=False, normalization="component")
    assert torch.allclose(l1_to_cartesian(y), x)

"""The monomial-basis spherical harmonics equal e3nn's, with finite gradients at the origin."""

import torch
from e3nn import o3

from equiperceiver.geometry.harmonics import spherical_harmonics_cat

ORDERS = (0, 1, 2, 3, 4, 5, 6, 7, 8)


def test_equals_e3nn_on_and_off_the_sphere(float64):
    x = torch.randn(500, 3)
    x[:250] = x[:250] / x[:250].norm(dim=-1, keepdim=True)
    ref = torch.cat(
        [o3.spherical_harmonics(l, x, normalize=False, normalization="component") for l in ORDERS], dim=-1
    )
    ours = spherical_harmonics_cat(ORDERS, x)
    assert ours.shape == ref.shape
    assert (ours - ref).abs().max() <= 1e-12 * max(1.0, float(ref.abs().max()))
    assert (ours[:250] - ref[:250]).abs().max() <= 1e-12


def test_any_order_subset_and_batch_shape(float64):
    x = torch.randn(2, 3, 4, 3)
    ours = spherical_harmonics_cat((8, 1, 4), x)
    ref = torch.cat(
        [o3.spherical_harmonics(l, x, normalize=False, normalization="component") for l in (8, 1, 4)], -1
    )
    assert ours.shape == (2, 3, 4, 17 + 3 + 9)
    assert (ours - ref).abs().max() <= 1e-12 * float(ref.abs().max())


def test_gradient_matches_e3nn_and_is_finite_at_zero(float64):
    x = torch.randn(20, 3, requires_grad=True)
    (g,) = torch.autograd.grad(spherical_harmonics_cat((2, 4), x).sum(), x)
    ref = sum(o3.spherical_harmonics(l, x, normalize=False, normalization="component").sum() for l in (2, 4))
    (gr,) = torch.autograd.grad(ref, x)
    assert (g - gr).abs().max() <= 1e-10 * float(gr.abs().max())
    zero = torch.zeros(2, 3, requires_grad=True)
    spherical_harmonics_cat(ORDERS, zero).sum().backward()
    assert torch.isfinite(zero.grad).all()

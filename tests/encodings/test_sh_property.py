"""Y^l(R x) = D^l(R) Y^l(x) for the harmonics the project uses (e3nn, component normalisation)."""

import pytest
import torch
from e3nn import o3

from equiperceiver.encodings.spherical import sh_irrep, spherical_harmonics


@pytest.mark.parametrize("l", range(1, 9))
@pytest.mark.parametrize("normalize", [False, True])
def test_sh_rotate_with_wigner_d(float64, l, normalize):
    x = torch.randn(64, 3)
    for _ in range(3):
        rot = o3.rand_matrix()
        d = sh_irrep(l).D_from_matrix(rot)
        (y_rot,) = spherical_harmonics([l], x @ rot.T, normalize=normalize)
        (y,) = spherical_harmonics([l], x, normalize=normalize)
        assert (y_rot - y @ d.T).abs().max() <= 1e-10 * max(1.0, y.abs().max())


def test_sh_parity_is_minus_one_to_the_l(float64):
    x = torch.randn(16, 3)
    for l in range(1, 9):
        (y_neg,) = spherical_harmonics([l], -x, normalize=False)
        (y,) = spherical_harmonics([l], x, normalize=False)
        assert torch.allclose(y_neg, (-1) ** l * y)
        assert sh_irrep(l).p == (-1) ** l


def test_normalized_sh_of_zero_is_zero_not_nan(float64):
    ys = spherical_harmonics([1, 2, 8], torch.zeros(2, 3, requires_grad=True), normalize=True)
    total = sum(y.sum() for y in ys)
    total.backward()
    assert all(torch.isfinite(y).all() and (y == 0).all() for y in ys)

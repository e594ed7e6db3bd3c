"""Y^l(R x) = D^l(R) Y^l(x) for the harmonics the project uses (e3nn, component normalisation)."""

import pytest
import torch
from e3nn import o3

from equiperceiver.encodings.spherical import sh_irrep, spherical_harmonics

# the negative control's input map: an anisotropic stretch (random rotations do not commute with it)
STRETCH = torch.tensor([1.0, 1.0, 1.5], dtype=torch.float64)


def _sh_rotation_error(func, l: int, x: torch.Tensor, rot: torch.Tensor) -> tuple[float, float]:
    """``(|f(R x) - D^l(R) f(x)|, |f(R x) - f(x)|)``, each over ``max(1, |f(x)|)``, for ``f: (N, 3) ->
    (N, 2l+1)``."""
    d = sh_irrep(l).D_from_matrix(rot)
    y_rot, y = func(x @ rot.T), func(x)
    scale = max(1.0, float(y.abs().max()))
    return float((y_rot - y @ d.T).abs().max()) / scale, float((y_rot - y).abs().max()) / scale


@pytest.mark.parametrize("l", range(1, 9))
@pytest.mark.parametrize("normalize", [False, True])
def test_sh_rotate_with_wigner_d(float64, l, normalize):
    x = torch.randn(64, 3)
    harmonics = lambda x: spherical_harmonics([l], x, normalize=normalize)[0]  # noqa: E731
    # negative control: the same harmonics of a stretched input are not equivariant
    stretched = lambda x: harmonics(x * STRETCH)  # noqa: E731
    for _ in range(3):
        rot = o3.rand_matrix()
        err, moved = _sh_rotation_error(harmonics, l, x, rot)
        assert err <= 1e-10
        assert moved > 1e-2  # the harmonics do rotate
        control, _ = _sh_rotation_error(stretched, l, x, rot)
        assert control > 1e-2


def test_sh_parity_is_minus_one_to_the_l(float64):
    x = torch.randn(16, 3)
    for l in range(1, 9):
        (y_neg,) = spherical_harmonics([l], -x, normalize=False)
        (y,) = spherical_harmonics([l], x, normalize=False)
        assert torch.allclose(y_neg, (-1) ** l * y)
        assert y.abs().max() > 0.1 and not torch.allclose(y_neg, -((-1) ** l) * y)  # the wrong parity fails
        assert sh_irrep(l).p == (-1) ** l


def test_normalized_sh_of_zero_is_zero_not_nan(float64):
    ys = spherical_harmonics([1, 2, 8], torch.zeros(2, 3, requires_grad=True), normalize=True)
    total = sum(y.sum() for y in ys)
    total.backward()
    assert all(torch.isfinite(y).all() and (y == 0).all() for y in ys)

"""e3nn's real spherical harmonics by a Clebsch-Gordan recurrence: a few kernels for any set of orders.

``Y^l`` (e3nn, ``normalize=False``, ``"component"``) is a harmonic homogeneous polynomial of degree ``l``.
The type-``l`` part of ``Y^a(x) ⊗ Y^b(x)`` with ``a + b = l`` is one too, and it transforms with ``D^l``,
so by Schur's lemma it is ``Y^l(x)`` times a constant: ``Y^l(x) = k_l (Y^a(x) ⊗ Y^b(x)) C`` with ``C``
e3nn's ``wigner_3j(a, b, l)`` (the same coupling :mod:`~equiperceiver.geometry.wigner` builds ``D^l``
with) and ``k_l`` fitted once in float64 from e3nn's own harmonics. An identity of polynomials, so it
holds off the sphere too. Splitting ``l`` in halves gives ``Y^2, Y^4, Y^8`` in one product and one
matrix product each; the harmonics are built feature-major (``(2l+1, rows)``), where the outer products
are long contiguous rows. e3nn's generated code runs about 2000 element-wise kernels for ``l <= 8``.
"""

from __future__ import annotations

import functools
from typing import Sequence

import torch
from e3nn import o3

from equiperceiver.geometry.wigner import coupling, halves


def _e3nn_harmonics(l: int, x: torch.Tensor) -> torch.Tensor:
    return o3.spherical_harmonics(l, x, normalize=False, normalization="component")


@functools.lru_cache(maxsize=None)
def _product_coefficients(l: int) -> torch.Tensor:
    """Float64 ``(2l+1, (2a+1)(2b+1))`` with ``Y^l(x) = M vec(Y^a(x) ⊗ Y^b(x))`` for ``a, b = halves(l)``
    (``M = k_l C^T``); ``Y^1(x) = M x`` for ``l = 1``."""
    if l == 1:
        return _e3nn_harmonics(1, torch.eye(3, dtype=torch.float64)).T
    a, b = halves(l)
    points = torch.randn(64, 3, generator=torch.Generator().manual_seed(l), dtype=torch.float64)
    ya, yb = _e3nn_harmonics(a, points), _e3nn_harmonics(b, points)
    coupled = (ya[:, :, None] * yb[:, None, :]).flatten(1) @ coupling(l)
    target = _e3nn_harmonics(l, points)
    scale = (coupled * target).sum() / (coupled * coupled).sum()
    return (scale * coupling(l)).T


_cache: dict = {}


def _coefficients_on(l: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    key = (l, dtype, device)
    if key not in _cache:
        _cache[key] = _product_coefficients(l).to(device=device, dtype=dtype)
    return _cache[key]


def harmonic_blocks(orders: Sequence[int], x: torch.Tensor) -> list[torch.Tensor]:
    """``[Y^l(x) for l in orders]``, each ``(..., 2l+1)`` (a transposed view of a feature-major
    ``(2l+1, rows)`` tensor): e3nn's ``spherical_harmonics(l, x, normalize=False, normalization="component")``
    for each ``l >= 0`` in ``orders``, in any order.

    Evaluated in ``x``'s dtype even under autocast (high orders need the precision).
    """
    orders = tuple(int(l) for l in orders)
    if x.shape[-1] != 3:
        raise ValueError(f"spherical harmonics: expected points (..., 3), got {tuple(x.shape)}")
    points = x.reshape(-1, 3).T  # (3, rows)
    rows = points.shape[1]
    done: dict[int, torch.Tensor] = {}  # l -> Y^l (2l+1, rows)

    def harmonic(l: int) -> torch.Tensor:
        if l not in done:
            if l == 0:
                done[0] = points.new_ones(1, rows)
            elif l == 1:
                done[1] = _coefficients_on(1, x.dtype, x.device) @ points
            else:
                a, b = halves(l)
                outer = (harmonic(a)[:, None, :] * harmonic(b)[None, :, :]).view(-1, rows)
                done[l] = _coefficients_on(l, x.dtype, x.device) @ outer
        return done[l]

    with torch.autocast(x.device.type, enabled=False):
        return [harmonic(l).T.view(*x.shape[:-1], 2 * l + 1) for l in orders]


def spherical_harmonics_cat(orders: Sequence[int], x: torch.Tensor) -> torch.Tensor:
    """``cat_l Y^l(x)``: ``(..., 3) -> (..., sum_l (2l+1))`` (:func:`harmonic_blocks`, concatenated)."""
    return torch.cat(harmonic_blocks(orders, x), dim=-1)

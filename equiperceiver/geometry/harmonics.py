"""e3nn's real spherical harmonics evaluated as ``monomials(x) @ C``: a handful of kernels for any order.

``Y^l`` (e3nn, ``normalize=False``, ``"component"``) is a homogeneous polynomial of degree ``l`` in
``x, y, z``; its coefficients in the monomial basis ``x^a y^b z^c`` (``a + b + c = l``) are fitted
once, in float64, from e3nn's own harmonics on a fixed point set (exact up to rounding: the monomials
of degree ``l`` are linearly independent on the sphere). e3nn's generated code runs hundreds of
small element-wise kernels per call (about 2000 for ``l <= 8``, 6000 with the backward pass); this
runs about fifteen.
"""

from __future__ import annotations

import functools
from typing import Sequence

import torch
from e3nn import o3


def _monomials(l: int) -> list[tuple[int, int, int]]:
    return [(a, b, l - a - b) for a in range(l, -1, -1) for b in range(l - a, -1, -1)]


@functools.lru_cache(maxsize=None)
def _fit(l: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Exponents ``(n, 3)`` and float64 coefficients ``(n, 2l+1)`` with ``Y^l(x) = prod_k x_k^e_k @ C``."""
    exps = torch.tensor(_monomials(l), dtype=torch.float64)
    gen = torch.Generator().manual_seed(l)
    points = torch.randn(8 * len(exps) + 16, 3, generator=gen, dtype=torch.float64)
    points = points / points.norm(dim=-1, keepdim=True)
    mono = (points[:, None, :] ** exps[None]).prod(-1)  # (N, n)
    target = o3.spherical_harmonics(l, points, normalize=False, normalization="component")
    coeff = torch.linalg.lstsq(mono, target, driver="gelsd").solution
    return exps.long(), coeff


@functools.lru_cache(maxsize=None)
def _plan(orders: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Gather indices ``(3, n_mono)`` into the stacked powers and the block coefficient matrix."""
    lmax = max(orders)
    exps, blocks = [], []
    for l in orders:
        e, c = _fit(l)
        exps.append(e)
        blocks.append(c)
    exps = torch.cat(exps)  # (n_mono, 3)
    index = exps.T + torch.arange(3)[:, None] * (lmax + 1)  # into powers flattened as (3, lmax + 1)
    return index, torch.block_diag(*blocks)


_cache: dict = {}


def _plan_on(
    orders: tuple[int, ...], dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    key = (orders, dtype, device)
    if key not in _cache:
        index, coeff = _plan(orders)
        _cache[key] = (index.to(device), coeff.to(device=device, dtype=dtype))
    return _cache[key]


def spherical_harmonics_cat(orders: Sequence[int], x: torch.Tensor) -> torch.Tensor:
    """``cat_l Y^l(x)``: ``(..., 3) -> (..., sum_l (2l+1))``, e3nn's ``spherical_harmonics(l, x,
    normalize=False, normalization="component")`` for each ``l`` in ``orders`` (any order of ``l >= 0``).

    Evaluated in ``x``'s dtype even under autocast (high orders need the precision).
    """
    orders = tuple(int(l) for l in orders)
    if x.shape[-1] != 3:
        raise ValueError(f"spherical harmonics: expected points (..., 3), got {tuple(x.shape)}")
    lmax = max(orders)
    index, coeff = _plan_on(orders, x.dtype, x.device)
    powers = [torch.ones_like(x), x]
    for _ in range(lmax - 1):
        powers.append(powers[-1] * x)
    # (rows, 3 (lmax+1)): entry k (lmax+1) + e = x_k^e; one 2-D gather picks (x^a, y^b, z^c) per monomial
    stacked = torch.stack(powers[: lmax + 1], dim=-1).reshape(-1, 3 * (lmax + 1))
    factors = stacked.index_select(1, index.flatten()).view(-1, 3, index.shape[1])
    mono = factors[:, 0] * factors[:, 1] * factors[:, 2]
    with torch.autocast(x.device.type, enabled=False):
        return (mono @ coeff).view(*x.shape[:-1], coeff.shape[1])

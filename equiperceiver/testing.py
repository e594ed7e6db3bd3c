"""Equivariance checks usable from tests, benchmarks and the CLI (in the spirit of ``e3nn.util.test``)."""

from __future__ import annotations

from typing import Callable

import torch
from e3nn import o3


def relative_change(reference: torch.Tensor, other: torch.Tensor) -> float:
    """``max |reference - other| / max |reference|`` (0 when both are 0)."""
    scale = reference.abs().max()
    diff = (reference - other).abs().max()
    if scale == 0:
        return float(diff)
    return float(diff / scale)


def rotation_equivariance_error(
    func: Callable[[torch.Tensor], torch.Tensor],
    irreps_in: o3.Irreps,
    irreps_out: o3.Irreps,
    *,
    batch_shape: tuple[int, ...] = (4, 7),
    trials: int = 3,
    dtype: torch.dtype | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Largest relative ``|f(D_in(g) x) - D_out(g) f(x)|`` over ``trials`` random rotations ``g``.

    Inputs are Gaussian ``(*batch_shape, irreps_in.dim)``; Wigner matrices come from e3nn
    (``Irreps.D_from_matrix``) and are built in ``dtype``.
    """
    dtype = dtype or torch.get_default_dtype()
    irreps_in, irreps_out = o3.Irreps(irreps_in), o3.Irreps(irreps_out)
    worst = 0.0
    with torch.no_grad():
        worst = _worst_rotation_error(func, irreps_in, irreps_out, batch_shape, trials, dtype, generator)
    return worst


def _worst_rotation_error(func, irreps_in, irreps_out, batch_shape, trials, dtype, generator) -> float:
    worst = 0.0
    for _ in range(trials):
        x = torch.randn(*batch_shape, irreps_in.dim, dtype=dtype, generator=generator)
        g = o3.rand_matrix(dtype=dtype)
        d_in = irreps_in.D_from_matrix(g).to(dtype)
        d_out = irreps_out.D_from_matrix(g).to(dtype)
        worst = max(worst, relative_change(func(x) @ d_out.T, func(x @ d_in.T)))
    return worst

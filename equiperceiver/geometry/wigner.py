"""Wigner-D matrices ``D^l(R)`` in e3nn's basis, computed from e3nn's spherical harmonics.

``Y^l(R x) = D^l(R) Y^l(x)`` for every ``x``, so with a fixed set ``X`` of ``N >= 2l+1`` points whose
harmonics have full rank, ``D^l(R) = Y^l(R X) Y^l(X)^+``. Unlike e3nn's ``Irrep.D_from_matrix`` (Euler
angles), this is a polynomial in the entries of ``R``: smooth everywhere (no gimbal-lock
gradients), batched, in the dtype of ``R``, and finite for the near-degenerate frames a network can
produce. It agrees with ``Irrep.D_from_matrix`` to float precision (tested).
"""

from __future__ import annotations

import functools

import torch
from e3nn import o3

from equiperceiver.geometry.harmonics import spherical_harmonics_cat


@functools.lru_cache(maxsize=None)
def _fit(l: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Fixed sample points ``(N, 3)`` and the pseudo-inverse ``(N, 2l+1)`` of their harmonics (float64)."""
    n = 2 * (2 * l + 1)
    # Fibonacci sphere: deterministic, well spread, full rank for every l
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * torch.pi * (3.0 - 5.0**0.5)
    r = torch.sqrt(1.0 - z * z)
    points = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1)
    y = o3.spherical_harmonics(l, points, normalize=False, normalization="component")  # (N, 2l+1)
    return points, torch.linalg.pinv(y.T)  # Y(X) is (2l+1, N); right inverse (N, 2l+1)


def wigner_d(l: int, rotation: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations -> ``(..., 2l+1, 2l+1)`` Wigner-D in e3nn's real basis."""
    if l == 0:
        return torch.ones(rotation.shape[:-2] + (1, 1), dtype=rotation.dtype, device=rotation.device)
    points, pinv = _fit(l)
    points, pinv = points.to(rotation), pinv.to(rotation)
    rotated = torch.einsum("...ij,nj->...ni", rotation, points)  # (..., N, 3)
    y = spherical_harmonics_cat((l,), rotated)  # (..., N, 2l+1)
    return y.transpose(-1, -2) @ pinv


def irreps_wigner_blocks(irreps: o3.Irreps, rotation: torch.Tensor) -> dict[int, torch.Tensor]:
    """``{l: D^l(R)}`` for every distinct ``l`` in ``irreps`` (``(..., 2l+1, 2l+1)`` each)."""
    return {l: wigner_d(l, rotation) for l in sorted({ir.l for _, ir in o3.Irreps(irreps)})}


def rotate_irreps(
    x: torch.Tensor, irreps: o3.Irreps, rotation: torch.Tensor, *, transpose: bool = False
) -> torch.Tensor:
    """Apply ``D^l(R)`` (or ``D^l(R)^T`` with ``transpose=True``) to every type-``l`` block, per type.

    Args:
        x: ``(B, ..., irreps.dim)`` features.
        rotation: ``(B, 3, 3)``, one rotation per batch element (broadcast over the middle dims).
    """
    irreps = o3.Irreps(irreps)
    blocks = irreps_wigner_blocks(irreps, rotation)
    shape = x.shape
    x = x.reshape(shape[0], -1, shape[-1])
    out = []
    for (mul, ir), chunk in zip(irreps, x.split([mul * ir.dim for mul, ir in irreps], dim=-1)):
        if ir.l == 0:
            out.append(chunk)
            continue
        d = blocks[ir.l]  # (B, 2l+1, 2l+1)
        # row-vector layout: x_row @ D^T == D x ; x_row @ D == D^T x
        mat = d if transpose else d.transpose(-1, -2)
        rot = torch.einsum("bncm,bmk->bnck", chunk.reshape(shape[0], -1, mul, ir.dim), mat)
        out.append(rot.reshape(shape[0], -1, mul * ir.dim))
    return torch.cat(out, dim=-1).reshape(shape)


@functools.lru_cache(maxsize=None)
def _l1_to_cartesian() -> torch.Tensor:
    y = o3.spherical_harmonics(
        1, torch.eye(3, dtype=torch.float64), normalize=False, normalization="component"
    )
    return torch.linalg.inv(y.T)  # Y^1(x) = A x with A = Y^1(I)^T


def l1_to_cartesian(v: torch.Tensor) -> torch.Tensor:
    """A type-1 (``1o``) feature ``(..., 3)`` in e3nn's basis -> the Cartesian vector it represents."""
    return v @ _l1_to_cartesian().to(v).T

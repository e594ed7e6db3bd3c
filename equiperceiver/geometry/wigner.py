"""Wigner-D matrices ``D^l(R)`` in e3nn's basis, built from ``D^1`` with e3nn's Clebsch-Gordan coefficients.

``D^1(R)`` is ``R`` in e3nn's ``1o`` basis. The type-``l`` part of the tensor product of types ``a`` and
``b = l - a`` transforms with ``D^l``: with ``C`` the ``((2a+1)(2b+1), 2l+1)`` coefficients
(``o3.wigner_3j(a, b, l)``, columns normalised), ``D^l(R) = C^T (D^a(R) ⊗ D^b(R)) C``. Splitting ``l``
in halves gives ``D^2, D^4, D^8`` in three small products each. Unlike e3nn's ``Irrep.D_from_matrix``
(Euler angles), this is a polynomial in the entries of ``R``: smooth everywhere (no gimbal-lock
gradients), batched, in the dtype of ``R``, and a handful of kernels (forward and backward) for all the
orders of a latent. It agrees with ``Irrep.D_from_matrix`` to float precision (tested).

This is the PyTorch reference; :class:`equiperceiver.nn.rotation.IrrepsRotation` runs :func:`rotate_irreps`
as a fused op where it can.
"""

from __future__ import annotations

import functools

import torch
from e3nn import o3


def halves(l: int) -> tuple[int, int]:
    a = (l + 1) // 2
    return a, l - a


@functools.lru_cache(maxsize=None)
def coupling(l: int) -> torch.Tensor:
    """``((2a+1)(2b+1), 2l+1)`` float64 coefficients coupling types ``a, b = halves(l)`` to ``l``,
    with orthonormal columns."""
    a, b = halves(l)
    c = o3.wigner_3j(a, b, l, dtype=torch.float64).reshape((2 * a + 1) * (2 * b + 1), 2 * l + 1)
    return c / c.norm(dim=0, keepdim=True)


@functools.lru_cache(maxsize=None)
def _coupling_as(l: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return coupling(l).to(device=device, dtype=dtype)


@functools.lru_cache(maxsize=None)
def _cartesian_as(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """``(A^-1, A)`` with ``v_cartesian = A v_e3nn`` for type 1, in ``dtype`` on ``device``."""
    a = l1_cartesian_matrix()
    return torch.linalg.inv(a).to(device=device, dtype=dtype), a.to(device=device, dtype=dtype)


def _wigner(l: int, rotation: torch.Tensor, done: dict[int, torch.Tensor]) -> torch.Tensor:
    if l not in done:
        if l == 0:
            done[0] = torch.ones(rotation.shape[:-2] + (1, 1), dtype=rotation.dtype, device=rotation.device)
        elif l == 1:
            from_cartesian, to_cartesian = _cartesian_as(rotation.dtype, rotation.device)
            done[1] = from_cartesian @ rotation @ to_cartesian
        else:
            a, b = halves(l)
            da, db = _wigner(a, rotation, done), _wigner(b, rotation, done)
            na, nb = 2 * a + 1, 2 * b + 1
            kron = (da[..., :, None, :, None] * db[..., None, :, None, :]).reshape(
                rotation.shape[:-2] + (na * nb, na * nb)
            )
            c = _coupling_as(l, rotation.dtype, rotation.device)
            done[l] = c.T @ kron @ c
    return done[l]


def wigner_d(l: int, rotation: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations -> ``(..., 2l+1, 2l+1)`` Wigner-D in e3nn's real basis."""
    return _wigner(l, rotation, {})


def irreps_wigner_blocks(irreps: o3.Irreps, rotation: torch.Tensor) -> dict[int, torch.Tensor]:
    """``{l: D^l(R)}`` for every distinct ``l`` in ``irreps`` (``(..., 2l+1, 2l+1)`` each); the orders in
    between (e.g. ``D^2`` for ``D^4``) are computed once."""
    done: dict[int, torch.Tensor] = {}
    return {l: _wigner(l, rotation, done) for l in sorted({ir.l for _, ir in o3.Irreps(irreps)})}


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
    # split, not slices: the backward is one cat (a slice's zero-fills a whole gradient per block)
    for (mul, ir), chunk in zip(irreps, x.split([mul * ir.dim for mul, ir in irreps], dim=-1)):
        if ir.l == 0:
            out.append(chunk)
            continue
        d = blocks[ir.l]  # (B, 2l+1, 2l+1)
        # row-vector layout: x_row @ D^T == D x ; x_row @ D == D^T x
        mat = d if transpose else d.transpose(-1, -2)
        out.append((chunk.reshape(shape[0], -1, ir.dim) @ mat).reshape(chunk.shape))
    return torch.cat(out, dim=-1).reshape(shape)


@functools.lru_cache(maxsize=None)
def l1_cartesian_matrix() -> torch.Tensor:
    """Float64 ``A (3, 3)`` with ``v_cartesian = A v_e3nn`` for a type-1 feature."""
    y = o3.spherical_harmonics(
        1, torch.eye(3, dtype=torch.float64), normalize=False, normalization="component"
    )
    return torch.linalg.inv(y.T)  # Y^1(x) = A x with A = Y^1(I)^T


def l1_to_cartesian(v: torch.Tensor) -> torch.Tensor:
    """A type-1 (``1o``) feature ``(..., 3)`` in e3nn's basis -> the Cartesian vector it represents."""
    return v @ l1_cartesian_matrix().to(v).T

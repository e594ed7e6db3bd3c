"""Irrep features read as spherical-harmonic coefficients of functions on the sphere, and back.

Each channel ``c`` of type ``l`` of ``irreps`` is the function ``S_c(x) = Y^l(x)^T H_c`` with e3nn's real
harmonics in ``"norm"`` normalisation (``|Y^l(x)| = 1``), so a sample has the scale of one component of
``H_c`` whatever ``l`` is. Under a rotation ``g`` the coefficients become ``D^l(g) H_c`` and the function
``S_c(g^-1 x)``: the sphere rotates with the features.

Parity: ``Y^l(-x) = (-1)^l Y^l(x)``, so a sphere function's type-``l`` coefficients have parity ``(-1)^l``
(``0e, 1o, 2e, 3o, 4e``: all of EPIO's latents and tokens). Irreps of the other parity (``1e``, ``0o``) would
be the coefficients of a function that also flips sign under inversion, and per-sample layers mixing the two
kinds would make the parity labels meaningless; they are refused (:func:`check_sphere_parity`) rather than
given a second grid signal. Rotations alone (what the model claims) would not notice either way.

The samples are e3nn's ``(beta, alpha)`` grid (``o3.ToS2Grid``: ``res_beta`` betas at
``pi (i + 1/2) / res_beta``, ``res_alpha`` equally spaced alphas) with ``o3.FromS2Grid``'s Kostelec-Rockmore
quadrature weights (computed here in float64): for functions of band limit ``L`` with
``res_beta >= 2 (L + 1)`` and ``res_alpha >= 2 L + 1`` the forward transform of the samples returns the
coefficients exactly (to float rounding). Pointwise operations on the samples commute with rotations, but
a nonlinearity makes frequencies above the band limit, which the forward transform aliases: equivariance
then holds up to sampling, and the error falls as the grid gets finer.
"""

from __future__ import annotations

import math

import torch
from e3nn import o3
from torch import nn


def check_sphere_parity(irreps: o3.Irreps, what: str) -> None:
    """Raise ValueError naming ``what`` unless every irrep of ``irreps`` has parity ``(-1)^l``."""
    wrong = [str(ir) for _, ir in o3.Irreps(irreps) if ir.p != (-1) ** ir.l]
    if wrong:
        raise ValueError(
            f"{what}: a sphere function's type-l coefficients have parity (-1)^l (0e, 1o, 2e, 3o, 4e, ...); "
            f"got {', '.join(dict.fromkeys(wrong))} in {irreps}"
        )


def grid_shape(resolution: int, band_limit: int) -> tuple[int, int]:
    """``(res_beta, res_alpha)`` of a grid with ``resolution`` betas (``res_alpha = resolution - 1``) for
    functions of band limit ``band_limit``; raises ValueError when the grid cannot hold them."""
    if resolution % 2 or resolution < 2 * (band_limit + 1):
        raise ValueError(
            f"sphere_grid.resolution: expected an even number >= 2 (l_max + 1) = {2 * (band_limit + 1)} "
            f"for band limit l_max = {band_limit}, got {resolution}"
        )
    return resolution, resolution - 1


def beta_weights(res_beta: int) -> torch.Tensor:
    """Float64 Kostelec-Rockmore quadrature weights ``(res_beta,)`` of e3nn's betas
    ``pi (j + 1/2) / res_beta``, summing to 1: the formula of e3nn's ``FromS2Grid``, which evaluates it in the
    default dtype (float32 rounding, visible as a 1e-7 floor of float64 equivariance errors)."""
    b = res_beta // 2
    j = torch.arange(2 * b, dtype=torch.float64)[:, None]
    k = torch.arange(b, dtype=torch.float64)[None, :]
    inner = (torch.sin((2 * j + 1) * (2 * k + 1) * math.pi / (4 * b)) / (2 * k + 1)).sum(dim=1)
    w = torch.sin(math.pi * (2 * j[:, 0] + 1) / (4 * b)) * inner
    return w / w.sum()


@torch.no_grad()
def s2_grid_matrices(band_limit: int, resolution: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Float64 ``(points (S, 3), weights (S,), harmonics (S, (L+1)^2))`` of e3nn's grid (``o3.ToS2Grid``,
    beta-major): the sample directions, quadrature weights summing to 1 (``sum_s w_s f(x_s)`` is the mean of
    ``f`` over the sphere, exactly for the product of two functions of band limit ``L``) and ``Y^l(x_s)``
    for ``l <= L`` in ``"norm"`` normalisation."""
    res_beta, res_alpha = grid_shape(resolution, band_limit)
    to_grid = o3.ToS2Grid(band_limit, (res_beta, res_alpha), normalization="integral", dtype=torch.float64)
    dim = (band_limit + 1) ** 2
    samples = res_beta * res_alpha
    # "integral" harmonics integrate to 1 over the sphere: Y_norm = sqrt(4 pi / (2l+1)) Y_integral
    scale = torch.cat(
        [
            torch.full((2 * l + 1,), math.sqrt(4 * math.pi / (2 * l + 1)), dtype=torch.float64)
            for l in range(band_limit + 1)
        ]
    )
    harmonics = to_grid(torch.eye(dim, dtype=torch.float64)).reshape(dim, samples).T * scale
    weights = (beta_weights(res_beta)[:, None] / res_alpha).expand(res_beta, res_alpha).reshape(samples)
    return to_grid.grid.reshape(samples, 3).double(), weights.contiguous(), harmonics


def sphere_harmonics(orders: list[int], points: torch.Tensor) -> torch.Tensor:
    """``cat_l Y^l(x)`` in ``"norm"`` normalisation at unit ``points (..., 3)`` -> ``(..., sum (2l+1))``."""
    return o3.spherical_harmonics(list(orders), points, normalize=True, normalization="norm")


def irreps_on_sphere(x: torch.Tensor, irreps: o3.Irreps, points: torch.Tensor) -> torch.Tensor:
    """Sphere functions of the features at given points: ``x (..., irreps.dim)`` (e3nn layout),
    ``points (P, 3)`` unit directions -> ``S (..., C, P)`` with ``C = irreps.num_irreps`` channels in the
    order of ``irreps``; ``S[..., c, p] = Y^l(points[p])^T H_c``."""
    irreps = o3.Irreps(irreps)
    chunks = []
    for (mul, ir), chunk in zip(irreps, x.split([mul * ir.dim for mul, ir in irreps], dim=-1)):
        y = sphere_harmonics([ir.l], points.to(x.dtype))  # (P, 2l+1)
        chunks.append(chunk.unflatten(-1, (mul, ir.dim)) @ y.T)
    return torch.cat(chunks, dim=-2)


class SphereGrid(nn.Module):
    """Irreps <-> samples on e3nn's grid of ``resolution x (resolution - 1)`` directions.

    ``to_grid``: ``(B, N, irreps.dim)`` -> ``(B, N, S, C)`` (channels last: per-sample layers act on the
    last axis), ``C = irreps.num_irreps``. ``from_grid``: ``(B, N, S, C)`` -> ``(B, N, irreps.dim)``, the
    type-``l_c`` coefficients of channel ``c``: ``H_c = (2l+1) sum_s w_s S_c(x_s) Y^l(x_s)``. With
    ``resolution >= 2 (L + 1)`` (``L`` the band limit, at least the largest ``l`` of ``irreps``),
    ``from_grid(to_grid(x)) == x``. ``grid_tensor("weights", x)``: the quadrature weights ``(S,)`` (sum 1).

    Both transforms are one matrix product over the samples: every channel's coefficients are placed in the
    ``D = sum_l (2l+1)`` rows of the irreps' distinct types (``spectrum``, zero in the other types' rows),
    ``(S, D) @ (..., D, C)`` samples them all at once and ``(D, S) @ (..., S, C)`` transforms them back,
    of which each channel keeps its own type's rows.
    """

    def __init__(self, irreps: o3.Irreps, *, resolution: int, band_limit: int | None = None):
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        check_sphere_parity(self.irreps, "sphere grid irreps")
        lmax = max(ir.l for _, ir in self.irreps)
        self.band_limit = lmax if band_limit is None else band_limit
        if self.band_limit < lmax:
            raise ValueError(f"sphere grid: band limit {self.band_limit} below the irreps' l_max {lmax}")
        self.resolution = resolution
        points, weights, harmonics = s2_grid_matrices(self.band_limit, resolution)
        self.num_samples = points.shape[0]
        self.num_channels = self.irreps.num_irreps
        self.orders = sorted({ir.l for _, ir in self.irreps})
        self.rows = {}  # l -> first row of type l in the spectrum
        for l in self.orders:
            self.rows[l] = sum(2 * k + 1 for k in self.orders if k < l)
        self.spectrum_dim = sum(2 * l + 1 for l in self.orders)
        y = torch.cat([harmonics[:, l * l : (l + 1) ** 2] for l in self.orders], dim=-1)  # (S, D)
        degree = torch.cat([torch.full((2 * l + 1,), 2.0 * l + 1, dtype=torch.float64) for l in self.orders])
        # float64 on the CPU, cast once per dtype and device (not buffers: a float32 model moved to float64
        # keeps the exact grid)
        self._grid64 = {
            "points": points,
            "weights": weights,
            "harmonics": harmonics,
            "sample": y,  # (S, D): spectrum -> samples
            "transform": (y * weights[:, None] * degree).T.contiguous(),  # (D, S): samples -> spectrum
        }
        self._cast: dict = {}

    def grid_tensor(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """``points (S, 3)``, ``weights (S,)``, ``harmonics (S, (L+1)^2)``, ``sample (S, D)`` or
        ``transform (D, S)``, in ``like``'s dtype and device."""
        key = (name, like.dtype, like.device)
        if key not in self._cast:
            self._cast[key] = self._grid64[name].to(dtype=like.dtype, device=like.device)
        return self._cast[key]

    def block_harmonics(self, l: int, like: torch.Tensor) -> torch.Tensor:
        """``Y^l`` at the samples ``(S, 2l+1)``, in ``like``'s dtype and device."""
        return self.grid_tensor("harmonics", like)[:, l * l : (l + 1) ** 2]

    def spectrum(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., irreps.dim)`` -> ``(..., D, C)``: channel ``c``'s coefficients in its type's rows."""
        d_all = self.spectrum_dim
        blocks = []
        for (mul, ir), chunk in zip(self.irreps, x.split([mul * ir.dim for mul, ir in self.irreps], dim=-1)):
            block = chunk.unflatten(-1, (mul, ir.dim)).transpose(-1, -2)  # (..., 2l+1, mul)
            top = self.rows[ir.l]
            blocks.append(torch.nn.functional.pad(block, (0, 0, top, d_all - top - ir.dim)))
        return torch.cat(blocks, dim=-1)

    def to_grid(self, x: torch.Tensor) -> torch.Tensor:
        return torch.matmul(self.grid_tensor("sample", x), self.spectrum(x))

    def from_grid(self, samples: torch.Tensor) -> torch.Tensor:
        spectrum = torch.matmul(self.grid_tensor("transform", samples), samples)  # (..., D, C)
        out, channel = [], 0
        for mul, ir in self.irreps:
            top = self.rows[ir.l]
            block = spectrum[..., top : top + ir.dim, channel : channel + mul]  # (..., 2l+1, mul)
            out.append(block.transpose(-1, -2).flatten(-2))
            channel += mul
        return torch.cat(out, dim=-1)

    def extra_repr(self) -> str:
        return (
            f"{self.irreps}, band limit {self.band_limit}, grid {self.resolution}x{self.resolution - 1} "
            f"({self.num_samples} samples)"
        )

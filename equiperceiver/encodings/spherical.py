"""Spherical-harmonic embeddings of rays, camera centres and camera rotations (rotation-equivariant).

All harmonics use e3nn's component normalisation and parity ``(-1)^l`` (``1o, 2e, 3o, 4e, ...``),
so a rotation ``g`` of the world acts on type ``l`` as ``D^l(g)``.
"""

from __future__ import annotations

from typing import Sequence

import torch
from e3nn import o3
from torch import nn

from equiperceiver.geometry.harmonics import harmonic_blocks


def sh_irrep(l: int) -> o3.Irrep:
    """The irrep of ``Y^l``: ``l`` with parity ``(-1)^l``."""
    return o3.Irrep(l, (-1) ** l)


def spherical_harmonics(orders: Sequence[int], x: torch.Tensor, *, normalize: bool) -> list[torch.Tensor]:
    """``[Y^l(x) for l in orders]``, each ``(..., 2l+1)``.

    ``normalize=False`` gives e3nn's homogeneous polynomials ``||x||^l Y^l(x/||x||)`` (the paper's
    radial scaling); ``normalize=True`` evaluates on ``x/||x||`` with a safe norm, so ``x = 0`` maps to 0
    for ``l >= 1`` instead of NaN.
    """
    if normalize:
        x = x / torch.sqrt((x * x).sum(-1, keepdim=True) + torch.finfo(x.dtype).tiny ** 0.5)
    return harmonic_blocks(orders, x)


def _check_points(x: torch.Tensor, name: str) -> None:
    if x.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name}: expected finite values, got non-finite entries")


class GaussianBasis(nn.Module):
    """``num`` invariant Gaussian bases of a distance: centres spread evenly over ``[0, radial_max]``, width
    their spacing. ``dist (..., 1)`` -> ``(..., num)``."""

    def __init__(self, num: int, radial_max: float):
        super().__init__()
        self.register_buffer("centres", torch.linspace(0.0, radial_max, num), persistent=False)
        self.width = radial_max / max(num - 1, 1)

    def forward(self, dist: torch.Tensor) -> torch.Tensor:
        return torch.exp(-(((dist - self.centres.to(dist)) / self.width) ** 2))


class OffsetHarmonics(nn.Module):
    """Per order ``l``, the type-``l`` channels of offsets ``x (..., 3)`` with their radial treatment:

    * ``"power"`` (paper default): ``||x||^l Y^l(x / ||x||)``; 1 channel per order.
    * ``"basis"``: ``Y^l(x / ||x||)`` times ``num_radial`` :class:`GaussianBasis` of ``||x||`` (centres
      over ``[0, radial_max]``); ``num_radial`` channels per order. Bounded at any scale, unlike ``||x||^8``.

    ``(..., 3)`` -> per order ``(..., num_channels (2l+1))`` (``irreps_out = ⊕_l num_channels x l``).
    """

    def __init__(
        self,
        *,
        orders: Sequence[int] = (1, 2, 4, 8),
        radial: str = "power",
        num_radial: int = 2,
        radial_max: float = 2.0,
    ):
        super().__init__()
        if radial not in ("power", "basis"):
            raise ValueError(f"radial: expected 'power' or 'basis', got {radial!r}")
        if any(l < 1 for l in orders):
            raise ValueError(f"orders: expected spherical-harmonic orders >= 1, got {list(orders)}")
        self.orders = tuple(int(l) for l in orders)
        self.radial = radial
        self.num_channels = 1 if radial == "power" else num_radial
        self.irreps_out = o3.Irreps([(self.num_channels, sh_irrep(l)) for l in self.orders])
        self.basis = GaussianBasis(num_radial, radial_max)

    def forward(self, offsets: torch.Tensor) -> list[torch.Tensor]:
        if self.radial == "power":
            return spherical_harmonics(self.orders, offsets, normalize=False)
        sh = spherical_harmonics(self.orders, offsets, normalize=True)
        basis = self.basis(offsets.norm(dim=-1, keepdim=True))  # (..., K)
        return [(basis.unsqueeze(-1) * y.unsqueeze(-2)).flatten(-2) for y in sh]


class RayCameraEmbedding(nn.Module):
    """``PE(r, t) = ⊕_{l in L} (Y^l(r) ⊕ Y^l(t - t̄))`` for every token.

    The camera offset ``t - t̄`` gets the radial treatment of :class:`OffsetHarmonics` (``radial``:
    ``"power"``, the paper's ``||t - t̄||^l Y^l(dir)``, or ``"basis"``, ``num_radial`` Gaussian bases of
    ``||t - t̄||``); rays are unit vectors either way.

    Input: rays ``(..., 3)`` world-frame unit directions, offsets ``(..., 3)`` = camera centre minus
    the mean input camera centre. Output: ``(..., irreps_out.dim)`` with
    ``irreps_out = ⊕_l (1 + n_cam) x l``.
    """

    def __init__(self, **offset_options):
        """``offset_options``: :class:`OffsetHarmonics`'s (``orders``, ``radial``, ``num_radial``,
        ``radial_max``), for the camera offsets; the rays get the same ``orders``."""
        super().__init__()
        self.camera = OffsetHarmonics(**offset_options)
        self.orders, self.radial = self.camera.orders, self.camera.radial
        self.num_camera_channels = self.camera.num_channels
        self.irreps_out = o3.Irreps([(1 + self.num_camera_channels, sh_irrep(l)) for l in self.orders])

    def forward(
        self, rays: torch.Tensor, offsets: torch.Tensor, offset_index: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``rays (..., M, 3)`` and ``offsets (..., M, 3)`` (broadcast) -> ``(..., M, irreps_out.dim)``; or
        per-camera ``offsets (..., V, 3)`` with ``offset_index (M,)``, the camera of each ray (the camera
        harmonics are then evaluated once per camera)."""
        _check_points(rays, "rays")
        _check_points(offsets, "camera offsets")
        if offset_index is None:
            rays, offsets = torch.broadcast_tensors(rays, offsets)
        ray_sh = spherical_harmonics(self.orders, rays, normalize=False)
        cam_sh = self.offset_harmonics(offsets)
        if offset_index is not None:
            cam_sh = [y.index_select(-2, offset_index) for y in cam_sh]
        return torch.cat([y for pair in zip(ray_sh, cam_sh) for y in pair], dim=-1)  # per order [ray, camera]

    def offset_harmonics(self, offsets: torch.Tensor) -> list[torch.Tensor]:
        """Per order, the ``num_camera_channels`` type-``l`` channels of ``offsets (..., 3)``:
        ``(..., n_cam (2l+1))``."""
        return self.camera(offsets)


class PointEmbedding(nn.Module):
    """Equivariant point tokens: ``⊕_l Y^l(p - p̄)`` (radial treatment of :class:`OffsetHarmonics`, as
    :class:`RayCameraEmbedding`'s camera offsets) with the normal ``Y^1(n)`` as one more type-1 channel.

    ``offsets (..., 3)`` = ``p - p̄``, ``normals (..., 3)`` or None -> ``(..., irreps_out.dim)``.
    """

    def __init__(self, *, normals: bool = True, **offset_options):
        """``offset_options``: :class:`OffsetHarmonics`'s, for the point offsets."""
        super().__init__()
        self.offsets = OffsetHarmonics(**offset_options)
        self.orders, self.normals = self.offsets.orders, normals
        n = self.offsets.num_channels
        self.irreps_out = o3.Irreps([(n + int(normals and l == 1), sh_irrep(l)) for l in self.orders])

    def forward(self, offsets: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        _check_points(offsets, "point offsets")
        if self.normals != (normals is not None):
            raise ValueError(
                f"point embedding: built with normals={self.normals}, called "
                f"with{'out' if normals is None else ''} normals"
            )
        blocks = self.offsets(offsets)
        if normals is not None:
            blocks = [
                torch.cat([y, spherical_harmonics([1], normals, normalize=True)[0]], dim=-1) if l == 1 else y
                for l, y in zip(self.orders, blocks)
            ]
        return torch.cat(blocks, dim=-1)


class PointMomentEmbedding(nn.Module):
    """A point cloud's global geometric embedding (its counterpart of :class:`CameraRotationEmbedding`):
    ``mean_i Y^l(x̂_i)`` of the unit offsets ``x̂_i = (p_i - p̄)/|p_i - p̄|`` (and ``mean_i Y^l(n_i)`` with
    normals), per order. Bounded and scale-free. ``(B, N, 3)`` (, ``(B, N, 3)``) ->
    ``(B, irreps_out.dim)``."""

    def __init__(self, *, orders: Sequence[int] = (1, 2, 4, 8), normals: bool = True):
        super().__init__()
        self.orders, self.normals = tuple(int(l) for l in orders), normals
        self.irreps_out = o3.Irreps([(1 + int(normals), sh_irrep(l)) for l in self.orders])

    def forward(self, offsets: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        sh = spherical_harmonics(self.orders, offsets, normalize=True)
        if normals is None:
            return torch.cat([y.mean(dim=-2) for y in sh], dim=-1)
        nsh = spherical_harmonics(self.orders, normals, normalize=True)
        return torch.cat(
            [torch.cat([y.mean(dim=-2), yn.mean(dim=-2)], dim=-1) for y, yn in zip(sh, nsh)], dim=-1
        )


class CameraRotationEmbedding(nn.Module):
    """The paper's averaged global geometric embedding.

    ``(..., V, 3, 3)`` ``world_from_cam`` rotations -> ``(..., irreps_out.dim)`` with
    ``irreps_out = ⊕_l 3 x l``: per order, ``mean_i [Y^l(c1_i), Y^l(c2_i), Y^l(c3_i)]`` where ``ck_i`` is
    column ``k`` of camera ``i``'s rotation (these columns rotate with the world).
    """

    def __init__(self, *, orders: Sequence[int] = (1, 2, 4, 8)):
        super().__init__()
        self.orders = tuple(int(l) for l in orders)
        self.irreps_out = o3.Irreps([(3, sh_irrep(l)) for l in self.orders])

    def forward(self, world_from_cam_rotation: torch.Tensor) -> torch.Tensor:
        if world_from_cam_rotation.shape[-2:] != (3, 3) or world_from_cam_rotation.dim() < 3:
            raise ValueError(
                f"rotations: expected (..., V, 3, 3), got {tuple(world_from_cam_rotation.shape)}"
            )
        columns = world_from_cam_rotation.transpose(-1, -2)  # (..., V, 3 columns, 3)
        blocks = [
            y.mean(dim=-3).flatten(-2) for y in spherical_harmonics(self.orders, columns, normalize=False)
        ]
        return torch.cat(blocks, dim=-1)

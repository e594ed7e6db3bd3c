"""The paper's equivariant latent array ``R'_0``: learned invariant latents ⊕ a global geometric latent."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.encodings.spherical import CameraRotationEmbedding
from equiperceiver.nn.irreps_layout import component_major_order
from equiperceiver.nn.linear import EquivariantLinear


class EquivariantLatents(nn.Module):
    """``(B, V, 3, 3)`` world_from_cam rotations -> ``(B, N_R, irreps.dim)`` latents.

    Type 0 is the learned ``R_0 (N_R, C_0)`` broadcast over the batch. Each type ``l > 0`` that the
    camera-rotation embedding also has is ``G_l``: an equivariant linear (weights ``(3, N_R C_l)``)
    of the embedding averaged over cameras, split per latent; other types start at zero.
    ``geometric=False`` (the Table-4 ablation "no camera-rotation latent") starts every ``l > 0`` type at
    zero: the latents then learn their geometry from the tokens alone.

    ``embedding`` replaces the camera-rotation embedding by another global equivariant embedding
    (any module with ``irreps_out`` returning ``(B, irreps_out.dim)``, e.g. a point cloud's
    :class:`~equiperceiver.encodings.PointMomentEmbedding`); ``forward`` passes its arguments on.
    ``component_major``: the latents in the component-major layout
    (:func:`~equiperceiver.nn.irreps_layout.component_major_order`), built so directly.
    """

    def __init__(
        self,
        *,
        num_latents: int,
        irreps: o3.Irreps,
        orders: list[int],
        embedding: nn.Module | None = None,
        geometric: bool = True,
        component_major: bool = False,
    ):
        super().__init__()
        self.component_major = component_major
        self.irreps_out = o3.Irreps(irreps)
        self.num_latents = num_latents
        self.rotation_embedding = (
            embedding if embedding is not None else CameraRotationEmbedding(orders=orders)
        )
        c0 = self.irreps_out[0].mul
        self.invariant = nn.Parameter(torch.randn(num_latents, c0) * 0.02)
        available = {ir for _, ir in self.rotation_embedding.irreps_out}
        self.geometric = [(mul, ir) for mul, ir in self.irreps_out[1:] if geometric and ir in available]
        out = o3.Irreps([(num_latents * mul, ir) for mul, ir in self.geometric])
        self.linear = (
            EquivariantLinear(self.rotation_embedding.irreps_out, out, bias=False) if self.geometric else None
        )
        self.linear_layout = "e3nn"
        if self.linear is not None and component_major:  # each block (2l+1, N_R C_l) out of the products
            self.linear.add_layout("component", output_order=component_major_order(out))
            self.linear_layout = "component"

    def forward(self, *geometry: torch.Tensor) -> torch.Tensor:
        """``geometry``: the embedding's inputs (default: world_from_cam rotations ``(B, V, 3, 3)``)."""
        reference = geometry[0]
        b = reference.shape[0]
        n = self.num_latents
        blocks = {}
        if self.linear is not None:
            g = self.linear(self.rotation_embedding(*geometry), self.linear_layout)  # (B, sum N_R C_l (2l+1))
            pieces = g.split([n * mul * ir.dim for mul, ir in self.geometric], dim=-1)
            for (mul, ir), piece in zip(self.geometric, pieces):
                if self.component_major:  # (2l+1, latent, C_l) -> per latent (2l+1, C_l)
                    piece = piece.view(b, ir.dim, n, mul).transpose(1, 2)
                # e3nn's layout: channel index = latent * C_l + c, so the latent axis is the slow one
                blocks[ir] = piece.reshape(b, n, mul * ir.dim)
        parts = [self.invariant.unsqueeze(0).expand(b, n, -1)]
        for mul, ir in self.irreps_out[1:]:
            parts.append(blocks[ir] if ir in blocks else reference.new_zeros(b, n, mul * ir.dim))
        return torch.cat(parts, dim=-1)

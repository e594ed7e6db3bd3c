"""The canonical frame read off the type-1 latents, and the invariant latents it gives."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.geometry.wigner import l1_cartesian_matrix, l1_to_cartesian, rotate_irreps
from equiperceiver.nn import kernels
from equiperceiver.nn.blocks import EquivariantMLP
from equiperceiver.nn.kernels import functions as fused
from equiperceiver.nn.linear import EquivariantLinear


def gram_schmidt(v1: torch.Tensor, v2: torch.Tensor, *, eps: float = 1e-6) -> torch.Tensor:
    """Two vectors ``(B, 3)`` -> rotation ``(B, 3, 3)`` with columns ``[e1, e2, e1 x e2]`` (det +1).

    Norms are ``sqrt(|v|^2 + eps^2)``: near-zero or near-parallel inputs give a finite (degenerate)
    matrix, never NaN. Equivariant: ``gram_schmidt(g v1, g v2) = g gram_schmidt(v1, v2)``.
    """
    e1 = v1 / torch.sqrt((v1 * v1).sum(-1, keepdim=True) + eps * eps)
    u2 = v2 - (v2 * e1).sum(-1, keepdim=True) * e1
    e2 = u2 / torch.sqrt((u2 * u2).sum(-1, keepdim=True) + eps * eps)
    e3 = torch.linalg.cross(e1, e2, dim=-1)
    return torch.stack([e1, e2, e3], dim=-1)


class CanonicalFrame(nn.Module):
    """``latents (B, N, irreps.dim) -> R (B, 3, 3)``: equivariant MLP on the type-1 part, mean over latents,
    linear to two vectors, Gram-Schmidt. Under a world rotation ``g``, ``R -> g R``."""

    def __init__(self, irreps: o3.Irreps, *, channels: int = 0):
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        offset, found = 0, None
        for mul, ir in self.irreps:
            if ir == o3.Irrep("1o"):
                found = (offset, mul)
                break
            offset += mul * ir.dim
        if found is None:
            raise ValueError(f"canonical frame: latents {self.irreps} have no 1o block")
        self.start, self.mul = found[0], found[1]
        vec = o3.Irreps(f"{self.mul}x1o")
        hidden = o3.Irreps(f"{channels or self.mul}x1o")
        # component-major ((3, mul) per latent): every product is one matrix product, with no transposes
        self.mlp = EquivariantMLP(vec, irreps_out=hidden, component_major=True)
        self.out = EquivariantLinear(hidden, o3.Irreps("2x1o"), bias=False)
        self.out.add_component_major_layout()

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        b, n = latents.shape[:2]
        vectors = latents[..., self.start : self.start + 3 * self.mul]
        ops = kernels.usable(latents)
        if ops is not None and latents.dim() == 3:  # the whole frame as one fused function each way
            frame = fused.canonical_frame(ops, self, vectors, l1_cartesian_matrix().to(latents))
            if frame is not None:
                return frame
        vectors = vectors.reshape(b, n, self.mul, 3)
        pooled = self.mlp(vectors.transpose(-1, -2).reshape(b, n, 3 * self.mul)).mean(dim=1)  # (B, 3 hidden)
        v = self.out(pooled, "component").view(b, 3, 2)  # (B, e3nn basis, 2 vectors)
        v1, v2 = l1_to_cartesian(v.transpose(1, 2)).unbind(1)
        return gram_schmidt(v1, v2)


def invariant_latents(latents: torch.Tensor, irreps: o3.Irreps, frame: torch.Tensor) -> torch.Tensor:
    """``⊕_l D^l(R)^T (R_K)_l``: ``(B, N, irreps.dim)``, ``R (B, 3, 3)`` -> invariant
    ``(B, N, irreps.dim)``."""
    return rotate_irreps(latents, irreps, frame, transpose=True)

"""The canonical frame read off the type-1 latents, and the invariant latents it gives."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.geometry.wigner import l1_cartesian_matrix, l1_to_cartesian
from equiperceiver.nn import kernels
from equiperceiver.nn.activation import EquivariantActivation
from equiperceiver.nn.blocks import EquivariantMLP
from equiperceiver.nn.linear import EquivariantLinear
from equiperceiver.nn.rotation import IrrepsRotation, rotate_irreps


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
    linear to two vectors, Gram-Schmidt. Under a world rotation ``g``, ``R -> g R``.

    On CPU in float32 and float64 (no autocast) the whole frame is one fused op forward and one backward
    (``torch.ops.equiperceiver.canonical_frame``), given its weights and sizes by :meth:`kernel_arguments`;
    the code below is the reference."""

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
        act = self.mlp.act
        linears = (self.mlp.fc1, getattr(act, "direction", None), self.mlp.fc2, self.out)
        # the op's case: the vector-neuron layer and single-path linears without bias
        self.fusable = (
            isinstance(act, EquivariantActivation)
            and act.kernel_kind is not None
            and all(lin is not None and lin.n_paths == 1 and not lin.linear.bias_numel for lin in linears)
        )
        if self.fusable:  # the path normalisations and (mul_in, mul_out) of the four linears, fixed
            self.kernel_scales = [float(lin.weight_scale[0]) for lin in linears]
            self.kernel_shapes = [m for lin in linears for m in lin.paths[0][2:4]]
        self.cartesian = {dtype: l1_cartesian_matrix().to(dtype) for dtype in (torch.float32, torch.float64)}

    def kernel_weights(self) -> tuple[torch.Tensor, ...]:
        """The weight vectors of the MLP's two linears, the nonlinearity's direction and the output linear."""
        return (
            self.mlp.fc1.linear.weight,
            self.mlp.act.direction.linear.weight,
            self.mlp.fc2.linear.weight,
            self.out.linear.weight,
        )

    def kernel_arguments(self, dtype: torch.dtype) -> tuple:
        """The fused op's inputs after the vectors, in its schema's order (``nn/kernels/ops.py``): the four
        weight vectors, their scales and shapes, ``A`` (``v_cartesian = A v_e3nn``) in ``dtype``, the
        nonlinearity's layout, eps, activation and projection, and Gram-Schmidt's eps."""
        act = self.mlp.act
        return (
            *self.kernel_weights(),
            self.kernel_scales,
            self.kernel_shapes,
            self.cartesian[dtype],
            *act.kernel_layout(),
            float(act.eps),
            act.kernel_kind,
            act.projection == "unit",
            1e-6,
        )

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        b, n = latents.shape[:2]
        vectors = latents[..., self.start : self.start + 3 * self.mul]
        if (
            self.fusable
            and latents.dim() == 3
            and kernels.fused(latents, *self.kernel_weights(), allow_autocast=False)
        ):  # the whole frame as one fused op each way
            return kernels.ops.canonical_frame(vectors, self.kernel_arguments(latents.dtype))
        vectors = vectors.reshape(b, n, self.mul, 3)
        pooled = self.mlp(vectors.transpose(-1, -2).reshape(b, n, 3 * self.mul)).mean(dim=1)  # (B, 3 hidden)
        v = self.out(pooled, "component").view(b, 3, 2)  # (B, e3nn basis, 2 vectors)
        v1, v2 = l1_to_cartesian(v.transpose(1, 2)).unbind(1)
        return gram_schmidt(v1, v2)


def invariant_latents(
    latents: torch.Tensor, irreps: o3.Irreps | IrrepsRotation, frame: torch.Tensor
) -> torch.Tensor:
    """``⊕_l D^l(R)^T (R_K)_l``: ``(B, N, irreps.dim)``, ``R (B, 3, 3)`` -> invariant
    ``(B, N, irreps.dim)``. ``irreps``: the latents', or a module's own :class:`IrrepsRotation` of them."""
    if isinstance(irreps, IrrepsRotation):
        return irreps(latents, frame, transpose=True)
    return rotate_irreps(latents, irreps, frame, transpose=True)

"""The paper's alternative equivariant attention (appendix "Alternative Equivariant Attention"): a
conventional transformer block run on the latents read as functions on the sphere.

Each type-``l`` channel ``c`` of the latents becomes ``S_c(x) = Y^l(x)^T H_c`` sampled on a grid of
directions (:class:`~equiperceiver.nn.sphere_grid.SphereGrid`); a pre-norm transformer block with ordinary
layers (``nn.Linear``, ``nn.LayerNorm``, GELU) acts on the ``C = irreps.num_irreps`` channels of every
sample with weights shared by all samples; the attention logit between two latents sums the per-sample
dot product over the sphere (the quadrature mean ``sum_s w_s <q_i(x_s), k_j(x_s)>``), which is invariant;
the forward transform returns the block's update as irreps. Pointwise layers commute with rotations of the
sphere, so the block is equivariant up to the sampling error of the grid (the nonlinearities make
frequencies above its band limit).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.nn.irreps_layout import check_irreps
from equiperceiver.nn.norm import EquivariantLayerNorm
from equiperceiver.nn.sphere_grid import SphereGrid, check_sphere_parity


def _heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """``(B, N, K, C)`` -> ``(B, H, N, K C/H)``: each head takes ``C/H`` channels at every one of ``K``
    samples (or coefficients), flattened into one long head dimension (a view for one head)."""
    b, n, k, c = x.shape
    if heads == 1:
        return x.reshape(b, 1, n, k * c)
    return x.view(b, n, k, heads, c // heads).permute(0, 3, 1, 2, 4).reshape(b, heads, n, -1)


def _unheads(x: torch.Tensor, k: int) -> torch.Tensor:
    """The inverse of :func:`_heads`: ``(B, H, N, K d) -> (B, N, K, H d)``."""
    b, h, n, _ = x.shape
    if h == 1:
        return x.reshape(b, n, k, -1)
    return x.view(b, h, n, k, -1).permute(0, 2, 3, 1, 4).reshape(b, n, k, -1)


class ContextCoefficients(nn.Module):
    """A per-sample linear layer ``W S(x) + b`` on the context's sphere functions, computed on their
    coefficients: ``S_c(x) = Y^l(x)^T H_c`` is linear in ``H``, so output channel ``o`` is the function whose
    type-``l`` coefficients are ``sum_{c of type l} W[o, c] H_c`` (``b`` is its type-0 coefficient).

    ``(B, M, irreps.dim)`` -> ``(B, M, D, out)`` with ``D = sum_l (2l+1)`` over the distinct types ``l`` of
    ``irreps`` (``orders``, increasing): the same function as sampling the context and applying the layer,
    without the samples.
    """

    def __init__(self, irreps: o3.Irreps, out: int):
        super().__init__()
        self.irreps = o3.Irreps(irreps)
        self.linear = nn.Linear(self.irreps.num_irreps, out)
        self.orders = sorted({ir.l for _, ir in self.irreps})
        channel, offset, groups = 0, 0, {l: [] for l in self.orders}
        for mul, ir in self.irreps:  # per type: (start, mul) of its blocks and its channels' indices
            groups[ir.l].append((offset, mul, list(range(channel, channel + mul))))
            channel, offset = channel + mul, offset + mul * ir.dim
        self.groups = groups
        for l in self.orders:
            index = torch.tensor([c for _, _, chans in groups[l] for c in chans])
            self.register_buffer(f"channels_{l}", index, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = []
        for l in self.orders:
            d = 2 * l + 1
            blocks = [x[..., s : s + m * d].unflatten(-1, (m, d)) for s, m, _ in self.groups[l]]
            h = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=-2)  # (..., C_l, 2l+1)
            w = self.linear.weight[:, getattr(self, f"channels_{l}")].to(x.dtype)  # (out, C_l)
            k = torch.matmul(h.transpose(-1, -2), w.T)  # (..., 2l+1, out)
            if l == 0:
                k = k + self.linear.bias.to(x.dtype)
            parts.append(k)
        return torch.cat(parts, dim=-2)


class SphereAttentionBlock(nn.Module):
    """``s = S(x); u = Attn(LN(s), ctx); u = u + MLP(LN(s + u)); x + F(u)`` with ``S`` the sphere
    samples of the latents and ``F`` the forward transform (:class:`SphereGrid`); ``LN``, the linear
    layers of ``Attn`` and the MLP (``Linear -> GELU -> Linear``, ``mlp_ratio``) act per sample on the
    ``C = irreps.num_irreps`` channels, heads take ``C / num_heads`` of them at every sample.

    Self-attention when ``irreps_context`` is None: ``Q, K, V`` per sample, logits
    ``sum_s w_s <q_i(x_s), k_j(x_s)> / sqrt(C / num_heads)`` (one ``scaled_dot_product_attention`` over a head
    dimension of samples x channels), values mixed per sample. Cross-attention to tokens
    ``(B, M, irreps_context.dim)``: the tokens are normalised by an equivariant layer norm
    (``context_norm_mode``) and read as sphere functions too; their ``K, V`` (per-sample linears) are
    band-limited, so they are computed on coefficients (:class:`ContextCoefficients`) and the query's
    samples are transformed instead: the same sums over the samples, without sampling ``M`` tokens.

    Shapes: ``x (B, N, irreps.dim)``, ``context (B, M, irreps_context.dim)``, ``key_mask (B, M)`` bool
    (True = attend) -> ``(B, N, irreps.dim)``, e3nn layout. Every irrep must have parity ``(-1)^l``.
    ``resolution``: the grid's betas (``resolution x (resolution - 1)`` samples, even,
    ``>= 2 (L + 1)`` with ``L`` the largest ``l`` of the latents and the context).
    """

    def __init__(
        self,
        irreps: o3.Irreps,
        *,
        num_heads: int,
        resolution: int,
        irreps_context: o3.Irreps | None = None,
        mlp_ratio: int = 1,
        context_norm_mode: str = "layer",
    ):
        super().__init__()
        self.irreps_in = self.irreps_out = o3.Irreps(irreps)
        self.irreps_context = o3.Irreps(irreps_context) if irreps_context is not None else None
        check_sphere_parity(self.irreps_in, "spherical-grid attention: latent irreps")
        band_limit = max(ir.l for _, ir in self.irreps_in)
        if self.irreps_context is not None:
            check_sphere_parity(self.irreps_context, "spherical-grid attention: context irreps")
            band_limit = max(band_limit, max(ir.l for _, ir in self.irreps_context))
        self.grid = SphereGrid(self.irreps_in, resolution=resolution, band_limit=band_limit)
        c = self.irreps_in.num_irreps
        if c % num_heads:
            raise ValueError(
                f"spherical-grid attention: {c} sphere channels ({self.irreps_in}) are not divisible by "
                f"num_heads {num_heads}"
            )
        self.num_heads, self.width = num_heads, c
        self.scale = (c // num_heads) ** -0.5
        self.norm_q = nn.LayerNorm(c)
        if self.irreps_context is None:
            self.to_qkv = nn.Linear(c, 3 * c)
        else:
            self.norm_kv = EquivariantLayerNorm(self.irreps_context, vector_mode=context_norm_mode)
            self.to_q = nn.Linear(c, c)
            self.to_k = ContextCoefficients(self.irreps_context, c)
            self.to_v = ContextCoefficients(self.irreps_context, c)
        self.to_out = nn.Linear(c, c)
        self.norm_mlp = nn.LayerNorm(c)
        self.mlp = nn.Sequential(nn.Linear(c, c * mlp_ratio), nn.GELU(), nn.Linear(c * mlp_ratio, c))

    def context_harmonics(self, like: torch.Tensor) -> torch.Tensor:
        """``cat_l Y^l`` over the context's types at the samples: ``(S, sum_l (2l+1))``."""
        return torch.cat([self.grid.block_harmonics(l, like) for l in self.to_k.orders], dim=-1)

    def attend(
        self, s: torch.Tensor, context: torch.Tensor | None, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """Normalised samples ``s (B, N, S, C)`` -> the attention output on the samples ``(B, N, S, C)``."""
        h, (b, n, samples, c) = self.num_heads, s.shape
        w = self.grid.grid_tensor("weights", s)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        if context is None:
            # (3, B, H, N, S d) in one copy (heads take C/H channels of every sample), then the quadrature
            # weights on q
            qkv = self.to_qkv(s).view(b, n, samples, 3, h, c // h)
            q, k, v = qkv.permute(3, 0, 4, 1, 2, 5).reshape(3, b, h, n, -1).unbind(0)
            q = q * w.repeat_interleave(c // h)
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=self.scale)
            return _unheads(out, samples)
        y = self.context_harmonics(s)  # (S, D)
        kv = self.norm_kv(context)
        k, v = self.to_k(kv), self.to_v(kv)  # (B, M, D, C): coefficients of the per-sample K and V
        # sum_s w_s q(x_s) k(x_s) = sum_{l,m} q_hat[lm] k[lm] with q_hat = sum_s w_s q(x_s) Y(x_s)
        q_hat = torch.matmul((y * w[:, None]).T, self.to_q(s))  # (B, N, D, C)
        out = F.scaled_dot_product_attention(
            _heads(q_hat, h), _heads(k, h), _heads(v, h), attn_mask=mask, scale=self.scale
        )  # (B, H, N, D d): the attended values' coefficients
        return torch.matmul(y, _unheads(out, y.shape[-1]))  # (B, N, S, C)

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        check_irreps(x, self.irreps_in, "spherical-grid attention input")
        if (context is None) != (self.irreps_context is None):
            raise ValueError(
                "spherical-grid attention: "
                + (
                    "expected a context (cross-attention)"
                    if context is None
                    else "got a context, built for self-attention"
                )
            )
        if context is not None:
            check_irreps(context, self.irreps_context, "spherical-grid attention context")
        s = self.grid.to_grid(x)  # (B, N, S, C)
        update = self.to_out(self.attend(self.norm_q(s), context, key_mask))
        update = update + self.mlp(self.norm_mlp(s + update))
        return x + self.grid.from_grid(update)  # the residual stream stays in irreps

    def extra_repr(self) -> str:
        kind = "self" if self.irreps_context is None else f"cross to {self.irreps_context}"
        return f"{kind}, {self.num_heads} heads, {self.width} sphere channels"

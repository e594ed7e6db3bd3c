"""A conventional pre-norm Perceiver IO attention block (DeFiNe baseline, invariant decoder, ablations)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


class AttentionBlock(nn.Module):
    """``x = x + MHA(LN(x), LN(ctx)); x = x + MLP(LN(x))``.

    Self-attention when ``context_dim`` is None. Shapes: ``x (B, N, dim)``, ``context (B, M, context_dim)``
    -> ``(B, N, dim)``; optional ``key_mask (B, M)`` bool, True = attend. ``residual=False`` drops the
    attention residual (Perceiver IO's decoder, whose queries have another meaning than its output).
    """

    def __init__(
        self,
        dim: int,
        *,
        num_heads: int,
        context_dim: int | None = None,
        mlp_ratio: int = 1,
        qk_dim: int | None = None,
        residual: bool = True,
    ):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.residual = residual
        qk_dim = qk_dim or dim
        kv_dim = context_dim or dim
        self.norm_q = nn.LayerNorm(dim)
        self.norm_kv = nn.LayerNorm(kv_dim) if context_dim is not None else None
        self.to_q = nn.Linear(dim, qk_dim)
        self.to_k = nn.Linear(kv_dim, qk_dim)
        self.to_v = nn.Linear(kv_dim, dim)
        self.to_out = nn.Linear(dim, dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, dim * mlp_ratio), nn.GELU(), nn.Linear(dim * mlp_ratio, dim))

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        q_in = self.norm_q(x)
        kv_in = q_in if self.norm_kv is None else self.norm_kv(context)
        h = self.num_heads
        q = rearrange(self.to_q(q_in), "b n (h d) -> b h n d", h=h)
        k = rearrange(self.to_k(kv_in), "b m (h d) -> b h m d", h=h)
        v = rearrange(self.to_v(kv_in), "b m (h d) -> b h m d", h=h)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        out = rearrange(F.scaled_dot_product_attention(q, k, v, attn_mask=mask), "b h n d -> b n (h d)")
        out = self.to_out(out)
        x = x + out if self.residual else out
        return x + self.mlp(self.norm_mlp(x))

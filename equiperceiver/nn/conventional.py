"""A conventional pre-norm Perceiver IO attention block (DeFiNe baseline, invariant decoder, ablations)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from equiperceiver.nn.attention import attend_to_tokens, use_reassociation


class AttentionBlock(nn.Module):
    """``x = x + MHA(LN(x), LN(ctx)); x = x + MLP(LN(x))``.

    Self-attention when ``context_dim`` is None. Shapes: ``x (B, N, dim)``, ``context (B, M, context_dim)``
    -> ``(B, N, dim)``; optional ``key_mask (B, M)`` bool, True = attend. ``residual=False`` drops the
    attention residual (Perceiver IO's decoder, whose queries have another meaning than its output).

    Cross-attention from few queries to many tokens runs reassociated (``key_path``, as in
    :class:`~equiperceiver.nn.EquivariantAttention`): each head's query mapped into token space,
    ``q_h W_K,h``, attends to the normalised tokens themselves, and ``W_V,h`` is applied after the softmax;
    the same function and parameters without the ``(B, M, qk_dim + dim)`` projections of the tokens.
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
        self.key_path = "auto"  # "auto", "project" or "reassociate" (cross-attention only)

    def reassociates(self, num_queries: int, num_keys: int) -> bool:
        """Whether cross-attention of ``num_queries`` to ``num_keys`` tokens runs reassociated."""
        return self.norm_kv is not None and use_reassociation(
            self.key_path,
            num_queries,
            num_keys,
            d_in=self.to_k.in_features,
            d_qk=self.to_k.out_features,
            d_v=self.to_v.out_features,
            heads=self.num_heads,
        )

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        q_in = self.norm_q(x)
        kv_in = q_in if self.norm_kv is None else self.norm_kv(context)
        h = self.num_heads
        q = rearrange(self.to_q(q_in), "b n (h d) -> b h n d", h=h)
        if self.reassociates(x.shape[1], kv_in.shape[1]):
            out = self._reassociated(q, kv_in, key_mask)
        else:
            k = rearrange(self.to_k(kv_in), "b m (h d) -> b h m d", h=h)
            v = rearrange(self.to_v(kv_in), "b m (h d) -> b h m d", h=h)
            mask = None if key_mask is None else key_mask[:, None, None, :]
            out = rearrange(F.scaled_dot_product_attention(q, k, v, attn_mask=mask), "b h n d -> b n (h d)")
        out = self.to_out(out)
        x = x + out if self.residual else out
        return x + self.mlp(self.norm_mlp(x))

    def _reassociated(
        self, q: torch.Tensor, tokens: torch.Tensor, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """``q (B, H, N, d_qk)``, normalised ``tokens (B, M, d_in)`` -> attention output ``(B, N, dim)``;
        ``q_h . (W_K,h t + b_K,h)`` differs from ``(q_h W_K,h) . t`` by a per-query constant, which the
        softmax ignores."""
        h, d_qk, d_in = q.shape[1], q.shape[-1], tokens.shape[-1]
        w_k = self.to_k.weight.to(q.dtype).view(h, d_qk, d_in)
        w_v = self.to_v.weight.to(q.dtype).view(h, -1, d_in).transpose(1, 2)  # (H, d_in, d_v)
        mixed = attend_to_tokens(q @ w_k, tokens, key_mask, d_qk**-0.5)
        # b_K stays in the graph with its true gradient, 0, so DDP sees every parameter used
        bias_v = self.to_v.bias + 0.0 * self.to_k.bias.sum()
        out = mixed @ w_v + bias_v.to(q.dtype).view(h, 1, -1)
        return rearrange(out, "b h n d -> b n (h d)")

"""Multi-head equivariant attention with the invariant inner product (paper appendix, "Multi-head Attention
Inner Product")."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.nn.irreps_layout import check_irreps, component_major_order, head_major_permutation
from equiperceiver.nn.linear import EquivariantLinear, FusedEquivariantLinear

KEY_PATHS = ("auto", "project", "reassociate")


def use_reassociation(
    key_path: str, num_queries: int, num_keys: int, *, d_in: int, d_qk: int, d_v: int, heads: int
) -> bool:
    """Whether cross-attention to ``num_keys`` tokens of width ``d_in`` runs reassociated (queries mapped into
    token space, ``W_V`` after the softmax): ``key_path`` ``"reassociate"``, ``"project"``, or ``"auto"``:
    where that takes fewer multiply-adds than projecting the tokens to ``d_qk + d_v``."""
    if key_path not in KEY_PATHS:
        raise ValueError(f"attention key_path: expected one of {KEY_PATHS}, got {key_path!r}")
    if key_path != "auto":
        return key_path == "reassociate"
    projected = num_keys * d_in * (d_qk + d_v) + num_queries * num_keys * (d_qk + d_v)
    reassociated = num_queries * d_in * (d_qk + d_v) + 2 * num_queries * heads * num_keys * d_in
    return reassociated < projected


def attend_to_tokens(
    queries: torch.Tensor, tokens: torch.Tensor, key_mask: torch.Tensor | None, scale: float
) -> torch.Tensor:
    """Reassociated attention's core: ``queries (B, H, Nq, d_in)`` already in token space attend to
    ``tokens (B, Nk, d_in)``, which are every head's keys and values; the heads are stacked along the query
    axis of one ``scaled_dot_product_attention`` call. ``-> (B, H, Nq, d_in)``."""
    b, heads, nq, d_in = queries.shape
    x = tokens.to(queries.dtype)[:, None]  # (B, 1, Nk, d_in)
    mask = None if key_mask is None else key_mask[:, None, None, :]
    mixed = F.scaled_dot_product_attention(
        queries.reshape(b, 1, heads * nq, d_in), x, x, attn_mask=mask, scale=scale
    )
    return mixed.view(b, heads, nq, d_in)


class EquivariantAttention(nn.Module):
    """Self- or cross-attention between irrep-typed token sets.

    ``Q = Lin(x_q)``, ``K = Lin(x_kv)`` share ``irreps_qk``; ``V = Lin(x_kv)`` has ``irreps_value``.
    Heads take ``C_l / N_h`` channels of EVERY type; the logit of head ``h`` is
    ``sum_l sum_c <Q_l,c, K_l,c> / sqrt(d_head)`` (invariant), and the softmax weights mix every type
    of ``V``; an output linear maps to ``irreps_out``. ``irreps_qk`` may omit ``0e`` (the decoder variant).

    The hot path is one fused projection (Q, K, V for self-attention; K, V for cross-attention)
    whose output columns are already in head-major order (so the per-head inner product over all
    types is a plain dot product of the flattened per-head features), one
    ``scaled_dot_product_attention`` call and an output linear that reads head-major input: no
    Python loop over types or heads, no gathers when the projections run dense.

    Cross-attention to many narrow tokens (the encoder's: a few channels per type, ``K, V`` many) runs
    reassociated (``key_path``): since ``K = x W_K + b_K`` and ``V = x W_V + b_V`` are linear,
    ``Q_h . K_h = (Q_h W_K,h^T) . x + const`` and ``softmax_h V_h = (softmax_h x) W_V,h + b_V,h`` (the
    weights sum to 1), so every head attends to the normalised tokens themselves with its query mapped
    into token space, and ``W_V`` is applied to the ``Nq`` outputs: the same function and parameters
    without the ``(B, Nk, dim K + dim V)`` projection. ``key_path``: ``"auto"`` (fewer multiply-adds
    wins), ``"project"`` or ``"reassociate"``.

    Shapes: ``x_q (B, Nq, irreps_query.dim)``, ``x_kv (B, Nk, irreps_key.dim)`` ->
    ``(B, Nq, irreps_out.dim)``; optional ``key_mask (B, Nk)`` bool, True = attend. With ``component_major``
    ``x_q`` and the result are in the component-major layout (``x_kv`` stays in e3nn's); :meth:`project`
    takes e3nn's layout either way.
    """

    def __init__(
        self,
        *,
        irreps_query: o3.Irreps,
        irreps_qk: o3.Irreps,
        irreps_out: o3.Irreps,
        num_heads: int,
        irreps_key: o3.Irreps | None = None,
        irreps_value: o3.Irreps | None = None,
        component_major: bool = False,
    ):
        super().__init__()
        self.irreps_query = o3.Irreps(irreps_query)
        self.irreps_key = o3.Irreps(irreps_key) if irreps_key is not None else self.irreps_query
        self.irreps_qk = o3.Irreps(irreps_qk)
        self.irreps_out = o3.Irreps(irreps_out)
        self.irreps_value = o3.Irreps(irreps_value) if irreps_value is not None else self.irreps_out
        self.irreps_in = self.irreps_query
        self.num_heads = num_heads
        self.is_self = irreps_key is None
        qk_heads = head_major_permutation(self.irreps_qk, num_heads)
        v_heads = head_major_permutation(self.irreps_value, num_heads)
        query_order = component_major_order(self.irreps_query) if component_major else None
        # "heads" layouts: the projections emit Q, K, V head-major and the output linear reads V
        # head-major, so the dense products absorb the permutations (no gathers in the hot path)
        if self.is_self:
            self.qkv = FusedEquivariantLinear(
                self.irreps_query, [self.irreps_qk, self.irreps_qk, self.irreps_value]
            )
            parts = [self.qkv.part_index(i) for i in range(3)]
            self.qkv.linear.add_layout(
                "heads",
                input_order=query_order,
                output_order=torch.cat([parts[0][qk_heads], parts[1][qk_heads], parts[2][v_heads]]),
            )
        else:
            self.query = EquivariantLinear(self.irreps_query, self.irreps_qk)
            self.query.add_layout("heads", input_order=query_order, output_order=qk_heads)
            self.kv = FusedEquivariantLinear(self.irreps_key, [self.irreps_qk, self.irreps_value])
            parts = [self.kv.part_index(i) for i in range(2)]
            self.kv.linear.add_layout(
                "heads", output_order=torch.cat([parts[0][qk_heads], parts[1][v_heads]])
            )
        self.output = EquivariantLinear(self.irreps_value, self.irreps_out)
        self.output.add_layout(
            "heads",
            input_order=v_heads,
            output_order=component_major_order(self.irreps_out) if component_major else None,
        )
        self.d_qk = self.irreps_qk.dim // num_heads
        self.d_v = self.irreps_value.dim // num_heads
        self.scale = 1.0 / math.sqrt(self.d_qk)
        self.key_path = "auto"

    def reassociates(self, num_queries: int, num_keys: int) -> bool:
        """Whether cross-attention of ``num_queries`` to ``num_keys`` tokens runs reassociated."""
        return not self.is_self and use_reassociation(
            self.key_path,
            num_queries,
            num_keys,
            d_in=self.irreps_key.dim,
            d_qk=self.irreps_qk.dim,
            d_v=self.irreps_value.dim,
            heads=self.num_heads,
        )

    def _heads(self, x: torch.Tensor, d: int) -> torch.Tensor:
        """``(B, N, H d)`` head-major projections -> ``(B, H, N, d)`` (a view)."""
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, d).transpose(1, 2)

    def project(
        self, x_q: torch.Tensor, x_kv: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Q, K, V in e3nn layout (``(B, N, irreps.dim)`` each); used by tests and the reference
        implementation."""
        if self.is_self:
            qkv = self.qkv(x_q)
            return tuple(qkv.index_select(-1, self.qkv.part_index(i)) for i in range(3))
        kv = self.kv(x_kv)
        return (
            self.query(x_q),
            kv.index_select(-1, self.kv.part_index(0)),
            kv.index_select(-1, self.kv.part_index(1)),
        )

    def forward(
        self, x_q: torch.Tensor, x_kv: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        check_irreps(x_q, self.irreps_query, "attention query input")
        dq, dv = self.irreps_qk.dim, self.irreps_value.dim
        if self.is_self:
            if x_kv is not None:
                raise ValueError(
                    "self-attention: got a key/value input; build with irreps_key for cross-attention"
                )
            qkv = self.qkv(x_q, "heads")  # (B, N, [Q | K | V] head-major)
            q, k, v = qkv.split([dq, dq, dv], dim=-1)  # split, not slices: the backward is one cat
        else:
            if x_kv is None:
                raise ValueError("cross-attention: expected a key/value input")
            check_irreps(x_kv, self.irreps_key, "attention key/value input")
            if self.reassociates(x_q.shape[1], x_kv.shape[1]):
                return self.output(self._reassociated(self.query(x_q, "heads"), x_kv, key_mask), "heads")
            kv = self.kv(x_kv, "heads")
            k, v = kv.split([dq, dv], dim=-1)
            q = self.query(x_q, "heads")
        q, k, v = self._heads(q, self.d_qk), self._heads(k, self.d_qk), self._heads(v, self.d_v)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=self.scale)  # (B, H, Nq, d_v)
        b, _, nq, _ = out.shape
        return self.output(out.transpose(1, 2).reshape(b, nq, dv), "heads")

    def _reassociated(
        self, q: torch.Tensor, x_kv: torch.Tensor, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """``q (B, Nq, dim Q)`` head-major, tokens ``x_kv (B, Nk, d_in)`` -> ``(B, Nq, dim V)`` head-major:
        every head's query in token space attends to the tokens, then ``W_V,h`` and ``b_V,h`` per head."""
        b, nq, _ = q.shape
        heads, d_in = self.num_heads, x_kv.shape[-1]
        weight, bias = self.kv.linear.dense_weight("heads")  # (d_in, dim Q + dim V)
        weight = weight.to(q.dtype)
        dq = self.irreps_qk.dim
        w_k = weight[:, :dq].reshape(d_in, heads, self.d_qk).permute(1, 2, 0)  # (H, d_qk, d_in)
        w_v = weight[:, dq:].reshape(d_in, heads, self.d_v).transpose(0, 1)  # (H, d_in, d_v)
        mixed = attend_to_tokens(self._heads(q, self.d_qk) @ w_k, x_kv, key_mask, self.scale)
        out = mixed @ w_v  # (B, H, Nq, d_v)
        if bias is not None:
            out = out + bias[dq:].to(out.dtype).view(heads, 1, self.d_v)
        return out.transpose(1, 2).reshape(b, nq, heads * self.d_v)

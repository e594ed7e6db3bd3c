"""Decoders: the conventional Perceiver IO query decoder, EPIO's canonical-frame wrapper, and the EquiDecoder ablation."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.encodings import RayCameraEmbedding
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.encoder import Encoded, absolute_fourier
from equiperceiver.model.frame import CanonicalFrame, invariant_latents
from equiperceiver.model.inputs import RayQueries
from equiperceiver.nn import AttentionBlock, EquivariantAttention, EquivariantLinear
from equiperceiver.nn.layout_module import LayoutModule


class PerceiverDecoder(nn.Module):
    """Queries ``Fourier(origin) ⊕ Fourier(direction)`` -> linear -> 1 cross-attention block over latents.

    ``latents (B, N, latent_dim)``, ``origins/directions (B, Q, 3)`` (in whatever frame the caller
    chose) -> ``(B, Q, width)``. Queries are decoded in chunks of ``query_chunk``.
    """

    def __init__(self, cfg: ModelConfig, *, latent_dim: int):
        super().__init__()
        dec = cfg.decoder
        self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
        query_dim = self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
        self.query_proj = nn.Linear(query_dim, dec.width)
        self.attn = AttentionBlock(dec.width, num_heads=dec.num_heads, context_dim=latent_dim, mlp_ratio=dec.mlp_ratio)
        self.width = dec.width
        self.chunk = dec.query_chunk

    def forward(self, latents: torch.Tensor, origins: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
        out = []
        for start in range(0, origins.shape[1], self.chunk):
            o, d = origins[:, start : start + self.chunk], directions[:, start : start + self.chunk]
            q = self.query_proj(torch.cat([self.fourier_origin(o), self.fourier_ray(d)], dim=-1))
            out.append(self.attn(q, latents))
        return torch.cat(out, dim=1)


class CanonicalDecoder(nn.Module):
    """EPIO's decoder: frame ``R`` from the type-1 latents; latents ``D^l(R)^T``-rotated to invariants;
    queries ``R^T r`` and ``R^T (t - t̄)``; then the conventional :class:`PerceiverDecoder`."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.irreps = cfg.irreps
        self.frame = CanonicalFrame(self.irreps, channels=cfg.decoder.frame_channels)
        self.decoder = PerceiverDecoder(cfg, latent_dim=self.irreps.dim)
        self.width = self.decoder.width

    def forward(self, encoded: Encoded, queries: RayQueries) -> tuple[torch.Tensor, torch.Tensor]:
        frame = self.frame(encoded.latents)  # (B, 3, 3)
        latents = invariant_latents(encoded.latents, self.irreps, frame)
        origins = (queries.origins - encoded.centre[:, None, :]) @ frame  # rows: (R^T x)^T = x^T R
        directions = queries.directions @ frame
        return self.decoder(latents, origins, directions), frame


class InvariantLayer(LayoutModule):
    """Appendix "Invariant Layer": ``H' = Lin1(H)``, ``H'' = Lin2(H)``, per-channel ``<H'_l, H''_l>`` for every type.

    ``(..., irreps.dim) -> (..., num_scalar + num_channels)`` invariants.
    """

    def __init__(self, irreps: o3.Irreps):
        super().__init__(irreps)
        self.first = EquivariantLinear(irreps, irreps)
        self.second = EquivariantLinear(irreps, irreps)
        self.out_dim = self.layout.num_scalar + self.layout.num_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s1, v1 = self.split(self.first(x))
        s2, v2 = self.split(self.second(x))
        return torch.cat([s1 * s2, self.channel_dot(v1, v2)], dim=-1)


class EquivariantDecoder(nn.Module):
    """Ablation (appendix "Alternative Equivariant Decoder"): equivariant cross-attention whose Q and K have
    no type 0 (queries are SH embeddings of the query rays and ``t - t̄``), then the invariant layer."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.irreps = cfg.irreps
        enc = cfg.encoding
        self.embedding = RayCameraEmbedding(orders=enc.sh_orders, radial=enc.radial, num_radial=enc.num_radial, radial_max=enc.radial_max)
        query_types = {ir for _, ir in self.embedding.irreps_out}
        irreps_qk = o3.Irreps([(m, ir) for m, ir in self.irreps if ir in query_types])
        if not irreps_qk:
            raise ValueError(f"EquiDecoder: latents {self.irreps} share no type with the query embedding {self.embedding.irreps_out}")
        self.attn = EquivariantAttention(
            irreps_query=self.embedding.irreps_out, irreps_key=self.irreps, irreps_qk=irreps_qk, irreps_out=self.irreps, num_heads=1
        )
        self.invariant = InvariantLayer(self.irreps)
        self.proj = nn.Sequential(nn.Linear(self.invariant.out_dim, cfg.decoder.width), nn.GELU(), nn.Linear(cfg.decoder.width, cfg.decoder.width))
        self.width = cfg.decoder.width
        self.chunk = cfg.decoder.query_chunk

    def forward(self, encoded: Encoded, queries: RayQueries) -> tuple[torch.Tensor, None]:
        out = []
        for start in range(0, queries.num_queries, self.chunk):
            q = queries.chunk(start, start + self.chunk)
            pe = self.embedding(q.directions, q.origins - encoded.centre[:, None, :])
            out.append(self.proj(self.invariant(self.attn(pe, encoded.latents))))
        return torch.cat(out, dim=1), None


class DefineDecoder(nn.Module):
    """DeFiNe: the conventional decoder on absolute world-frame query coordinates."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.decoder = PerceiverDecoder(cfg, latent_dim=cfg.irreps.dim)
        self.width = self.decoder.width

    def forward(self, encoded: Encoded, queries: RayQueries) -> tuple[torch.Tensor, None]:
        return self.decoder(encoded.latents, queries.origins, queries.directions), None

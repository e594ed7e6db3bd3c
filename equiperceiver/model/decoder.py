"""Decoders: the conventional Perceiver IO query decoder, EPIO's canonical-frame wrapper, and the EquiDecoder
ablation."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.containers import FeatureQueries, PointCloud, PointQueries, RayQueries
from equiperceiver.encodings import RayCameraEmbedding
from equiperceiver.model.aggregation import CostAggregation
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.encoder import Encoded, absolute_fourier
from equiperceiver.model.frame import CanonicalFrame, invariant_latents
from equiperceiver.model.matching import ImageCorrespondence, MatchingContext, PlaneSweepCost
from equiperceiver.model.neighbours import PointNeighbourFeatures
from equiperceiver.model.tokens import image_query_dim
from equiperceiver.nn import AttentionBlock, EquivariantAttention, EquivariantLinear
from equiperceiver.nn.layout_module import LayoutModule
from equiperceiver.nn.rotation import IrrepsRotation


class PerceiverDecoder(nn.Module):
    """Query features -> linear -> 1 cross-attention block over latents -> ``(B, Q, width)``.

    The query input processor follows ``query_kind`` (the task's queries): rays
    ``Fourier(origin) ⊕ Fourier(direction)``; points ``Fourier(point)``; image ``FeatureQueries`` as they are
    (``C0 * query_pool^2`` pooled backbone features). Coordinates are in whatever frame the caller chose.
    With ``points.query_neighbours`` point queries also get :class:`PointNeighbourFeatures` of the cloud.
    ``latents (B, N, latent_dim)``; queries are decoded in chunks of ``query_chunk``.
    """

    def __init__(self, cfg: ModelConfig, *, latent_dim: int, query_kind: str, point_normals: bool = False):
        super().__init__()
        dec = cfg.decoder
        self.query_kind = query_kind
        self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
        if query_kind == "rays":
            query_dim = self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
        elif query_kind == "points":
            query_dim = self.fourier_origin.output_dim(3)
        else:
            query_dim = image_query_dim(cfg)
        m = cfg.matching
        self.cost = (
            PlaneSweepCost(hypotheses=m.hypotheses, min_depth=m.min_depth, max_depth=m.max_depth)
            if m.hypotheses
            else None
        )
        if self.cost is not None:
            query_dim += self.cost.out_dim
        # added to the projected queries (zero at initialisation: a fine-tune starts at the model it loads);
        # the config requires plane-sweep costs with it, and the model contract ray queries with those
        self.aggregation = (
            CostAggregation(appearance=m.channels, cost_dim=self.cost.out_dim, width=m.aggregation)
            if m.aggregation
            else None
        )
        if self.aggregation is not None:
            self.aggregation_proj = nn.Linear(self.aggregation.out_dim, dec.width)
            nn.init.zeros_(self.aggregation_proj.weight)
            nn.init.zeros_(self.aggregation_proj.bias)
        k = cfg.points.query_neighbours if query_kind == "points" else 0
        self.neighbours = PointNeighbourFeatures(k, normals=point_normals) if k else None
        if self.neighbours is not None:
            query_dim += self.neighbours.out_dim
        cells = m.correspondence_cells if query_kind == "image" else 0
        self.correspondence = ImageCorrespondence(cells) if cells else None
        if self.correspondence is not None:
            query_dim += self.correspondence.out_dim
        self.query_proj = nn.Linear(query_dim, dec.width)
        self.attn = AttentionBlock(
            dec.width, num_heads=dec.num_heads, context_dim=latent_dim, mlp_ratio=dec.mlp_ratio
        )
        self.width = dec.width
        self.chunk = dec.query_chunk

    def embed(self, queries) -> torch.Tensor:
        """``(B, q, query_dim)`` input features of a chunk of queries (before the matching and neighbour
        features)."""
        self._check_queries(queries)
        return self._embed(queries)

    def _embed(self, queries) -> torch.Tensor:
        if self.query_kind == "rays":
            return torch.cat(
                [self.fourier_origin(queries.origins), self.fourier_ray(queries.directions)], dim=-1
            )
        if self.query_kind == "points":
            return self.fourier_origin(queries.points)
        return queries.features

    def _check_queries(self, queries) -> None:
        expected = _QUERY_TYPES[self.query_kind]
        if not isinstance(queries, expected):
            raise TypeError(
                f"the task's queries are {self.query_kind!r}: expected {expected.__name__}, got "
                f"{type(queries).__name__}"
            )

    def project(self, queries, extra: list[torch.Tensor], world_queries=None) -> torch.Tensor:
        """``query_proj([embed(queries), *extra])`` ``(B, q, width)``; ``extra`` are the chunk's matching
        and neighbour features.

        Rays whose ``world_queries`` origins (default ``queries``'; constants, not requiring a gradient)
        repeat within a batch element get the origins' part once per distinct origin: ``queries`` are a
        row-wise function of ``world_queries`` (e.g. canonical coordinates), so equal world rows give
        equal rows here, and every gradient that leaves the decoder is the same."""
        self._check_queries(queries)
        shared = None
        if self.query_kind == "rays":
            world = queries if world_queries is None else world_queries
            shared = None if world.origins.requires_grad else repeated_rows(world.origins)
        if shared is None:
            embedded = self._embed(queries)
            return self.query_proj(torch.cat([embedded, *[e.to(embedded) for e in extra]], dim=-1))
        b, q, _ = queries.origins.shape
        first, inverse = shared
        origins = queries.origins.reshape(b * q, 3)
        n_origin = self.fourier_origin.output_dim(3)
        weight, bias = self.query_proj.weight, self.query_proj.bias
        rest = self.fourier_ray(queries.directions)
        rest = torch.cat([rest, *[e.to(rest) for e in extra]], dim=-1) if extra else rest
        per_origin = F.linear(self.fourier_origin(origins[first]), weight[:, :n_origin])  # (U, width)
        # gathered as a product with the one-hot rows: its backward is a product too (no scatter)
        pick = F.one_hot(inverse, first.numel()).to(per_origin.dtype)  # (B q, U)
        return F.linear(rest, weight[:, n_origin:], bias) + (pick @ per_origin).view(b, q, -1)

    def forward(
        self,
        latents: torch.Tensor,
        queries,
        *,
        matching: MatchingContext | None = None,
        world_queries: RayQueries | PointQueries | None = None,
        cloud: PointCloud | None = None,
        frame: torch.Tensor | None = None,
        centre: torch.Tensor | None = None,
        extras: dict | None = None,
    ) -> torch.Tensor:
        """``queries`` in the decoder's frame; the plane-sweep costs (when configured) read ``matching``
        with ``world_queries``, the same queries in the inputs' world frame (default ``queries``); the
        neighbour features read the input ``cloud`` (world frame) and its ``centre (B, 3)``; image
        correspondences read ``matching`` and the query maps, in ``frame`` about ``centre`` (and store
        their logits and points in ``extras``, concatenated over the query chunks)."""
        if (self.cost is not None or self.correspondence is not None) and matching is None:
            raise ValueError(
                "decoder: configured with matching (hypotheses or correspondence_cells) but the encoder gave "
                "no matching context"
            )
        if self.neighbours is not None and (cloud is None or centre is None):
            raise ValueError("decoder: configured with points.query_neighbours but got no input cloud")
        world_queries = queries if world_queries is None else world_queries
        out, parts = [], {}
        maps = None if self.aggregation is None else self.aggregation.maps(matching, self.cost)
        for start in range(0, queries.num_queries, self.chunk):
            chunk, world, extra = (
                queries.chunk(start, start + self.chunk),
                world_queries.chunk(start, start + self.chunk),
                [],
            )
            if self.cost is not None:
                extra.append(self.cost(matching, world.origins, world.directions))
            if self.neighbours is not None:
                extra.append(self.neighbours(cloud.points, cloud.normals, world.points, centre))
            if self.correspondence is not None:
                if chunk.maps is None:
                    raise ValueError("decoder: image correspondences need the query images' matching maps")
                extra.append(self.correspondence(matching, chunk.maps, frame, centre, parts))
            projected = self.project(chunk, extra, world)
            if maps is not None:
                read = self.aggregation.read(maps, matching, world.origins, world.directions)
                projected = projected + self.aggregation_proj(read.to(projected))
            out.append(self.attn(projected, latents))
        if extras is not None:
            extras.update({k: torch.cat(c, dim=1) if isinstance(c, list) else c for k, c in parts.items()})
        return torch.cat(out, dim=1)


_QUERY_TYPES = {"rays": RayQueries, "points": PointQueries, "image": FeatureQueries}
_BITS = {
    torch.float64: torch.int64,
    torch.float32: torch.int32,
    torch.float16: torch.int16,
    torch.bfloat16: torch.int16,
}


def repeated_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``x (B, Q, 3)`` -> ``(first (U,), inverse (B Q,))`` over the flattened rows, with
    ``x.flatten(0, 1)[first][inverse] == x.flatten(0, 1)`` exactly and rows grouped only within a batch
    element, when at most half the rows are distinct; None otherwise. Rows are grouped by a hash of their
    bits and the grouping is verified, so a hash collision only costs the sharing."""
    b, q, _ = x.shape
    n = b * q
    if n < 2 or x.dtype not in _BITS:
        return None
    flat = x.detach().reshape(n, 3)
    bits = flat.contiguous().view(_BITS[x.dtype]).long()
    batch = torch.arange(b, device=x.device).repeat_interleave(q)
    key = ((bits[:, 0] * 1000003 + bits[:, 1]) * 998244353 + bits[:, 2]) * 1000033 + batch  # wraps: a hash
    distinct, inverse = torch.unique(key, return_inverse=True)
    if 2 * distinct.numel() > n:
        return None
    first = torch.full_like(distinct, n).scatter_reduce(0, inverse, torch.arange(n, device=x.device), "amin")
    if not (torch.equal(flat[first][inverse], flat) and torch.equal(batch[first][inverse], batch)):
        return None
    return first, inverse


class CanonicalDecoder(nn.Module):
    """EPIO's decoder: frame ``R`` from the type-1 latents (``decoder.frame: learned``) or the mean input
    camera rotation (``cameras``); latents ``D^l(R)^T``-rotated to invariants; queries in the canonical
    frame (``R^T r``, ``R^T (t - t̄)``; points ``R^T (x - t̄)``; invariant features as they are); then the
    conventional :class:`PerceiverDecoder`."""

    def __init__(self, cfg: ModelConfig, *, query_kind: str, point_normals: bool = False):
        super().__init__()
        self.irreps = cfg.irreps
        learned = cfg.decoder.frame == "learned"
        self.frame = CanonicalFrame(self.irreps, channels=cfg.decoder.frame_channels) if learned else None
        self.rotation = IrrepsRotation(self.irreps)  # no parameters: the fused op's constants
        self.decoder = PerceiverDecoder(
            cfg, latent_dim=self.irreps.dim, query_kind=query_kind, point_normals=point_normals
        )
        self.width = self.decoder.width

    def forward(
        self, encoded: Encoded, queries, extras: dict | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.frame is not None:
            frame = self.frame(encoded.latents)  # (B, 3, 3)
        elif encoded.camera_rotation is None:
            raise ValueError(
                "decoder.frame: 'cameras' needs posed views as inputs (the encoder gave no cameras)"
            )
        else:
            frame = encoded.camera_rotation.to(encoded.latents)
        latents = invariant_latents(encoded.latents, self.rotation, frame)
        canonical = queries.canonical(encoded.centre, frame)
        out = self.decoder(
            latents,
            canonical,
            matching=encoded.matching,
            world_queries=queries,
            cloud=encoded.cloud,
            frame=frame,
            centre=encoded.centre,
            extras=extras,
        )
        return out, frame


class InvariantLayer(LayoutModule):
    """Appendix "Invariant Layer": ``H' = Lin1(H)``, ``H'' = Lin2(H)``, per-channel ``<H'_l, H''_l>`` for
    every type.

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
        self.embedding = RayCameraEmbedding(
            orders=enc.sh_orders, radial=enc.radial, num_radial=enc.num_radial, radial_max=enc.radial_max
        )
        query_types = {ir for _, ir in self.embedding.irreps_out}
        irreps_qk = o3.Irreps([(m, ir) for m, ir in self.irreps if ir in query_types])
        if not irreps_qk:
            raise ValueError(
                f"EquiDecoder: latents {self.irreps} share no type with the query embedding "
                f"{self.embedding.irreps_out}"
            )
        self.attn = EquivariantAttention(
            irreps_query=self.embedding.irreps_out,
            irreps_key=self.irreps,
            irreps_qk=irreps_qk,
            irreps_out=self.irreps,
            num_heads=1,
        )
        self.invariant = InvariantLayer(self.irreps)
        self.proj = nn.Sequential(
            nn.Linear(self.invariant.out_dim, cfg.decoder.width),
            nn.GELU(),
            nn.Linear(cfg.decoder.width, cfg.decoder.width),
        )
        self.width = cfg.decoder.width
        self.chunk = cfg.decoder.query_chunk

    def forward(
        self, encoded: Encoded, queries: RayQueries, extras: dict | None = None
    ) -> tuple[torch.Tensor, None]:
        out = []
        for start in range(0, queries.num_queries, self.chunk):
            q = queries.chunk(start, start + self.chunk)
            pe = self.embedding(q.directions, q.origins - encoded.centre[:, None, :])
            out.append(self.proj(self.invariant(self.attn(pe, encoded.latents))))
        return torch.cat(out, dim=1), None


class DefineDecoder(nn.Module):
    """DeFiNe: the conventional decoder on absolute world-frame query coordinates (or invariant features)."""

    def __init__(self, cfg: ModelConfig, *, query_kind: str, point_normals: bool = False):
        super().__init__()
        self.decoder = PerceiverDecoder(
            cfg, latent_dim=cfg.irreps.dim, query_kind=query_kind, point_normals=point_normals
        )
        self.width = self.decoder.width

    def forward(
        self, encoded: Encoded, queries: RayQueries, extras: dict | None = None
    ) -> tuple[torch.Tensor, None]:
        out = self.decoder(
            encoded.latents,
            queries,
            matching=encoded.matching,
            cloud=encoded.cloud,
            centre=encoded.centre,
            extras=extras,
        )
        return out, None

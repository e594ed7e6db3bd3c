"""The task-agnostic model: encoder + decoder + a task head."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from equiperceiver.containers import Views
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.decoder import CanonicalDecoder, DefineDecoder, EquivariantDecoder
from equiperceiver.containers import PointCloud
from equiperceiver.model.encoder import DefineEncoder, DefinePointEncoder, Encoded, EPIOEncoder, EPIOPointEncoder
from equiperceiver.model.heads import DepthHead
from equiperceiver.containers import FeatureQueries, ImageQueries
from equiperceiver.model.tokens import image_query_features


@dataclass
class ModelOutput:
    """``prediction (B, Q, out)`` invariant head output; ``features (B, Q, width)``; ``frame (B, 3, 3)``
    the canonical frame ``R`` (EPIO's canonical decoder only, else None); ``centre (B, 3)`` = ``t̄``.
    A task maps canonical-frame vectors ``x`` back to the world with ``R x`` (+ ``t̄`` for points)."""

    prediction: torch.Tensor
    features: torch.Tensor
    frame: torch.Tensor | None
    centre: torch.Tensor


class PerceiverIO(nn.Module):
    """EPIO or DeFiNe by configuration; ``head_factory(width) -> nn.Module`` comes from the task.

    Inputs (``cfg.inputs``): posed images (:class:`Views`) or point clouds (:class:`PointCloud`).
    Queries (``cfg.decoder.query``): :class:`RayQueries`, :class:`PointQueries`, or
    :class:`ImageQueries` / :class:`FeatureQueries` (invariant image features).
    """

    def __init__(self, cfg: ModelConfig, *, head_factory: Callable[[int], nn.Module] | None = None):
        super().__init__()
        self.cfg = cfg
        if cfg.kind == "epio":
            self.encoder = EPIOEncoder(cfg) if cfg.inputs == "views" else EPIOPointEncoder(cfg)
            self.decoder = CanonicalDecoder(cfg) if cfg.decoder.kind == "canonical" else EquivariantDecoder(cfg)
        else:
            self.encoder = DefineEncoder(cfg) if cfg.inputs == "views" else DefinePointEncoder(cfg)
            self.decoder = DefineDecoder(cfg)
        self.head = (head_factory or DepthHead)(self.decoder.width)

    def encode(self, inputs: Views | PointCloud) -> Encoded:
        if self.cfg.inputs == "points":
            if not isinstance(inputs, PointCloud):
                raise TypeError(f"model inputs: configured for point clouds (inputs: points), got {type(inputs).__name__}")
            return self.encoder(inputs.points, inputs.normals)
        if not isinstance(inputs, Views):
            raise TypeError(f"model inputs: configured for posed views (inputs: views), got {type(inputs).__name__}")
        return self.encoder(inputs.images, inputs.intrinsics, inputs.cam_from_world)

    def decode(self, encoded: Encoded, queries) -> ModelOutput:
        if isinstance(queries, ImageQueries):
            if self.cfg.decoder.query != "image":
                raise TypeError(f"ImageQueries need decoder.query: image, got {self.cfg.decoder.query!r}")
            queries = FeatureQueries(image_query_features(self.encoder.backbone, queries.images, pool=self.cfg.decoder.query_pool))
        if queries.batch_size != encoded.latents.shape[0]:
            raise ValueError(f"queries: batch {queries.batch_size} does not match the inputs' batch {encoded.latents.shape[0]}")
        features, frame = self.decoder(encoded, queries)
        return ModelOutput(prediction=self.head(features), features=features, frame=frame, centre=encoded.centre)

    def forward(self, inputs: Views | PointCloud, queries) -> ModelOutput:
        return self.decode(self.encode(inputs), queries)


def build_model(cfg: ModelConfig, *, head_factory: Callable[[int], nn.Module] | None = None) -> PerceiverIO:
    return PerceiverIO(cfg, head_factory=head_factory)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

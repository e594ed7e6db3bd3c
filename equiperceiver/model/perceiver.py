"""The task-agnostic model: encoder + decoder + a task head."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from equiperceiver.data.views import Views
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.decoder import CanonicalDecoder, DefineDecoder, EquivariantDecoder
from equiperceiver.model.encoder import DefineEncoder, Encoded, EPIOEncoder
from equiperceiver.model.heads import DepthHead
from equiperceiver.model.inputs import RayQueries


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
    """EPIO or DeFiNe by configuration; ``head_factory(width) -> nn.Module`` comes from the task."""

    def __init__(self, cfg: ModelConfig, *, head_factory: Callable[[int], nn.Module] | None = None):
        super().__init__()
        self.cfg = cfg
        if cfg.kind == "epio":
            self.encoder = EPIOEncoder(cfg)
            self.decoder = CanonicalDecoder(cfg) if cfg.decoder.kind == "canonical" else EquivariantDecoder(cfg)
        else:
            self.encoder = DefineEncoder(cfg)
            self.decoder = DefineDecoder(cfg)
        self.head = (head_factory or DepthHead)(self.decoder.width)

    def encode(self, views: Views) -> Encoded:
        return self.encoder(views.images, views.intrinsics, views.cam_from_world)

    def decode(self, encoded: Encoded, queries: RayQueries) -> ModelOutput:
        if queries.origins.shape[0] != encoded.latents.shape[0]:
            raise ValueError(f"queries: batch {queries.origins.shape[0]} does not match the views' batch {encoded.latents.shape[0]}")
        features, frame = self.decoder(encoded, queries)
        return ModelOutput(prediction=self.head(features), features=features, frame=frame, centre=encoded.centre)

    def forward(self, views: Views, queries: RayQueries) -> ModelOutput:
        return self.decode(self.encode(views), queries)


def build_model(cfg: ModelConfig, *, head_factory: Callable[[int], nn.Module] | None = None) -> PerceiverIO:
    return PerceiverIO(cfg, head_factory=head_factory)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

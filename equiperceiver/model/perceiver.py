"""The task-agnostic model: encoder + decoder + a task head."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from equiperceiver.containers import FeatureQueries, ImageQueries, PointCloud, Views
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.contract import ModelContract, check_contract
from equiperceiver.model.decoder import CanonicalDecoder, DefineDecoder, EquivariantDecoder
from equiperceiver.model.encoder import (
    DefineEncoder,
    DefinePointEncoder,
    Encoded,
    EPIOEncoder,
    EPIOPointEncoder,
)
from equiperceiver.model.tokens import image_query_features


@dataclass
class ModelOutput:
    """``prediction (B, Q, out)`` invariant head output; ``features (B, Q, width)``; ``frame (B, 3, 3)``
    the canonical frame ``R`` (EPIO's canonical decoder only, else None); ``centre (B, 3)`` = ``t̄``.
    A task maps canonical-frame vectors ``x`` back to the world with ``R x`` (+ ``t̄`` for points).
    ``extras``: intermediate tensors a task's auxiliary loss may read (image correspondences: see
    :class:`~equiperceiver.model.matching.ImageCorrespondence`)."""

    prediction: torch.Tensor
    features: torch.Tensor
    frame: torch.Tensor | None
    centre: torch.Tensor
    extras: dict = field(default_factory=dict)


class PerceiverIO(nn.Module):
    """EPIO or DeFiNe by configuration, for the task's :class:`ModelContract`: its input container
    (:class:`Views` or :class:`PointCloud`) picks the encoder, its query container
    (:class:`RayQueries`, :class:`PointQueries`, :class:`ImageQueries`) the decoder's query features,
    its ``head(width)`` the output module. ``forward`` checks that it is given those containers.
    """

    def __init__(self, cfg: ModelConfig, contract: ModelContract):
        super().__init__()
        check_contract(cfg, contract)
        self.cfg, self.contract = cfg, contract
        points, normals, query_kind = (
            contract.input_kind == "points",
            contract.point_normals,
            contract.query_kind,
        )
        if cfg.kind == "epio":
            self.encoder = EPIOPointEncoder(cfg, normals=normals) if points else EPIOEncoder(cfg)
            if cfg.decoder.kind == "canonical":
                self.decoder = CanonicalDecoder(cfg, query_kind=query_kind, point_normals=normals)
            else:
                self.decoder = EquivariantDecoder(cfg)
        else:
            self.encoder = DefinePointEncoder(cfg, normals=normals) if points else DefineEncoder(cfg)
            self.decoder = DefineDecoder(cfg, query_kind=query_kind, point_normals=normals)
        self.head = contract.head(self.decoder.width)

    def encode(self, inputs: Views | PointCloud) -> Encoded:
        expected = self.contract.inputs
        if not isinstance(inputs, expected):
            raise TypeError(
                f"model inputs: the task declares {expected.__name__}, got {type(inputs).__name__}"
            )
        if isinstance(inputs, PointCloud):
            return self.encoder(inputs.points, inputs.normals)
        return self.encoder(inputs.images, inputs.intrinsics, inputs.cam_from_world)

    def decode(self, encoded: Encoded, queries) -> ModelOutput:
        if isinstance(queries, ImageQueries):
            if self.contract.queries is not ImageQueries:
                raise TypeError(
                    f"model queries: the task declares {self.contract.queries.__name__}, got ImageQueries"
                )
            features, raw = image_query_features(
                self.encoder.backbone, queries.images, pool=self.cfg.decoder.query_pool
            )
            maps = None
            if self.cfg.matching.correspondence_cells:
                maps = self.encoder.tokenizer.matching(raw)
                maps = maps.view(*queries.images.shape[:2], *maps.shape[1:])
            queries = FeatureQueries(features, maps)
        if queries.batch_size != encoded.latents.shape[0]:
            raise ValueError(
                f"queries: batch {queries.batch_size} does not match the inputs' batch "
                f"{encoded.latents.shape[0]}"
            )
        extras = {}
        features, frame = self.decoder(encoded, queries, extras)
        return ModelOutput(
            prediction=self.head(features),
            features=features,
            frame=frame,
            centre=encoded.centre,
            extras=extras,
        )

    def forward(self, inputs: Views | PointCloud, queries) -> ModelOutput:
        return self.decode(self.encode(inputs), queries)


def build_model(cfg: ModelConfig, contract: ModelContract) -> PerceiverIO:
    """The model of ``cfg`` for a task's ``contract`` (``task.model_contract()``)."""
    return PerceiverIO(cfg, contract)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())

"""The task-agnostic model core: EPIO (equivariant Perceiver IO) and the DeFiNe baseline."""

# the query containers live in equiperceiver.containers; re-exported here for one release
from equiperceiver.containers import (
    FeatureQueries,
    ImageQueries,
    PointQueries,
    RayQueries,
    queries_for_cameras,
)
from equiperceiver.model.config import BackboneConfig, DecoderConfig, EncodingConfig, ModelConfig
from equiperceiver.model.contract import RAY_DEPTH, ModelContract
from equiperceiver.model.heads import DepthHead, PoseHead, pose_from_output
from equiperceiver.model.perceiver import ModelOutput, PerceiverIO, build_model, count_parameters

__all__ = [
    "RAY_DEPTH",
    "BackboneConfig",
    "DecoderConfig",
    "DepthHead",
    "EncodingConfig",
    "ModelConfig",
    "ModelContract",
    "FeatureQueries",
    "ImageQueries",
    "ModelOutput",
    "PerceiverIO",
    "PointQueries",
    "PoseHead",
    "RayQueries",
    "build_model",
    "count_parameters",
    "pose_from_output",
    "queries_for_cameras",
]

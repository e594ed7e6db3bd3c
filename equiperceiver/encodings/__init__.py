"""Positional encodings: spherical-harmonic ray/camera embeddings (equivariant) and Fourier features
(invariant inputs)."""

from equiperceiver.encodings.fourier import FourierEncoding
from equiperceiver.encodings.spherical import (
    CameraRotationEmbedding,
    PointEmbedding,
    PointMomentEmbedding,
    RayCameraEmbedding,
    spherical_harmonics,
)

__all__ = [
    "CameraRotationEmbedding",
    "FourierEncoding",
    "PointEmbedding",
    "PointMomentEmbedding",
    "RayCameraEmbedding",
    "spherical_harmonics",
]

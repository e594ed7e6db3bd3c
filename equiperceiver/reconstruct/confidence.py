"""Dropping low-confidence depth before the consistency filter.

A depth model with a confidence output gives, per pixel, a value in (0, 1] (higher = more reliable:
``exp(-b)`` of the predicted Laplacian scale ``b`` of the log-depth error). Pixels below
``min_confidence`` lose their depth; ``DEFAULT_MIN_CONFIDENCE`` is the one default the CLI and the
options share (0 keeps everything).
"""

from __future__ import annotations

import numpy as np

DEFAULT_MIN_CONFIDENCE = 0.0


def confidence_filter(depths: np.ndarray, confidence: np.ndarray | None, min_confidence: float) -> np.ndarray:
    """``depths (V, H, W)`` with 0 where ``confidence (V, H, W)`` is below ``min_confidence``.

    ``confidence=None`` (a model without confidence, or GT/COLMAP depth) or ``min_confidence <= 0`` keeps
    every depth. Raises ``ValueError`` for a confidence map of another shape.
    """
    if confidence is None or min_confidence <= 0:
        return depths
    if confidence.shape != depths.shape:
        raise ValueError(f"confidence {confidence.shape} does not match depth {depths.shape}")
    return np.where(confidence >= min_confidence, depths, 0.0).astype(depths.dtype)


def kept_fractions(stages: dict[str, np.ndarray]) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Per stage (``name -> (V, H, W)`` bool of the pixels still holding depth after it): the fraction of
    all pixels kept, in total and per view."""
    total = {name: float(m.mean()) for name, m in stages.items()}
    per_view = {name: [float(v.mean()) for v in m] for name, m in stages.items()}
    return total, per_view

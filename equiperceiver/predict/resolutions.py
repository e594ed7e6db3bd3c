"""The model resolutions a stereo pair is predicted at: factors of the model size, and their sizes; the
strides its depth may be decoded at."""

from __future__ import annotations

import numpy as np

# ``inference.query_stride``: depth decoded at the centres of n x n blocks of the model size; each divides
# every model size (multiples of 8)
QUERY_STRIDES = (1, 2, 4, 8)


def check_resolutions(resolutions) -> tuple[float, ...]:
    """``resolutions`` as a tuple of floats; raises ValueError naming ``resolutions`` for an empty list or a
    value that is not a positive finite number."""
    try:
        resolutions = tuple(resolutions)
    except TypeError:  # not a list at all
        raise ValueError(f"resolutions: expected one or more positive numbers, got {resolutions!r}") from None
    if not resolutions or not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and x > 0
        for x in resolutions
    ):
        raise ValueError(f"resolutions: expected one or more positive numbers, got {resolutions!r}")
    return tuple(float(x) for x in resolutions)


def model_sizes(size: tuple[int, int], resolutions) -> list[tuple[int, int]]:
    """The model sizes ``(h, w)``: the model ``size`` times each of ``resolutions`` (multiples of 8, at
    least 8); raises as :func:`check_resolutions`."""
    from equiperceiver.data.transforms import scaled_size

    return [scaled_size(size, x) for x in check_resolutions(resolutions)]


def check_query_stride(stride, name: str) -> int:
    """``stride`` as an int; raises ValueError naming ``name`` unless it is one of :data:`QUERY_STRIDES`."""
    if isinstance(stride, bool) or stride not in QUERY_STRIDES:
        raise ValueError(f"{name}: expected one of {', '.join(map(str, QUERY_STRIDES))}, got {stride!r}")
    return int(stride)

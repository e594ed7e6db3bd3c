"""COLMAP's dense array files (``stereo/depth_maps/*.geometric.bin``, ``*.photometric.bin``, normal maps).

Format: an ASCII header ``width&height&channels&`` followed by ``width * height * channels`` little-endian
float32 values, channel-planar and row-major within a channel (COLMAP's ``Mat<float>``; its
``read_write_dense.py`` reads it as ``reshape((width, height, channels), order="F")``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.errors import DataError
from equiperceiver.files import require_file, write_bytes_atomic


def read_colmap_array(path: str | Path) -> np.ndarray:
    """``(H, W)`` (one channel) or ``(H, W, C)`` float32 from a COLMAP dense ``.bin`` file."""
    path = require_file(path, "COLMAP dense array")
    data = path.read_bytes()
    fields, start = [], 0
    for _ in range(3):
        end = data.find(b"&", start)
        if end < 0 or end - start > 12:
            raise DataError(path, "not a COLMAP dense array: expected a 'width&height&channels&' header")
        fields.append(data[start:end])
        start = end + 1
    try:
        width, height, channels = (int(f) for f in fields)
    except ValueError:
        raise DataError(path, f"not a COLMAP dense array: bad header {b'&'.join(fields)!r}") from None
    if min(width, height, channels) < 1:
        raise DataError(path, f"COLMAP dense array of size {width}x{height}x{channels}")
    count = width * height * channels
    if len(data) - start != 4 * count:
        raise DataError(
            path,
            f"COLMAP dense array {width}x{height}x{channels} needs {4 * count} bytes of data, "
            f"found {len(data) - start}",
        )
    values = np.frombuffer(data, dtype="<f4", count=count, offset=start)
    array = values.reshape(channels, height, width).transpose(1, 2, 0).astype(np.float32)
    return array[..., 0] if channels == 1 else array


def write_colmap_array(path: str | Path, array: np.ndarray) -> Path:
    """Write ``(H, W)`` or ``(H, W, C)`` float32 in COLMAP's dense format (atomically)."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3:
        raise ValueError(f"write_colmap_array: expected (H, W) or (H, W, C), got {array.shape}")
    height, width, channels = array.shape
    header = f"{width}&{height}&{channels}&".encode()
    return write_bytes_atomic(path, header + array.transpose(2, 0, 1).astype("<f4").tobytes())

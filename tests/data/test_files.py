"""File helpers (atomic writes, readers' errors), resizing with intrinsics, and preview grids."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from equiperceiver.data import DataError
from equiperceiver.data.depth_preview import colorize_depth, preview_grid
from equiperceiver.data.transforms import (
    fit_size,
    opencv_to_pixel_corner,
    resize_depth,
    scale_intrinsics,
)
from equiperceiver.files import (
    compact_json,
    read_depth_png,
    read_matrix_txt,
    read_rgb,
    write_bytes_atomic,
    write_png_atomic,
)


def test_atomic_write_replaces_whole_files_and_leaves_no_temporaries(tmp_path):
    path = tmp_path / "sub" / "a.bin"
    write_bytes_atomic(path, b"first")
    write_bytes_atomic(path, b"second")
    assert path.read_bytes() == b"second"
    assert [p.name for p in path.parent.iterdir()] == ["a.bin"]

    with pytest.raises(TypeError):
        write_bytes_atomic(path, object())  # fails inside the write: the old file survives intact
    assert path.read_bytes() == b"second" and [p.name for p in path.parent.iterdir()] == ["a.bin"]


def test_png_round_trips_and_depth_reader_checks(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    write_png_atomic(tmp_path / "rgb.png", rgb)
    np.testing.assert_array_equal(read_rgb(tmp_path / "rgb.png"), rgb)
    depth = np.array([[0, 1000, 65535]], dtype=np.uint16)
    write_png_atomic(tmp_path / "d.png", depth)
    np.testing.assert_allclose(read_depth_png(tmp_path / "d.png", units_per_metre=1000), [[0, 1.0, 65.535]])
    with pytest.raises(DataError, match=r"rgb\.png: expected a 16-bit depth PNG, got image mode RGB"):
        read_depth_png(tmp_path / "rgb.png", units_per_metre=1000)
    with pytest.raises(DataError, match="image not found"):
        read_rgb(tmp_path / "none.png")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(DataError, match=r"junk\.png: unreadable image"):
        read_rgb(tmp_path / "junk.png")
    (tmp_path / "m.txt").write_text("1 2\n3 x\n")
    with pytest.raises(DataError, match=r"m\.txt: unreadable matrix file"):
        read_matrix_txt(tmp_path / "m.txt", (2, 2))


def test_compact_json_keeps_matrix_rows_on_one_line():
    text = compact_json({"k": [[1.0, 0.0], [0.0, -2.5e-3]], "names": ["a", "b"]})
    assert "[1.0, 0.0]" in text and "[0.0, -0.0025]" in text and '"a"' in text


def test_resizing_scales_intrinsics_with_the_pixel_corner_convention():
    k = np.array([[100.0, 0, 32.0], [0, 90.0, 24.0], [0, 0, 1]])
    half = scale_intrinsics(k, 0.5, 0.5)
    # a ray hitting image coordinate x in the 64x48 image hits x / 2 in the 32x24 image
    ray = np.array([0.1, -0.2, 1.0])
    np.testing.assert_allclose((half @ ray)[:2], (k @ ray)[:2] / 2)
    np.testing.assert_allclose(half[:2, 2], [16.0, 12.0])  # the centre stays the centre
    np.testing.assert_allclose(opencv_to_pixel_corner(k)[:2, 2], [32.5, 24.5])
    assert fit_size(1079, 1919, 480) == (270, 480) and fit_size(10, 20, None) == (10, 20)
    depth = np.arange(16, dtype=np.float32).reshape(4, 4)
    np.testing.assert_array_equal(resize_depth(depth, (2, 2)), [[5, 7], [13, 15]])  # nearest, never blended


def test_preview_grid_and_depth_colours():
    depth = np.linspace(1, 3, 20).reshape(4, 5).astype(np.float32)
    depth[0, 0] = 0
    colours = colorize_depth(depth)
    assert colours.shape == (4, 5, 3) and (colours[0, 0] == 0).all() and colours[1:].any()
    assert not np.array_equal(colours[1, 0], colours[3, 4])  # near and far differ
    grid = preview_grid(np.random.rand(3, 4, 5, 3), np.stack([depth] * 3), max_views=2)
    assert grid.shape == (2 * 4 + 4, 2 * 5 + 4, 3) and grid.dtype == np.uint8
    Image.fromarray(grid)  # a valid image

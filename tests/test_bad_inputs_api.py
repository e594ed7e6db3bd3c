"""The Python API driven through a table of bad inputs (issue 29): each row is one call that must raise
one exception of the given type whose message (one line) holds the given text."""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import equiperceiver
from equiperceiver.cli import main
from equiperceiver.data.errors import DataError

ROOT = Path(__file__).resolve().parents[1]
K = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def predictor():
    return equiperceiver.load("pretrained:stereo-epio", device="cpu")


@dataclass
class Ctx:
    tmp: Path
    monkeypatch: pytest.MonkeyPatch
    predictor: object


def _huge_png(path: Path, width: int = 20000, height: int = 10000) -> Path:
    """A PNG whose header says ``width x height`` (its pixel data is cut short: only the header is read)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    signature = b"\x89PNG\r\n\x1a\n"
    path.write_bytes(signature + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64)))
    return path


def _small_png(path: Path) -> Path:
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(path)
    return path


def _poses(n: int) -> np.ndarray:
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, 0, 3] = 0.2 * np.arange(n)
    return poses


def _predict(c: Ctx, images) -> None:
    c.predictor.predict_depth(images, np.repeat(K[None], len(images), axis=0), _poses(len(images)))


def _model_listing_an_image_twice(c: Ctx) -> Path:
    model = c.tmp / "sparse"
    model.mkdir()
    (model / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    entries = "1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0.1 0 0 1 b.png\n\n3 1 0 0 0 0.2 0 0 1 a.png\n\n"
    (model / "images.txt").write_text(entries)
    (model / "points3D.txt").write_text("")
    return model


def _read_over_a_lowered_limit(c: Ctx):
    from equiperceiver import files

    c.monkeypatch.setattr(files, "MAX_IMAGE_PIXELS", 1000)
    return files.read_rgb(_small_png(c.tmp / "small.png"))


def _read_colmap_model(c: Ctx):
    from equiperceiver.data.colmap import read_colmap_model

    return read_colmap_model(_model_listing_an_image_twice(c))


def _read_rgb(c: Ctx):
    from equiperceiver.files import read_rgb

    return read_rgb(_huge_png(c.tmp / "big.png"))


def _image_size(c: Ctx):
    from equiperceiver.files import image_size

    return image_size(_huge_png(c.tmp / "big.png"))


RGB = np.zeros((120, 160, 3), np.uint8)
# id, call(ctx), exception type, text the one-line message holds
ROWS = [
    (
        "predict-depth-views-of-two-sizes",
        lambda c: _predict(c, [RGB, np.zeros((240, 320, 3), np.uint8)]),
        ValueError,
        "images: views must share one size (view 0 is 120x160, view 1 is 240x320)",
    ),
    (
        "predict-depth-views-of-two-sizes-as-a-tuple",
        lambda c: _predict(c, (RGB, RGB, np.zeros((120, 161, 3), np.float32))),
        ValueError,
        "images: views must share one size (view 0 is 120x160, view 2 is 120x161)",
    ),
    (
        "predict-depth-a-grey-view-among-colour-ones",
        lambda c: _predict(c, [RGB, RGB[..., 0]]),
        ValueError,
        "images[1]: expected a (H, W, 3) colour image, got shape (120, 160)",
    ),
    (
        "read-rgb-image-too-large",
        _read_rgb,
        DataError,
        "big.png: image too large (20000x10000 pixels, at most 89,478,485)",
    ),
    ("image-size-image-too-large", _image_size, DataError, "big.png: image too large (20000x10000 pixels"),
    (
        "read-rgb-over-a-lowered-limit",
        _read_over_a_lowered_limit,
        DataError,
        "small.png: image too large (64x48 pixels, at most 1,000)",
    ),
    (
        "read-colmap-model-image-listed-twice",
        _read_colmap_model,
        DataError,
        "images.txt: the image a.png is listed twice (image ids 1 and 3)",
    ),
]


@pytest.mark.parametrize("call, kind, text", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_api_input_gives_one_line(call, kind, text, predictor, tmp_path, monkeypatch):
    with pytest.raises(kind, match=re.escape(text)) as exc:
        call(Ctx(tmp=tmp_path, monkeypatch=monkeypatch, predictor=predictor))
    assert type(exc.value) is kind and "\n" not in str(exc.value)


def test_export_replaces_only_a_checkpoint_and_only_with_overwrite(tmp_path, capsys):
    """`export --out` over its own earlier export: refused, then replaced with --overwrite."""
    source = str(ROOT / "equiperceiver" / "weights" / "stereo-epio")
    out = tmp_path / "exported"
    assert main(["export", source, "--out", str(out)]) == 0
    first = (out / "model.safetensors").read_bytes()
    with pytest.raises(SystemExit) as exc:
        main(["export", source, "--out", str(out), "--dtype", "float32"])
    assert exc.value.code == 1 and "--overwrite" in capsys.readouterr().err
    assert (out / "model.safetensors").read_bytes() == first
    assert main(["export", source, "--out", str(out), "--dtype", "float32", "--overwrite"]) == 0
    assert (out / "model.safetensors").read_bytes() != first
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["export", source, "--out", str(empty)]) == 0  # an empty folder holds nothing to lose


def _plane_scene(root: Path) -> Path:
    """Three 64x48 views 0.2 apart looking at the plane z = 2: images, gt depth (2 m), cameras.json and a
    COLMAP text model with points on the plane (returned)."""
    import json

    model, images, depth = root / "sparse" / "0", root / "images", root / "depth"
    for folder in (model, images, depth):
        folder.mkdir(parents=True)
    points = np.array([[x, y, 2.0] for x in np.linspace(-0.6, 0.8, 8) for y in np.linspace(-0.4, 0.4, 5)])
    tracks: list[list[str]] = [[] for _ in points]
    entries, views = [], []
    for j in range(3):
        uv = (points - [0.2 * j, 0.0, 0.0]) @ K.T
        xy = uv[:, :2] / uv[:, 2:]
        obs = []
        for i in np.flatnonzero((xy[:, 0] > 0) & (xy[:, 0] < 64) & (xy[:, 1] > 0) & (xy[:, 1] < 48)):
            tracks[i].append(f"{j + 1} {len(obs)}")
            obs.append(f"{xy[i, 0]:.6f} {xy[i, 1]:.6f} {i + 1}")
        entries.append(f"{j + 1} 1 0 0 0 {-0.2 * j:g} 0 0 1 {j}.png\n{' '.join(obs)}\n")
        views.append({"image": f"images/{j}.png", "K": K.tolist(), "world_from_cam": _poses(3)[j].tolist()})
        rgb = np.random.default_rng(j).integers(0, 255, (48, 64, 3), np.uint8)
        Image.fromarray(rgb).save(images / f"{j}.png")
        Image.fromarray(np.full((48, 64), 2000, np.uint16)).save(depth / f"{j}.png")
    (model / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    (model / "images.txt").write_text("".join(entries))
    lines = [
        f"{i + 1} {p[0]:g} {p[1]:g} {p[2]:g} 128 128 128 0.1 {' '.join(t)}\n"
        for i, (p, t) in enumerate(zip(points, tracks))
        if t
    ]
    (model / "points3D.txt").write_text("".join(lines))
    (root / "cameras.json").write_text(json.dumps({"views": views}))
    return model


def test_overwrite_replaces_the_runs_own_files_and_keeps_the_rest(tmp_path, capsys):
    """Without overwrite an earlier output is refused before any work; with it the run's own files are
    replaced and a file of the user's in the folder is kept."""
    from equiperceiver.reconstruct import ReconstructOptions, reconstruct

    model = _plane_scene(tmp_path / "scene")
    out = tmp_path / "out"
    (out / "depth").mkdir(parents=True)
    (out / "notes.txt").write_text("mine\n")
    (out / "depth" / "1.png").write_bytes(b"old")
    options = ReconstructOptions(depth_source="gt", mesh="none", progress=False)
    with pytest.raises(DataError, match=r"out/depth/1.png: already exists .*overwrite=True"):
        reconstruct(model, out_dir=out, options=options)
    assert sorted(p.name for p in out.rglob("*")) == ["1.png", "depth", "notes.txt"]
    reconstruct(model, out_dir=out, options=options, overwrite=True)
    assert (out / "depth" / "1.png").read_bytes() != b"old" and (out / "notes.txt").read_text() == "mine\n"
    assert (out / "points.ply").is_file() and (out / "report.json").is_file()
    # predict into a folder holding one of its files: refused, then replaced with --overwrite
    predicted = tmp_path / "predicted"
    predicted.mkdir()
    (predicted / "notes.txt").write_text("mine\n")
    (predicted / "points").mkdir()
    (predicted / "points" / "0.ply").write_bytes(b"old")
    argv = ["predict", "--cameras", str(tmp_path / "scene" / "cameras.json"), "--out", str(predicted)]
    argv += [
        "--checkpoint",
        "pretrained:stereo-epio",
        "--device",
        "cpu",
        "--resolutions",
        "1",
        "--no-progress",
    ]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 1 and "points/0.ply: already exists" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert (predicted / "points" / "0.ply").read_bytes() != b"old"
    assert (predicted / "notes.txt").read_text() == "mine\n" and (predicted / "depth" / "2.npy").is_file()

"""The CLI driven through a table of bad inputs and faults (issue 13).

Every row asserts: the exit code (2 usage/config, 1 data/runtime), exactly one error line naming the
offending key or file, no traceback, no "internal error", and that every file that existed before the
command is unchanged afterwards (nothing lost, nothing half-written).
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch
from PIL import Image

from equiperceiver.cli import main
from equiperceiver.train.runner import run_task

ROOT = Path(__file__).resolve().parents[1]
TASK = str(ROOT / "tasks" / "stereo_depth")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    return run_task(TASK, preset="smoke", out_dir=tmp_path_factory.mktemp("bad") / "run", progress=False)


@dataclass
class Env:
    """One row's sandbox: ``root`` (cwd), a copy of the smoke run at ``run``, a file ``afile``."""

    root: Path

    @property
    def run(self) -> Path:
        return self.root / "run"

    @property
    def ckpt(self) -> Path:
        return self.run / "checkpoint"

    @property
    def afile(self) -> Path:
        return self.root / "afile.txt"

    @property
    def marker(self) -> Path:
        return self.root / "EXECUTED"


EVIL_TASK = """from pathlib import Path
Path({marker!r}).write_text("code named by a checkpoint was executed")
"""


def _evil_folder(env: Env, name: str = "evil") -> Path:
    folder = env.root / name
    folder.mkdir()
    (folder / "task.py").write_text(EVIL_TASK.format(marker=str(env.marker)))
    return folder


def _edit_config(env: Env, edit: Callable[[str], str]) -> None:
    file = env.ckpt / "config.yaml"
    file.write_text(edit(file.read_text()))
    (env.ckpt / "manifest.json").unlink(missing_ok=True)  # a hand-edited checkpoint: sizes no longer match


def _set_model(env: Env, **values) -> None:
    """Change the checkpoint's saved model config (the ``model:`` section weights are built from)."""
    import yaml

    _edit_config(
        env,
        lambda t: yaml.safe_dump(
            {**(d := yaml.safe_load(t)), "model": {**d["model"], **values}}, sort_keys=False
        ),
    )


def _truncate(file: Path, keep: float = 0.5) -> None:
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * keep)])
    (file.parent / "manifest.json").unlink(missing_ok=True)


class _Payload:
    def __reduce__(self):
        return (Path.write_text, (Path("EXECUTED_BY_PICKLE"), "unpickled"))


def _malicious_trainer(env: Env) -> None:
    torch.save({"step": 1, "payload": _Payload()}, env.ckpt / "trainer.pt")
    (env.ckpt / "manifest.json").unlink(missing_ok=True)


def _colmap(env: Env, quaternion: str = "1 0 0 0") -> Path:
    """A two-image COLMAP text model (first image's rotation ``quaternion``) with images."""
    model, images = env.root / "scene" / "sparse" / "0", env.root / "scene" / "images"
    model.mkdir(parents=True)
    images.mkdir()
    (model / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    (model / "images.txt").write_text(f"1 {quaternion} 0 0 0 1 a.png\n\n2 1 0 0 0 0.1 0 0 1 b.png\n\n")
    (model / "points3D.txt").write_text("")
    for n in "ab":
        Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(images / f"{n}.png")
    return model


def _unreadable_images(env: Env) -> Path:
    folder = env.root / "photos"
    folder.mkdir()
    for i in range(3):
        Image.fromarray(np.random.default_rng(i).integers(0, 255, (48, 64, 3), np.uint8)).save(
            folder / f"{i}.png"
        )
    (folder / "1.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    return folder


def _invalid_gt(env: Env) -> Path:
    assert (
        main(
            [
                "synth",
                "--out",
                str(env.root / "syn"),
                "--scenes",
                "1",
                "--views-per-scene",
                "2",
                "--size",
                "32x32",
                "--no-progress",
            ]
        )
        == 0
    )
    for f in (env.root / "syn").glob("scene_*/depth/*.png"):
        Image.fromarray(np.zeros((32, 32), np.uint16)).save(f)
    return env.root / "syn"


def _evil_yaml(env: Env) -> Path:
    f = env.root / "evil.yaml"
    f.write_text("train: !!python/object/apply:os.system ['touch EXECUTED']\n")
    return f


def _nothing(env: Env) -> None:
    return None


PLANE_K = [[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]]


def _plane(env: Env, names: tuple[str, ...] = ("0.png", "1.png", "2.png")) -> Path:
    """A scene that reconstructs in seconds: 64x48 views 0.2 apart along x looking at the plane z = 2
    (``scene/images``, gt depth 2 m in ``scene/depth``, ``scene/cameras.json``); returns its COLMAP text
    model (``scene/sparse/0``, a grid of points on the plane). A name listed twice is two entries."""
    import json

    scene = env.root / "scene"
    model, images, depth = scene / "sparse" / "0", scene / "images", scene / "depth"
    for folder in (model, images, depth):
        folder.mkdir(parents=True, exist_ok=True)
    k = np.array(PLANE_K)
    points = np.array([[x, y, 2.0] for x in np.linspace(-0.6, 0.8, 8) for y in np.linspace(-0.4, 0.4, 5)])
    tracks: list[list[str]] = [[] for _ in points]
    entries, views = [], []
    for j, name in enumerate(names):
        x = 0.2 * j
        uv = (points - [x, 0.0, 0.0]) @ k.T
        xy = uv[:, :2] / uv[:, 2:]
        obs = []
        for i in np.flatnonzero((xy[:, 0] > 0) & (xy[:, 0] < 64) & (xy[:, 1] > 0) & (xy[:, 1] < 48)):
            tracks[i].append(f"{j + 1} {len(obs)}")
            obs.append(f"{xy[i, 0]:.6f} {xy[i, 1]:.6f} {i + 1}")
        entries.append(f"{j + 1} 1 0 0 0 {-x:g} 0 0 1 {name}\n{' '.join(obs)}\n")
        views.append({"image": f"images/{name}", "K": PLANE_K, "world_from_cam": np.eye(4).tolist()})
        views[-1]["world_from_cam"][0][3] = x
        rgb = np.random.default_rng(j).integers(0, 255, (48, 64, 3), np.uint8)
        Image.fromarray(rgb).save(images / name)
        Image.fromarray(np.full((48, 64), 2000, np.uint16)).save(depth / f"{Path(name).stem}.png")
    (model / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    (model / "images.txt").write_text("".join(entries))
    (model / "points3D.txt").write_text(
        "".join(
            f"{i + 1} {p[0]:g} {p[1]:g} {p[2]:g} 128 128 128 0.1 {' '.join(t)}\n"
            for i, (p, t) in enumerate(zip(points, tracks))
            if t
        )
    )
    (scene / "cameras.json").write_text(json.dumps({"views": views}))
    return model


def _files(folder: Path, *names: str) -> None:
    """Files a user (or an earlier run) left in ``folder``."""
    for name in names:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(b"kept: " + name.encode())


def _huge_png(path: Path, width: int = 20000, height: int = 10000) -> Path:
    """A PNG whose header says ``width x height`` (its pixel data is cut short: only the header is read)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)
    signature = b"\x89PNG\r\n\x1a\n"
    path.write_bytes(signature + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


def _photos_and_old_sfm(env: Env) -> Path:
    """A folder of photos (no model: predict/reconstruct run SfM into out/colmap) and an earlier
    out/colmap/."""
    photos = _plane(env).parents[1] / "images"
    _files(env.root / "out" / "colmap", "database.db", "sparse/0/cameras.bin")
    return photos


def _predict_files(env: Env) -> list[str]:
    cameras = env.root / "scene" / "cameras.json"
    out = str(env.root / "out")
    return ["predict", "--cameras", str(cameras), "--checkpoint", str(env.run), "--out", out, "--no-progress"]


def _reconstruct_gt(env: Env, model: Path) -> list[str]:
    args = ["--depth-source", "gt", "--mesh", "none", "--no-progress", "--out", str(env.root / "out")]
    return ["reconstruct", str(model), *args]


R = "--quiet"
# id, setup(env) (its return value is available to argv as `x`), argv(env, x), exit code, texts the line names
ROWS = [
    # --- export, predict, reconstruct never replace what --out holds without --overwrite (issue 29) ---
    (
        "export-into-a-folder-of-other-files",
        lambda e: _files(e.root / "mydir", "notes.txt", "photos/a.jpg"),
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "mydir")],
        1,
        ["mydir", "not a checkpoint"],
    ),
    (
        "export-beside-a-user-folder-named-like-its-temporary",
        lambda e: _files(e.root / "exp.tmp", "notes.txt"),
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "exp")],
        1,
        ["exp.tmp", "not a checkpoint", "notes.txt"],
    ),
    (
        "export-over-a-checkpoint-with-other-files",
        lambda e: (shutil.copytree(e.ckpt, e.root / "exp"), _files(e.root / "exp", "notes.txt")),
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "exp"), "--overwrite"],
        1,
        ["exp", "notes.txt"],
    ),
    (
        "export-over-a-checkpoint",
        lambda e: shutil.copytree(e.ckpt, e.root / "exported"),
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "exported")],
        1,
        ["exported", "already holds a checkpoint", "--overwrite"],
    ),
    (
        "export-size-not-a-multiple-of-8",
        lambda e: None,
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "exp"), "--size", "100,256"],
        2,
        ["--size", "multiples of 8", "100,256"],
    ),
    (
        "export-query-stride-not-a-divisor-of-8",
        lambda e: None,
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "exp"), "--query-stride", "3"],
        2,
        ["--query-stride", "invalid choice", "3"],
    ),
    (
        "predict-existing-sfm-folder",
        _photos_and_old_sfm,
        lambda e, x: ["predict", str(x), *_predict_files(e)[3:]],
        1,
        ["colmap/database.db", "--overwrite"],
    ),
    (
        "reconstruct-existing-sfm-folder",
        _photos_and_old_sfm,
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["colmap/database.db", "--overwrite"],
    ),
    (
        "reconstruct-existing-outputs",
        lambda e: (_plane(e), _files(e.root / "out", "points.ply", "preview.png", "depth/0.png"))[0],
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["out/points.ply", "--overwrite"],
    ),
    (
        "reconstruct-existing-depth-png",
        lambda e: (_plane(e), _files(e.root / "out", "depth/1.color.png"))[0],
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["out/depth/1.color.png", "--overwrite"],
    ),
    (
        "predict-existing-npy",
        lambda e: (_plane(e), _files(e.root / "out", "depth/1.npy"))[0],
        lambda e, x: _predict_files(e),
        1,
        ["out/depth/1.npy", "--overwrite"],
    ),
    (
        "predict-existing-point-cloud",
        lambda e: (_plane(e), _files(e.root / "out", "points/2.ply"))[0],
        lambda e, x: ["predict", str(x), *_predict_files(e)[3:]],
        1,
        ["out/points/2.ply", "--overwrite"],
    ),
    # --- outputs are named by the image's stem: two images of one stem would write the same files ------
    (
        "predict-views-share-a-stem",
        lambda e: _plane(e, ("a.png", "a.jpg")),
        lambda e, x: _predict_files(e),
        1,
        ["cameras.json", "a.png", "a.jpg"],
    ),
    (
        "reconstruct-views-share-a-stem",
        lambda e: _plane(e, ("a.png", "b.png", "a.jpg")),
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["images.txt", "a.png", "a.jpg"],
    ),
    (
        "reconstruct-image-listed-twice",
        lambda e: _plane(e, ("0.png", "1.png", "0.png")),
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["images.txt", "0.png", "twice"],
    ),
    # --- an image too large to decode is named, not an internal error ---------------------------------
    (
        "predict-image-too-large",
        lambda e: _huge_png(_plane(e, ("0.png", "big.png")).parents[1] / "images" / "big.png"),
        lambda e, x: _predict_files(e),
        1,
        ["images/big.png", "image too large (20000x10000 pixels, at most 89,478,485)"],
    ),
    (
        "reconstruct-image-too-large",
        lambda e: (m := _plane(e, ("0.png", "big.png")), _huge_png(m.parents[1] / "images" / "big.png"))[0],
        lambda e, x: _reconstruct_gt(e, x),
        1,
        ["images/big.png", "image too large"],
    ),
    # --- run: config values, named by key --------------------------------------------------------------
    ("run-unknown-task", _nothing, lambda e, x: ["run", "no_such_task", R], 2, ["no_such_task"]),
    (
        "run-lr-negative",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.lr=-1", R],
        2,
        ["train.lr"],
    ),
    (
        "run-lr-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.lr=0", R],
        2,
        ["train.lr"],
    ),
    (
        "run-batch-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.batch_size=0", R],
        2,
        ["train.batch_size"],
    ),
    (
        "run-eval-batch-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "eval.batch_size=0", R],
        2,
        ["eval.batch_size"],
    ),
    (
        "run-latents-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "model.num_latents=0", R],
        2,
        ["model.num_latents"],
    ),
    (
        "run-latents-negative",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "model.num_latents=-4", R],
        2,
        ["model.num_latents"],
    ),
    (
        "run-backbone-width-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "model.backbone.widths=[0,8,8,8]", R],
        2,
        ["model.backbone.widths"],
    ),
    (
        "run-height-zero",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "task.data.height=0", R],
        2,
        ["task.data.height"],
    ),
    (
        "run-width-negative",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "task.data.width=-8", R],
        2,
        ["task.data.width"],
    ),
    (
        "run-steps-negative",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.steps=-1", R],
        2,
        ["train.steps"],
    ),
    (
        "run-device-unknown",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.device=gpu", R],
        2,
        ["train.device"],
    ),
    (
        "run-device-unavailable",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.device=cuda:99", R],
        2,
        ["train.device", "not available"],
    ),
    (
        "run-unknown-key",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.stepz=3", R],
        2,
        ["stepz"],
    ),
    (
        "run-wrong-type",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "train.steps=many", R],
        2,
        ["train.steps"],
    ),
    (
        "run-unknown-model-kind",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "model.kind=transformer", R],
        2,
        ["model.kind"],
    ),
    (
        "run-override-not-key-value",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "banana", R],
        2,
        ["banana"],
    ),
    ("run-unknown-preset", _nothing, lambda e, x: ["run", TASK, "--preset", "nope", R], 2, ["nope"]),
    (
        "run-config-missing",
        _nothing,
        lambda e, x: ["run", TASK, "--config", str(e.root / "missing.yaml"), R],
        2,
        ["missing.yaml"],
    ),
    (
        "run-config-python-tag",
        _evil_yaml,
        lambda e, x: ["run", TASK, "--config", str(x), R],
        2,
        ["evil.yaml"],
    ),
    ("run-unknown-option", _nothing, lambda e, x: ["run", TASK, "--bogus", R], 2, ["--bogus"]),
    # --- run: the run folder ------------------------------------------------------------------------------
    ("run-resume-without-out", _nothing, lambda e, x: ["run", TASK, "--resume", R], 2, ["--resume", "--out"]),
    (
        "run-resume-and-overwrite",
        _nothing,
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", "--overwrite", R],
        2,
        ["--overwrite"],
    ),
    (
        "run-resume-with-preset",
        _nothing,
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", "--preset", "smoke", R],
        2,
        ["--preset"],
    ),
    (
        "run-out-is-a-file",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "--out", str(e.afile), R],
        2,
        ["afile.txt", "not a folder"],
    ),
    (
        "run-out-below-a-file",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "--out", str(e.afile / "x"), R],
        2,
        ["afile.txt"],
    ),
    (
        "run-existing-run",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "--out", str(e.run), R],
        2,
        ["already holds a run", "--resume", "--overwrite"],
    ),
    (
        "run-overwrite-bad-override",
        _nothing,
        lambda e, x: ["run", TASK, "--preset", "smoke", "--out", str(e.run), "--overwrite", "train.lr=-1", R],
        2,
        ["train.lr"],
    ),
    (
        "run-resume-missing-folder",
        _nothing,
        lambda e, x: ["run", TASK, "--out", str(e.root / "nowhere"), "--resume", R],
        2,
        ["nowhere"],
    ),
    (
        "run-resume-not-a-run",
        lambda e: (e.root / "empty").mkdir(),
        lambda e, x: ["run", TASK, "--out", str(e.root / "empty"), "--resume", R],
        1,
        ["config.yaml"],
    ),
    (
        "run-resume-other-shapes",
        _nothing,
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", "model.num_latents=16", R],
        1,
        ["model.safetensors", "do not fit"],
    ),
    (
        "run-resume-truncated-trainer",
        lambda e: _truncate(e.ckpt / "trainer.pt"),
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", R],
        1,
        ["trainer.pt", "not a valid checkpoint"],
    ),
    (
        "run-resume-malicious-trainer",
        _malicious_trainer,
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", R],
        1,
        ["trainer.pt", "not a valid checkpoint"],
    ),
    (
        "run-resume-truncated-weights",
        lambda e: _truncate(e.ckpt / "model.safetensors"),
        lambda e, x: ["run", TASK, "--out", str(e.run), "--resume", R],
        1,
        ["model.safetensors"],
    ),
    # --- eval ----------------------------------------------------------------------------------------------
    (
        "eval-missing",
        _nothing,
        lambda e, x: ["eval", str(e.root / "nowhere"), R],
        1,
        ["nowhere", "no checkpoint"],
    ),
    (
        "eval-truncated-weights",
        lambda e: _truncate(e.ckpt / "model.safetensors"),
        lambda e, x: ["eval", str(e.run), R],
        1,
        ["model.safetensors", "truncated"],
    ),
    (
        "eval-yaml-python-tag",
        lambda e: _edit_config(e, lambda t: "evil: !!python/object/apply:os.system ['true']\n" + t),
        lambda e, x: ["eval", str(e.run), R],
        1,
        ["config.yaml", "plain YAML"],
    ),
    (
        "eval-config-not-a-mapping",
        lambda e: _edit_config(e, lambda t: "- just\n- a list\n"),
        lambda e, x: ["eval", str(e.run), R],
        1,
        ["config.yaml", "mapping"],
    ),
    (
        "eval-other-shapes",
        lambda e: _set_model(e, num_latents=16),
        lambda e, x: ["eval", str(e.run), R],
        1,
        ["model.safetensors", "do not fit"],
    ),
    (
        "eval-bad-model-config",
        lambda e: _set_model(e, num_latents=-1),
        lambda e, x: ["eval", str(e.run), R],
        1,
        ["config.yaml", "num_latents"],
    ),
    (
        "eval-unregistered-task",
        lambda e: _edit_config(e, lambda t: t.replace("task: stereo_depth", "task: nope", 1)),
        lambda e, x: ["eval", str(e.run), R],
        2,
        ["nope", "registered"],
    ),
    (
        "eval-task-names-a-path",
        lambda e: _edit_config(e, lambda t: t.replace("task: stereo_depth", f"task: {_evil_folder(e)}", 1)),
        lambda e, x: ["eval", str(e.run), R],
        2,
        ["registered"],
    ),
    (
        "eval-task-names-a-cwd-folder",
        lambda e: _edit_config(
            e, lambda t: (_evil_folder(e), t.replace("task: stereo_depth", "task: evil", 1))[1]
        ),
        lambda e, x: ["eval", str(e.run), R],
        2,
        ["evil", "registered"],
    ),
    (
        "eval-bad-override",
        _nothing,
        lambda e, x: ["eval", str(e.run), "eval.batch_size=0", R],
        2,
        ["eval.batch_size"],
    ),
    (
        "eval-out-is-a-file",
        _nothing,
        lambda e, x: ["eval", str(e.run), "--out", str(e.afile), R],
        2,
        ["afile.txt"],
    ),
    (
        "eval-unknown-pretrained",
        _nothing,
        lambda e, x: ["eval", "pretrained:nope", R],
        1,
        ["pretrained:nope"],
    ),
    ("eval-default-needs-data", _nothing, lambda e, x: ["eval", R], 2, ["--data"]),
    (
        "eval-data-missing",
        _nothing,
        lambda e, x: ["eval", str(e.run), "--data", str(e.root / "nodata"), R],
        1,
        ["nodata"],
    ),
    (
        "eval-no-valid-gt",
        _invalid_gt,
        lambda e, x: ["eval", str(e.run), "--data", str(x), "--out", str(e.root / "ev"), R],
        1,
        ["syn", "valid ground-truth"],
    ),
    (
        "eval-task-folder-of-another-task",
        lambda e: shutil.copytree(ROOT / "tasks" / "pose", e.root / "pose"),
        lambda e, x: ["eval", str(e.run), "--task", str(e.root / "pose"), R],
        2,
        ["pose", "stereo_depth"],
    ),
    # --- reconstruct, export, sfm -------------------------------------------------------------------------
    (
        "reconstruct-missing",
        _nothing,
        lambda e, x: ["reconstruct", str(e.root / "nowhere"), "--out", str(e.root / "o"), "--no-progress"],
        1,
        ["nowhere"],
    ),
    (
        "reconstruct-zero-quaternion",
        lambda e: _colmap(e, "0 0 0 0"),
        lambda e, x: [
            "reconstruct",
            str(x),
            "--depth-source",
            "gt",
            "--out",
            str(e.root / "o"),
            "--no-progress",
        ],
        1,
        ["images.txt", "quaternion"],
    ),
    (
        "reconstruct-truncated-checkpoint",
        lambda e: (_colmap(e), _truncate(e.ckpt / "model.safetensors"))[0],
        lambda e, x: [
            "reconstruct",
            str(x),
            "--checkpoint",
            str(e.run),
            "--out",
            str(e.root / "o"),
            "--no-progress",
        ],
        1,
        ["model.safetensors"],
    ),
    (
        "reconstruct-device-unavailable",
        _colmap,
        lambda e, x: [
            "reconstruct",
            str(x),
            "--checkpoint",
            str(e.run),
            "--device",
            "cuda:99",
            "--out",
            str(e.root / "o"),
            "--no-progress",
        ],
        2,
        ["--device"],
    ),
    (
        "reconstruct-views-zero",
        _colmap,
        lambda e, x: ["reconstruct", str(x), "--views", "0", "--out", str(e.root / "o")],
        2,
        ["--views"],
    ),
    (
        "reconstruct-refine-window-even",
        _colmap,
        lambda e, x: ["reconstruct", str(x), "--refine-window", "4", "--out", str(e.root / "o")],
        2,
        ["--refine-window", "expected an odd integer >= 3, got 4"],
    ),
    (
        "reconstruct-metric-and-scale",
        _colmap,
        lambda e, x: ["reconstruct", str(x), "--metric", "--scale", "2", "--out", str(e.root / "o")],
        2,
        ["scale"],
    ),
    (
        "reconstruct-out-is-a-file",
        _colmap,
        lambda e, x: ["reconstruct", str(x), "--depth-source", "gt", "--out", str(e.afile)],
        2,
        ["afile.txt"],
    ),
    (
        "export-truncated",
        lambda e: _truncate(e.ckpt / "model.safetensors"),
        lambda e, x: ["export", str(e.run), "--out", str(e.root / "x")],
        1,
        ["model.safetensors"],
    ),
    (
        "export-missing",
        _nothing,
        lambda e, x: ["export", str(e.root / "nowhere"), "--out", str(e.root / "x")],
        1,
        ["nowhere"],
    ),
    (
        "sfm-unreadable-images",
        _unreadable_images,
        lambda e, x: ["sfm", str(x), "--out", str(e.root / "sfm"), "--no-progress"],
        1,
        ["1.png", "unreadable"],
    ),
    # --- a bare task name is the registered task, never a folder of that name in the cwd ------------------
    (
        "run-bare-name-is-the-registered-task",
        lambda e: _evil_folder(e, "stereo_depth"),
        lambda e, x: ["run", "stereo_depth", "--preset", "smoke", "train.lr=-1", R],
        2,
        ["train.lr"],
    ),
    (
        "eval-bare-task-name-is-the-registered-task",
        lambda e: _evil_folder(e, "pose"),
        lambda e, x: ["eval", str(e.run), "--task", "pose", R],
        2,
        ["pose", "stereo_depth"],
    ),
    (
        "run-unknown-name-of-a-folder-here",
        lambda e: _evil_folder(e, "my_task"),
        lambda e, x: ["run", "my_task", R],
        2,
        ["my_task", "stereo_depth", "./my_task"],
    ),
]


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in root.rglob("*")
        if p.is_file()
    }


@pytest.mark.parametrize("setup, argv, code, texts", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_input_gives_one_line(setup, argv, code, texts, smoke_run, tmp_path, monkeypatch, capsys):
    env = Env(tmp_path)
    shutil.copytree(smoke_run, env.run)
    env.afile.write_text("a file, not a folder\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("EQUIPERCEIVER_WEIGHTS", str(tmp_path / "no_weights"))
    x = setup(env)
    capsys.readouterr()
    before = _snapshot(tmp_path)
    try:
        got = main(argv(env, x))
    except SystemExit as exc:
        got = exc.code
    err = capsys.readouterr().err
    assert got == code, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    line = lines[0]
    assert "Traceback" not in err and "internal error" not in line, err
    assert line.count(f"equiperceiver {argv(env, x)[0]}:") == 1, line  # no repeated prefix
    for text in texts:
        assert text in line, (text, line)
    assert "weights_only" not in line
    after = _snapshot(tmp_path)
    changed = sorted(k for k, v in before.items() if after.get(k) != v)
    assert not changed, f"pre-existing files changed or removed: {changed}"
    assert not env.marker.exists() and not (tmp_path / "EXECUTED_BY_PICKLE").exists()


def test_the_table_is_large_enough():
    assert len(ROWS) >= 40 and len({r[0] for r in ROWS}) == len(ROWS)


# --- security --------------------------------------------------------------------------------------------
def test_a_checkpoint_never_chooses_code_to_import(smoke_run, tmp_path, monkeypatch, capsys):
    """task_source naming a folder is ignored (the registered task is used); a task naming one is refused;
    only the user's own --task imports a folder."""
    env = Env(tmp_path)
    shutil.copytree(smoke_run, env.run)
    evil = _evil_folder(env)
    monkeypatch.chdir(tmp_path)
    import yaml

    _edit_config(
        env, lambda t: yaml.safe_dump({**yaml.safe_load(t), "task_source": str(evil)}, sort_keys=False)
    )
    assert main(["eval", str(env.run), "--out", str(tmp_path / "ev"), "--quiet"]) == 0
    assert not env.marker.exists()
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(env.run), "--task", str(evil), "--quiet"])
    assert (
        exc.value.code == 2 and env.marker.exists()
    )  # the user's explicit choice is imported (and lacks TASK)
    assert "defines no TASK" in capsys.readouterr().err


def test_a_pickled_payload_in_trainer_pt_is_not_run(smoke_run, tmp_path, monkeypatch):
    from equiperceiver.train.checkpoint import CheckpointError, load_trainer_state

    env = Env(tmp_path)
    shutil.copytree(smoke_run, env.run)
    monkeypatch.chdir(tmp_path)
    _malicious_trainer(env)
    with pytest.raises(CheckpointError, match="not a valid checkpoint") as exc:
        load_trainer_state(env.ckpt)
    assert "weights_only" not in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "EXECUTED_BY_PICKLE").exists()
    # negative control: the payload is a real pickle __reduce__ gadget, run by a plain (unsafe) unpickling
    torch.load(env.ckpt / "trainer.pt", weights_only=False)
    assert (tmp_path / "EXECUTED_BY_PICKLE").read_text() == "unpickled"


# --- silent wrong results ----------------------------------------------------------------------------------
def test_sixteen_bit_photos_are_scaled_not_clipped(tmp_path):
    from equiperceiver.files import read_rgb

    grey = np.random.default_rng(0).integers(0, 65536, (24, 32)).astype(np.uint16)
    Image.fromarray(grey).save(tmp_path / "g.png")
    rgb = read_rgb(tmp_path / "g.png")
    assert rgb.shape == (24, 32, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[..., 0], np.round(grey / 257.0).astype(np.uint8))
    assert (rgb == 255).mean() < 0.01


def test_ctrl_c_saves_evaluates_and_exits_130(tmp_path, monkeypatch, capsys):
    import json
    import sys

    import equiperceiver.tasks.registry as registry

    spec = registry.load_task(TASK)
    module = sys.modules[spec.build.__module__]
    original = module.StereoDepthTask.training_loss

    def interrupted(task_self, model, batch, *, step):
        if step == 2:
            raise KeyboardInterrupt
        return original(task_self, model, batch, step=step)

    monkeypatch.setattr(module.StereoDepthTask, "training_loss", interrupted)
    assert (
        main(["run", TASK, "--preset", "smoke", "--out", str(tmp_path / "run"), "--quiet", "train.steps=4"])
        == 130
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["steps"] == 2 and metrics["dataset"]
    assert "interrupted" in capsys.readouterr().err

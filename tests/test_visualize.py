"""``equiperceiver visualize``: the latents' spheres turn with the world (DeFiNe's do not), the predicted
canonical frame and cloud move with the scene (DeFiNe's cloud does not), and both commands write pictures
that open."""

import copy
import json

import numpy as np
import pytest
import torch

from equiperceiver.cli import CommandError, main
from equiperceiver.geometry.se3 import random_se3
from equiperceiver.train.trained import load_trained
from equiperceiver.visualize.frame import coincidence, frames_at_each_camera
from equiperceiver.visualize.inputs import load_sample
from equiperceiver.visualize.latents import encode_pair, relation_error, sphere_points, type_channels

# one generated scene at the model size (the shipped stereo models render 384x512), not the evaluation set
ONE_SCENE = ["task.data.eval_scenes=1", "task.data.height=192", "task.data.width=256"]


@pytest.fixture(scope="module")
def shipped():
    """The shipped EPIO and DeFiNe stereo models and one input pair, in float64."""
    epio = load_trained("pretrained:stereo-epio", overrides=ONE_SCENE)
    define = load_trained("pretrained:stereo-define-ccj", overrides=ONE_SCENE)
    views = load_sample(epio)["views"].to(torch.float64)
    return copy.deepcopy(epio.model).double(), copy.deepcopy(define.model).double(), views


def test_latent_spheres_turn_with_the_world(shipped, float64):
    epio, define, views = shipped
    g = random_se3(dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    points = sphere_points(10)
    pair = encode_pair(epio, views, g)
    channels = [c for l, cs in type_channels(pair.irreps).items() if l > 0 for c in cs]
    assert relation_error(pair, channels, points) < 1e-10
    assert (pair.moved - pair.latents).abs().max() > 1e-2 * pair.latents.abs().max()  # they did move
    # negative control: DeFiNe's latents, read as the same irreps, do not rotate
    assert relation_error(encode_pair(define, views, g), channels, points) > 1e-2


def test_canonical_frame_and_cloud_move_with_the_scene(shipped, float64):
    epio, define, views = shipped
    frames = frames_at_each_camera(epio, views)
    apart = coincidence(frames)
    assert apart["points"] < 1e-9 and apart["frame"] < 1e-10 and apart["centre"] < 1e-12, apart
    # in each reference's own coordinates the frame is different: it moved with the scene
    assert (frames[0].frame - frames[1].frame).abs().max() > 1e-2
    moved = frames[1].new_from_old[:3, :3] @ frames[0].in_original_frame().frame
    assert (frames[1].frame - moved).abs().max() < 1e-10
    baseline = coincidence(frames_at_each_camera(define, views))
    assert baseline["frame"] is None and baseline["points"] > 1e-2, baseline


def _open_png(path):
    import matplotlib.image

    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[2] in (3, 4) and min(image.shape[:2]) > 200, image.shape
    assert path.stat().st_size < 400_000
    ink = (image[..., :3] < 0.9).any(axis=-1).mean()
    assert ink > 0.05, f"{path}: almost blank ({ink:.3f} of the pixels drawn)"
    return image


def test_visualize_commands_write_pictures(tmp_path, capsys):
    import open3d as o3d
    import trimesh

    out = tmp_path / "latents"
    args = ["pretrained:stereo-epio", "--out", str(out), "--quiet", *ONE_SCENE]
    assert main(["visualize", "latents", *args]) == 0
    _open_png(out / "latents.png")
    assert json.loads((out / "latents.json").read_text())["relation_error"] < 1e-4  # float32 rounding
    with pytest.raises(CommandError, match="--overwrite"):  # refused before anything loads
        main(["visualize", "latents", *args])
    capsys.readouterr()
    assert main(["visualize", "latents", *args, "--overwrite", "--json", "--types", "1"]) == 0
    printed = json.loads(capsys.readouterr().out)  # one JSON object, nothing else
    assert printed["types"] == [1] and str(out / "latents.png") in printed["written"]

    out = tmp_path / "frame"
    assert (
        main(["visualize", "frame", "pretrained:stereo-epio", "--out", str(out), "--quiet", *ONE_SCENE]) == 0
    )
    _open_png(out / "frame.png")
    saved = json.loads((out / "frame.json").read_text())
    assert saved["apart_in_original_frame"]["frame"] < 1e-4
    for camera in (0, 1):
        cloud = o3d.io.read_point_cloud(str(out / f"frame_camera{camera}.ply"))
        assert len(cloud.points) > 10_000 and cloud.has_colors()
        scene = trimesh.load(out / f"frame_camera{camera}.glb")
        assert {"points", "canonical_frame", "reference_frame"} <= set(scene.geometry)
        frame = np.asarray(saved["references"][camera]["frame"])
        assert np.allclose(frame.T @ frame, np.eye(3), atol=1e-5)


@pytest.mark.parametrize(
    "args, named",
    [
        (["latents", "pretrained:stereo-epio", "--channels", "99", *ONE_SCENE], "--channels"),
        (["latents", "pretrained:stereo-epio", "--types", "3", *ONE_SCENE], "--types"),
        (["latents", "pretrained:stereo-epio", "--channels", "a"], "--channels"),
        (["latents", "pretrained:stereo-epio", "--latent", "999", *ONE_SCENE], "--latent"),
        (["frame", "pretrained:stereo-epio", "--index", "5", *ONE_SCENE], "--index"),
        (["frame", "pretrained:pointcloud-field-epio"], "RUN_OR_PRETRAINED"),
    ],
)
def test_bad_arguments_get_one_line_errors_naming_them(args, named, tmp_path, capsys):
    with pytest.raises(CommandError) as err:
        main(["visualize", *args, "--out", str(tmp_path / "out"), "--quiet"])
    assert err.value.code == 2
    message = capsys.readouterr().err.strip()
    assert named in message and len(message.splitlines()) == 1, message

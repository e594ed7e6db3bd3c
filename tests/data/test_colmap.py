"""COLMAP reader: the real Maupertuis model (sub-pixel reprojection), text/binary, undistortion, bad
models."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from data_helpers import KAPTURE_MODEL, write_colmap_text_model
from PIL import Image

from equiperceiver.data import (
    DataError,
    SkippedFramesWarning,
    load_colmap,
    read_colmap_model,
)

needs_kapture = pytest.mark.skipif(
    not (KAPTURE_MODEL / "sparse" / "0").is_dir(),
    reason=f"real COLMAP model not found beside the repository at {KAPTURE_MODEL}",
)


@needs_kapture
def test_real_model_loads_with_sub_pixel_reprojection_error():
    scene = load_colmap(KAPTURE_MODEL / "sparse" / "0", KAPTURE_MODEL / "images")
    views = scene.views
    assert views.names == ["00.jpg", "01.jpg", "02.jpg", "03.jpg"]  # by name, not by COLMAP image id
    assert views.images.shape == (4, 3, 1079, 1919)
    assert scene.camera_models == ["SIMPLE_PINHOLE"] * 4
    torch.testing.assert_close(
        views.intrinsics[0].double(),
        torch.tensor([[1847.53, 0, 959.5], [0, 1847.53, 539.5], [0, 0, 1]], dtype=torch.float64),
    )
    assert scene.points_xyz.shape == (1039, 3)
    assert sum(len(index) for index, _ in scene.observations) == 3355
    assert scene.visibility().any(dim=0).all(), "every point is seen by some view"
    errors = scene.reprojection_errors()
    medians = [float(np.median(e)) for e in errors]
    assert all(m < 0.35 for m in medians), medians  # PROVENANCE.md: 0.232-0.286 px per image
    everything = np.concatenate(errors)
    assert np.median(everything) == pytest.approx(0.250, abs=0.01)
    assert np.percentile(everything, 95) < 1.0
    # points lie in front of the cameras that see them
    centres = views.world_from_cam[:, :3, 3].double().numpy()
    np.testing.assert_allclose(centres[0], [-3.45, 2.28, 0.31], atol=0.01)
    assert scene.skipped == []


@needs_kapture
def test_real_model_binary_copy_and_resized_images_agree(tmp_path):
    import pycolmap

    pycolmap.Reconstruction(KAPTURE_MODEL / "sparse" / "0").write_binary(tmp_path)
    assert (tmp_path / "cameras.bin").exists()
    text = read_colmap_model(KAPTURE_MODEL / "sparse" / "0")
    binary = read_colmap_model(tmp_path)
    assert [im.name for im in binary.images] == [im.name for im in text.images]
    np.testing.assert_allclose(binary.points_xyz, text.points_xyz)
    for a, b in zip(binary.images, text.images):
        np.testing.assert_allclose(a.cam_from_world, b.cam_from_world, atol=1e-9)
        np.testing.assert_array_equal(a.point_index, b.point_index)
    small = load_colmap(tmp_path, KAPTURE_MODEL / "images", max_image_side=480)
    assert small.views.image_size == (270, 480)
    assert np.median(np.concatenate(small.reprojection_errors())) < 0.25 * 480 / 1919 * 1.3


def test_pinhole_model_round_trip_from_a_hand_written_text_model(tmp_path):
    _, poses, k = write_colmap_text_model(tmp_path / "sparse", tmp_path / "images", model="PINHOLE")
    scene = load_colmap(tmp_path / "sparse", tmp_path / "images")
    assert scene.views.num_views == 3
    np.testing.assert_allclose(scene.views.intrinsics[0].double().numpy(), k, atol=1e-5)
    for v in range(3):
        np.testing.assert_allclose(scene.views.cam_from_world[v].double().numpy(), poses[v], atol=1e-6)
    assert max(e.max() for e in scene.reprojection_errors()) < 1e-3


def test_distorted_model_is_undistorted_or_refused(tmp_path):
    write_colmap_text_model(
        tmp_path / "sparse", tmp_path / "images", model="SIMPLE_RADIAL", width=80, height=60
    )
    scene = load_colmap(tmp_path / "sparse", tmp_path / "images")
    assert scene.camera_models == ["SIMPLE_RADIAL"] * 3
    k = scene.views.intrinsics[0]
    assert k[0, 1] == 0 and k[0, 0] > 0
    # observations moved into the undistorted image reproject through the pinhole K
    assert max(e.max() for e in scene.reprojection_errors()) < 0.02
    # pycolmap picks the undistorted image size; the principal point stays at its centre
    h, w = scene.views.image_size
    assert abs(float(k[0, 2]) - w / 2) < 2 and abs(float(k[1, 2]) - h / 2) < 2
    with pytest.raises(
        DataError,
        match=r"cameras\.txt: camera 1 of im00\.png uses the distorted model SIMPLE_RADIAL: refused",
    ):
        load_colmap(tmp_path / "sparse", tmp_path / "images", distortion="refuse")


def test_what_pycolmap_cannot_undistort_is_refused_in_one_line(tmp_path):
    write_colmap_text_model(tmp_path / "sparse", tmp_path / "images", model="PINHOLE")
    (tmp_path / "sparse" / "cameras.txt").write_text("1 EQUIRECTANGULAR 64 48 32 24\n")
    with pytest.raises(
        DataError,
        match=r"cameras\.txt: camera 1 uses the camera model EQUIRECTANGULAR, which "
        r"pycolmap cannot undistort to PINHOLE \(.*\) \(used by im00\.png\)$",
    ) as err:
        load_colmap(tmp_path / "sparse", tmp_path / "images")
    assert "\n" not in str(err.value)


def test_empty_missing_and_unregistered_models(tmp_path):
    with pytest.raises(DataError, match="COLMAP model folder not found"):
        read_colmap_model(tmp_path / "nope")
    (tmp_path / "notamodel").mkdir()
    with pytest.raises(DataError, match="no COLMAP model here"):
        read_colmap_model(tmp_path / "notamodel")
    empty = tmp_path / "empty"
    empty.mkdir()
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (empty / name).write_text("# nothing\n")
    with pytest.raises(DataError, match=r"images\.txt: the COLMAP model is empty"):
        read_colmap_model(empty)
    # cameras but no registered image
    (empty / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    with pytest.raises(DataError, match=r"empty: no registered images \(1 cameras, 0 points\)"):
        read_colmap_model(empty)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "cameras.txt").write_text("1 PINHOLE 64\n")
    (broken / "images.txt").write_text("")
    (broken / "points3D.txt").write_text("")
    with pytest.raises(DataError, match="unreadable COLMAP model"):
        read_colmap_model(broken)


def test_images_the_model_does_not_register_are_reported(tmp_path):
    write_colmap_text_model(tmp_path / "sparse", tmp_path / "images")
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "images" / "extra.png")
    with pytest.warns(SkippedFramesWarning, match="skipped 1 of 4"):
        scene = load_colmap(tmp_path / "sparse", tmp_path / "images")
    assert [s.name for s in scene.skipped] == ["extra.png"]
    assert "not registered" in scene.skipped[0].reason


@pytest.mark.parametrize("focal", ["0", "-50"])
def test_non_positive_focal_length(tmp_path, focal):
    write_colmap_text_model(tmp_path / "sparse", tmp_path / "images")
    (tmp_path / "sparse" / "cameras.txt").write_text(f"1 PINHOLE 64 48 {focal} 50 32 24\n")
    with pytest.raises(
        DataError, match=r"cameras\.txt: camera 1 \(PINHOLE\) has a non-positive focal length"
    ):
        read_colmap_model(tmp_path / "sparse")


def test_non_finite_pose(tmp_path):
    import pycolmap

    # Text parsers reject "nan", so write a binary model holding a NaN translation.
    write_colmap_text_model(tmp_path / "text", tmp_path / "images")
    rec = pycolmap.Reconstruction(tmp_path / "text")
    frame = rec.frames[rec.find_image_with_name("im01.png").frame_id]
    frame.rig_from_world = pycolmap.Rigid3d(frame.rig_from_world.rotation, np.array([np.nan, 0.0, 0.0]))
    (tmp_path / "bin").mkdir()
    rec.write_binary(tmp_path / "bin")
    with pytest.raises(DataError, match=r"frames\.bin: pose of im01\.png is not finite"):
        read_colmap_model(tmp_path / "bin")
    with pytest.warns(SkippedFramesWarning):
        model = read_colmap_model(tmp_path / "bin", on_bad_frame="skip")
    assert [im.name for im in model.images] == ["im00.png", "im02.png"]
    assert model.skipped[0].name == "im01.png"


def test_missing_or_wrong_size_image_files(tmp_path):
    write_colmap_text_model(tmp_path / "sparse", tmp_path / "images")
    (tmp_path / "images" / "im02.png").unlink()
    with pytest.raises(DataError, match=r"im02\.png: image not found"):
        load_colmap(tmp_path / "sparse", tmp_path / "images")
    Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(tmp_path / "images" / "im02.png")
    with pytest.raises(
        DataError, match=r"im02\.png: image is 32x24 \(WxH\) but its camera 1 in cameras\.txt is 64x48"
    ):
        load_colmap(tmp_path / "sparse", tmp_path / "images")
    with pytest.warns(SkippedFramesWarning, match="skipped 1 of 3"):
        scene = load_colmap(tmp_path / "sparse", tmp_path / "images", on_bad_frame="skip")
    assert scene.views.names == ["im00.png", "im01.png"] and len(scene.observations) == 2
    shutil.rmtree(tmp_path / "images")
    with pytest.raises(DataError, match="image folder not found"):
        load_colmap(tmp_path / "sparse", tmp_path / "images")

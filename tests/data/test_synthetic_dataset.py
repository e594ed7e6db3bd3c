"""Synthetic datasets: on the fly and on disk (written by `equiperceiver synth`), identical, batchable; bad
folders."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from PIL import Image
from torch.utils.data import DataLoader

from equiperceiver.cli import main
from equiperceiver.data import (
    DataError,
    SkippedFramesWarning,
    SynthConfig,
    SyntheticDataset,
    SyntheticFolderDataset,
    collate_views,
    write_synthetic_dataset,
)

CONFIG = SynthConfig(height=36, width=48, num_extra_views=1)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    code = main(
        [
            "synth",
            "--out",
            str(out),
            "--scenes",
            "2",
            "--views-per-scene",
            "6",
            "--size",
            "36x48",
            "--seed",
            "5",
            "--extra-views",
            "1",
            "--no-progress",
        ]
    )
    assert code == 0
    return out


def test_on_the_fly_samples_are_views_with_depth_normals_and_deterministic():
    dataset = SyntheticDataset(config=CONFIG, num_scenes=2, sets_per_scene=2, seed=5)
    assert len(dataset) == 4
    views = dataset[3]
    assert views.images.shape == (3, 3, 36, 48) and views.images.dtype == torch.float32
    assert views.depth.shape == (3, 36, 48) and views.mask.all() and (views.depth > 0).all()
    assert views.normals.shape == (3, 3, 36, 48)
    torch.testing.assert_close(views.normals.norm(dim=1), torch.ones(3, 36, 48))
    assert views.names == ["scene0001_set001_view0", "scene0001_set001_view1", "scene0001_set001_view2"]
    again = SyntheticDataset(config=CONFIG, num_scenes=2, sets_per_scene=2, seed=5)[
        3
    ]  # fresh object, same item
    torch.testing.assert_close(views.images, again.images, rtol=0, atol=0)
    torch.testing.assert_close(views.cam_from_world, again.cam_from_world, rtol=0, atol=0)
    other = SyntheticDataset(config=CONFIG, num_scenes=2, sets_per_scene=2, seed=6)[3]
    assert not torch.allclose(views.cam_from_world, other.cam_from_world)
    with pytest.raises(IndexError):
        dataset[4]
    # picklable for DataLoader workers (the Open3D cache is rebuilt per worker)
    clone = pickle.loads(pickle.dumps(dataset))
    torch.testing.assert_close(clone[3].depth, views.depth)


def test_dataloader_batches_with_collate_views():
    dataset = SyntheticDataset(config=CONFIG, num_scenes=1, sets_per_scene=3, seed=1)
    batch = next(iter(DataLoader(dataset, batch_size=2, collate_fn=collate_views)))
    assert batch.images.shape == (2, 3, 3, 36, 48)
    assert batch.cam_from_world.shape == (2, 3, 4, 4) and batch.normals.shape == (2, 3, 3, 36, 48)
    assert len(batch.names) == 2 and len(batch.names[0]) == 3


def test_folder_layout_written_by_the_synth_command(folder):
    meta = json.loads((folder / "dataset.json").read_text())
    assert meta["format"] == "equiperceiver-synthetic" and meta["scenes"] == ["scene_0000", "scene_0001"]
    scene = folder / "scene_0000"
    for sub, count in (("images", 6), ("depth", 6), ("normals", 6)):
        assert len(list((scene / sub).glob("*.png"))) == count
    with Image.open(scene / "depth" / "0000.png") as depth:
        assert depth.mode.startswith("I;16") or depth.mode == "I"
    with Image.open(scene / "preview.png") as preview:
        assert preview.size == (2 * 48 + 4, 6 * (36 + 4) - 4)
    assert (scene / "mesh.ply").stat().st_size > 1000
    cameras = json.loads((scene / "cameras.json").read_text())
    assert [v["role"] for v in cameras["views"]] == ["reference", "source", "extra"] * 2
    assert cameras["sets"] == [[0, 1, 2], [3, 4, 5]]
    assert not list(folder.rglob("*.tmp")), "atomic writes leave no temporary files"


def test_folder_reads_back_what_the_generator_renders(folder):
    on_disk = SyntheticFolderDataset(folder)
    live = SyntheticDataset(config=CONFIG, num_scenes=2, sets_per_scene=2, seed=5)
    assert len(on_disk) == len(live) == 4
    for i in (0, 3):
        a, b = on_disk[i], live[i]
        assert a.names[0].startswith(f"scene_000{i // 2}/")
        assert (a.images - b.images).abs().max() <= 0.5 / 255 + 1e-6
        assert (a.depth - b.depth).abs().max() <= 0.5e-3 + 1e-6  # 16-bit millimetres
        torch.testing.assert_close(a.cam_from_world, b.cam_from_world, atol=1e-6, rtol=0)
        torch.testing.assert_close(a.intrinsics, b.intrinsics)
        assert (a.normals - b.normals).abs().max() < 0.01
        torch.testing.assert_close(a.mask, b.mask)
    batch = collate_views([on_disk[0], on_disk[1]])
    assert batch.depth.shape == (2, 3, 36, 48)


def test_float_depth_is_exact_and_existing_dataset_is_protected(tmp_path):
    config = SynthConfig(height=12, width=16)
    write_synthetic_dataset(
        tmp_path, num_scenes=1, views_per_scene=2, config=config, seed=2, depth_format="npy", progress=False
    )
    a = SyntheticFolderDataset(tmp_path)[0]
    b = SyntheticDataset(config=config, num_scenes=1, seed=2)[0]
    torch.testing.assert_close(a.depth, b.depth, rtol=0, atol=0)
    with pytest.raises(DataError, match="already holds a dataset"):
        write_synthetic_dataset(tmp_path, num_scenes=1, views_per_scene=2, config=config, progress=False)
    write_synthetic_dataset(
        tmp_path, num_scenes=1, views_per_scene=2, config=config, seed=3, overwrite=True, progress=False
    )
    with pytest.raises(ValueError, match="multiple of the camera-set size 2"):
        write_synthetic_dataset(
            tmp_path / "x", num_scenes=1, views_per_scene=3, config=config, progress=False
        )


def test_synth_command_rejects_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["synth", "--out", str(tmp_path), "--scenes", "1", "--views-per-scene", "2", "--size", "big"])
    assert "expected HxW" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="multiple of the camera-set size 3"):
        main(
            [
                "synth",
                "--out",
                str(tmp_path),
                "--scenes",
                "1",
                "--views-per-scene",
                "4",
                "--extra-views",
                "1",
                "--size",
                "12x16",
                "--no-progress",
            ]
        )


# --- bad folders --------------------------------------------------------------------------------
@pytest.fixture
def tiny(tmp_path):
    write_synthetic_dataset(
        tmp_path / "ds",
        num_scenes=1,
        views_per_scene=4,
        config=SynthConfig(height=12, width=16),
        seed=4,
        progress=False,
    )
    return tmp_path / "ds"


def _edit_view(root, index, **changes):
    path = root / "scene_0000" / "cameras.json"
    meta = json.loads(path.read_text())
    meta["views"][index].update(changes)
    path.write_text(json.dumps(meta))


def test_missing_dataset_json_or_folder(tmp_path):
    with pytest.raises(DataError, match="folder not found"):
        SyntheticFolderDataset(tmp_path / "nothing")
    with pytest.raises(DataError, match=r"dataset\.json: not found"):
        SyntheticFolderDataset(tmp_path)


def test_missing_image_raises_naming_it_or_is_skipped_and_reported(tiny):
    (tiny / "scene_0000" / "images" / "0003.png").unlink()
    with pytest.raises(DataError, match=r"0003\.png: image not found"):
        SyntheticFolderDataset(tiny)
    with pytest.warns(SkippedFramesWarning, match="skipped 2 of 4"):
        dataset = SyntheticFolderDataset(tiny, on_bad_frame="skip")
    assert len(dataset) == 1  # set 1 lost view 3, set 0 is intact
    assert {s.name for s in dataset.skipped} == {"0003", "set 1"}
    assert "image not found" in dataset.skipped[0].reason


def test_unreadable_image(tiny):
    (tiny / "scene_0000" / "images" / "0001.png").write_bytes(b"not a png at all")
    with pytest.raises(DataError, match=r"0001\.png: unreadable image"):
        SyntheticFolderDataset(tiny)


def test_image_depth_size_mismatch(tiny):
    Image.fromarray(np.zeros((10, 16), np.uint16)).save(tiny / "scene_0000" / "depth" / "0002.png")
    with pytest.raises(DataError, match=r"0002\.png: image/depth size mismatch: depth is 16x10"):
        SyntheticFolderDataset(tiny)


def test_non_finite_pose(tiny):
    pose = np.eye(4).tolist()
    pose[0][3] = float("nan")
    _edit_view(tiny, 1, cam_from_world=pose)
    with pytest.raises(DataError, match=r"cameras\.json view 1 \(0001\): cam_from_world is not finite"):
        SyntheticFolderDataset(tiny)


def test_pose_that_is_not_a_rotation(tiny):
    pose = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()  # a reflection
    _edit_view(tiny, 0, cam_from_world=pose)
    with pytest.raises(DataError, match="cam_from_world is not a rotation"):
        SyntheticFolderDataset(tiny)
    _edit_view(tiny, 0, cam_from_world=(2 * np.eye(4)).tolist())
    with pytest.raises(DataError, match=r"bottom row|not a rotation"):
        SyntheticFolderDataset(tiny)


@pytest.mark.parametrize("focal", [0.0, -20.0])
def test_non_positive_focal_length(tiny, focal):
    _edit_view(tiny, 2, intrinsics=[[focal, 0, 8], [0, 14, 6], [0, 0, 1]])
    with pytest.raises(DataError, match="focal length must be positive"):
        SyntheticFolderDataset(tiny)

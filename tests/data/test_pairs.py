"""Pair sampling by frame gap, by pose distance and from pair-list files; PairDataset in a DataLoader."""

from __future__ import annotations

import numpy as np
import pytest
from data_helpers import camera_centre, write_scannet_scene
from torch.utils.data import DataLoader

from equiperceiver.data import (
    DataError,
    PairDataset,
    ScenePair,
    SkippedFramesWarning,
    ViewsSource,
    collate_views,
    load_scannet,
    pairs_by_frame_gap,
    pairs_by_pose_distance,
    read_pair_list,
    resolve_pairs,
)
from equiperceiver.data.synthetic.camera_sampling import look_at


def _trajectory(n=12):
    """Cameras 10 cm apart along x, each turned 3 degrees more about the vertical."""
    poses = []
    for i in range(n):
        eye = np.array([0.1 * i, 0.0, 1.5])
        yaw = np.radians(3 * i)
        poses.append(look_at(eye, eye + [np.sin(yaw), np.cos(yaw), 0.0]))
    return np.stack(poses)


def test_pairs_by_frame_gap():
    assert pairs_by_frame_gap(7, gap=2) == [(0, 2), (1, 3), (2, 4), (3, 5), (4, 6)]
    assert pairs_by_frame_gap(10, gap=3, stride=4) == [(0, 3), (4, 7)]
    assert pairs_by_frame_gap(2, gap=5) == []
    with pytest.raises(ValueError):
        pairs_by_frame_gap(5, gap=0)


def test_pairs_by_pose_distance_respect_translation_and_rotation_ranges():
    poses = _trajectory()
    pairs = pairs_by_pose_distance(poses, translation_range=(0.25, 0.45), rotation_range_deg=(0, 10))
    assert pairs and all(
        3 <= j - i <= 3 for i, j in pairs
    )  # 0.3 m and 9 deg: only gap 3 (gap 4 turns 12 deg)
    for i, j in pairs:
        assert 0.25 <= np.linalg.norm(camera_centre(poses[i]) - camera_centre(poses[j])) <= 0.45
    wide = pairs_by_pose_distance(poses, translation_range=(0.25, 0.85), rotation_range_deg=(0, 30))
    assert {j - i for i, j in wide} == {3, 4, 5, 6, 7, 8}
    assert pairs_by_pose_distance(
        poses, translation_range=(0.25, 0.85), rotation_range_deg=(0, 30), max_frame_gap=4
    ) == [(i, j) for i, j in wide if j - i <= 4]
    capped = pairs_by_pose_distance(
        poses, translation_range=(0.0, 10.0), rotation_range_deg=(0, 180), max_pairs_per_frame=2
    )
    assert capped[:2] == [(0, 1), (0, 2)] and len(capped) == 2 * 10 + 1


def test_pair_list_file_format_and_errors(tmp_path):
    path = tmp_path / "pairs.txt"
    path.write_text("# scene first second\nscene0000_00 0 2\n\n  scene0000_00 1 3  # trailing comment\n0 3\n")
    entries = read_pair_list(path)
    assert [(e.scene, e.first, e.second, e.line) for e in entries] == [
        ("scene0000_00", "0", "2", 2),
        ("scene0000_00", "1", "3", 4),
        (None, "0", "3", 5),
    ]
    bad = tmp_path / "bad.txt"
    bad.write_text("a b\na b c d\n")
    with pytest.raises(DataError, match=r"bad\.txt: line 2: expected 'first second' or 'scene first second'"):
        read_pair_list(bad)
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(DataError, match="holds no pairs"):
        read_pair_list(empty)
    with pytest.raises(DataError, match="pair list not found"):
        read_pair_list(tmp_path / "missing.txt")


def test_pair_dataset_from_a_pair_list_over_a_scannet_scene(tmp_path, renderer, small_set):
    root = tmp_path / "scene0000_00"
    write_scannet_scene(root, renderer, small_set.cam_from_world)
    seq = load_scannet(root)
    path = tmp_path / "pairs.txt"
    path.write_text("scene0000_00 0 1\nscene0000_00 2 3\nscene0000_00 0 3\n")
    dataset = PairDataset.from_pair_list(path, {"scene0000_00": seq})
    assert len(dataset) == 3
    views = dataset[2]
    assert views.names == ["0", "3"] and views.images.shape == (2, 3, 48, 64)
    batch = next(iter(DataLoader(dataset, batch_size=3, collate_fn=collate_views)))
    assert batch.images.shape == (3, 2, 3, 48, 64) and batch.depth.shape == (3, 2, 48, 64)
    assert batch.names[1] == ["2", "3"]
    # a frame the pair list names but the scene lacks: an error, or a reported skip
    path.write_text("scene0000_00 0 1\nscene0000_00 0 9\nother 0 1\n")
    with pytest.raises(DataError, match=r"pairs\.txt: line 2: scene 'scene0000_00' has no frame '9'"):
        PairDataset.from_pair_list(path, {"scene0000_00": seq})
    with pytest.warns(SkippedFramesWarning, match="skipped 2 of 3 pairs"):
        dataset = PairDataset.from_pair_list(path, {"scene0000_00": seq}, on_bad_frame="skip")
    assert len(dataset) == 1 and [s.name for s in dataset.skipped] == ["line 2", "line 3"]
    assert "unknown scene 'other'" in dataset.skipped[1].reason
    # pose-distance pairs over the same recording
    pairs = pairs_by_pose_distance(
        seq.cam_from_world, translation_range=(0.0, 5.0), rotation_range_deg=(0, 180)
    )
    assert PairDataset.from_source(seq, pairs)[0].num_views == 2


def test_pairs_without_scene_column_need_one_source_and_views_source(tmp_path, small_set):
    import torch

    from equiperceiver.data import Views

    views = Views(
        images=torch.rand(4, 3, 6, 8),
        intrinsics=torch.eye(3).expand(4, 3, 3).clone(),
        cam_from_world=torch.from_numpy(small_set.cam_from_world).float(),
        names=["a", "b", "c", "d"],
    )
    source = ViewsSource(views)
    path = tmp_path / "p.txt"
    path.write_text("a c\nb d\n")
    pairs, skipped = resolve_pairs(read_pair_list(path), {"x": source}, path=path)
    assert pairs == [ScenePair(scene="x", first=0, second=2), ScenePair(scene="x", first=1, second=3)]
    assert skipped == []
    with pytest.raises(DataError, match="no scene column, but 2 recordings"):
        resolve_pairs(read_pair_list(path), {"x": source, "y": source}, path=path)
    assert PairDataset(sources={"x": source}, pairs=pairs)[1].names == ["b", "d"]
    with pytest.raises(ValueError, match="out of range"):
        PairDataset(sources={"x": source}, pairs=[ScenePair(scene="x", first=0, second=7)])

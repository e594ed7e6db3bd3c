"""collate_views and the Views extensions it relies on (normals, batched names)."""

from __future__ import annotations

import pytest
import torch

from equiperceiver.containers import Views
from equiperceiver.data import collate_views
from equiperceiver.geometry import random_se3


def _views(v=2, h=4, w=5, *, depth=True, names=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    normals = torch.nn.functional.normalize(torch.randn(v, 3, h, w, generator=g), dim=1)
    return Views(
        images=torch.rand(v, 3, h, w, generator=g),
        intrinsics=torch.tensor([[4.0, 0, 2.5], [0, 4.0, 2.0], [0, 0, 1]]).expand(v, 3, 3).clone(),
        cam_from_world=random_se3(v, generator=g),
        depth=torch.rand(v, h, w, generator=g) + 0.5 if depth else None,
        mask=torch.ones(v, h, w, dtype=torch.bool) if depth else None,
        normals=normals,
        names=[f"s{seed}v{i}" for i in range(v)] if names else None,
    )


def test_views_are_stacked_along_a_new_batch_dim():
    a, b = _views(seed=0), _views(seed=1)
    batch = collate_views([a, b])
    assert batch.images.shape == (2, 2, 3, 4, 5) and batch.normals.shape == (2, 2, 3, 4, 5)
    assert batch.depth.shape == (2, 2, 4, 5) and batch.mask.dtype == torch.bool
    assert batch.names == [["s0v0", "s0v1"], ["s1v0", "s1v1"]]
    torch.testing.assert_close(batch.cam_from_world[1], b.cam_from_world)
    picked = batch.select([1])
    assert picked.images.shape == (2, 1, 3, 4, 5) and picked.names == [["s0v1"], ["s1v1"]]
    assert picked.normals.shape == (2, 1, 3, 4, 5)


def test_dict_samples_collate_views_and_other_values():
    batch = collate_views(
        [{"views": _views(seed=s), "scene": s, "weight": torch.tensor(0.5)} for s in range(3)]
    )
    assert batch["views"].images.shape == (3, 2, 3, 4, 5)
    assert batch["scene"].tolist() == [0, 1, 2] and batch["weight"].shape == (3,)


def test_mismatched_samples_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="sample 1 lacks depth"):
        collate_views([_views(), _views(depth=False)])
    with pytest.raises(ValueError, match=r"sample 1 has images \(2, 3, 6, 5\)"):
        collate_views([_views(), _views(h=6)])
    with pytest.raises(ValueError, match="empty batch"):
        collate_views([])
    with pytest.raises(TypeError):
        collate_views([torch.zeros(2)])
    assert collate_views([_views(), _views(names=False)]).names is None


def test_views_validate_normals_and_batched_names():
    v = _views()
    with pytest.raises(ValueError, match="normals"):
        Views(
            images=v.images,
            intrinsics=v.intrinsics,
            cam_from_world=v.cam_from_world,
            normals=v.normals[:, :, :2],
        )
    with pytest.raises(ValueError, match="names"):
        Views(
            images=v.images[None],
            intrinsics=v.intrinsics[None],
            cam_from_world=v.cam_from_world[None],
            names=[["a"]],
        )
    # normals are camera-frame: a world change leaves them (and depth) unchanged
    moved = v.with_world_change(random_se3(generator=torch.Generator().manual_seed(3)))
    torch.testing.assert_close(moved.normals, v.normals)

"""Synthetic rooms: deterministic, every object kind, objects inside the room, textures with detail."""

from __future__ import annotations

import numpy as np
import pytest

from equiperceiver.data.synthetic.scene import (
    ROOM_SURFACES,
    SHAPES,
    RoomConfig,
    make_scene,
)
from equiperceiver.data.synthetic.texture import (
    PATTERNS,
    Texture,
    evaluate,
    random_texture,
)


def test_same_seed_same_scene_other_seed_other_scene():
    a, b, c = make_scene(seed=11), make_scene(seed=11), make_scene(seed=12)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.face_part, b.face_part)
    assert a.object_kinds == b.object_kinds
    points = np.random.default_rng(0).uniform(0, 3, size=(50, 3))
    ids = np.full(50, 6)
    np.testing.assert_array_equal(a.albedo(points, ids), b.albedo(points, ids))
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.allclose(a.mesh.vertices, c.mesh.vertices)


def test_every_shape_kind_is_built_and_placed_inside_the_room():
    seen = set()
    for seed in range(6):
        scene = make_scene(RoomConfig(num_objects_range=(10, 14)), seed=seed)
        seen.update(scene.object_kinds)
        assert [p.kind for p in scene.parts[:6]] == list(ROOM_SURFACES)
        assert len(scene.parts) == 6 + len(scene.object_kinds)
        objects = scene.face_part >= 6
        verts = scene.mesh.vertices[np.unique(scene.mesh.faces[objects])]
        assert (verts >= scene.room_min - 1e-9).all() and (verts <= scene.room_max + 1e-9).all()
        # the light hangs inside the room
        assert (scene.light_position > scene.room_min).all() and (scene.light_position < scene.room_max).all()
    assert seen == set(SHAPES)


def test_room_config_is_validated():
    with pytest.raises(ValueError, match="shapes"):
        RoomConfig(shapes=("teapot",))
    with pytest.raises(ValueError, match="num_objects_range"):
        RoomConfig(num_objects_range=(5, 2))


@pytest.mark.parametrize("pattern", PATTERNS)
def test_textures_have_colour_and_fine_detail(pattern):
    texture = random_texture(np.random.default_rng(1), pattern=pattern)
    # a 1 m line sampled every 5 mm: albedo varies at centimetre scale, stays in [0, 1]
    line = np.stack([np.linspace(0, 1, 200), np.full(200, 0.3), np.full(200, 0.7)], axis=1)
    albedo = evaluate(texture, line)
    assert albedo.shape == (200, 3) and albedo.min() >= 0 and albedo.max() <= 1
    assert albedo.std(axis=0).max() > 0.03
    assert np.abs(np.diff(albedo, axis=0)).mean() > 2e-3
    np.testing.assert_array_equal(albedo, evaluate(texture, line))


def test_unknown_pattern_is_refused():
    with pytest.raises(ValueError, match="pattern"):
        random_texture(np.random.default_rng(0), pattern="plaid")
    bad = Texture(
        pattern="plaid", palette=np.eye(3), frequency=1.0, detail_frequency=8.0, axis=np.eye(3)[0], seed=0
    )
    with pytest.raises(ValueError, match="plaid"):
        evaluate(bad, np.zeros((1, 3)))


def test_coloured_mesh_exports_to_ply_and_reloads(tmp_path, scene):
    import trimesh

    path = tmp_path / "mesh.ply"
    path.write_bytes(scene.coloured_mesh().export(file_type="ply"))
    mesh = trimesh.load(path, process=False)
    assert mesh.vertices.shape == scene.mesh.vertices.shape
    np.testing.assert_allclose(mesh.vertices, scene.mesh.vertices, atol=1e-5)
    assert mesh.visual.vertex_colors.shape == (len(mesh.vertices), 4)

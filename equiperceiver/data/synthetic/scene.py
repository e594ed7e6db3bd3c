"""Random indoor-like rooms: a closed box (floor, ceiling, 4 walls) holding textured trimesh objects, or
outdoor-like yards (a ground plane, building blocks with facades on the 4 sides, no ceiling, sky).

World frame: metres, z up, floor at z = 0, the room (or yard) spans
``[0, size_x] x [0, size_y] x [0, size_z]``; outdoors, ``size_z`` only bounds the cameras, the ground reaches
far beyond the yard and the "ceiling" part has no faces (rays into the sky miss: depth 0, mask False, the sky
gradient as colour).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import trimesh

from equiperceiver.data.synthetic.texture import Texture, TextureConfig, evaluate, random_texture

SHAPES = ("box", "sphere", "cylinder", "capsule", "cone", "convex_hull", "torus")
FURNITURE = ("table", "shelf", "pole", "panel")  # shelves and tables hold clutter; poles and panels are thin
ALL_SHAPES = SHAPES + FURNITURE
ROOM_SURFACES = ("floor", "ceiling", "wall_x0", "wall_x1", "wall_y0", "wall_y1")


@dataclass(frozen=True, kw_only=True)
class RoomConfig:
    """How random rooms are drawn (all lengths in metres).

    Fields:
        size_x_range, size_y_range, height_range: room extents.
        num_objects_range: inclusive range of the number of objects.
        object_size_range: an object's overall size (about its bounding-box diagonal / sqrt(3)).
        shapes: object kinds to draw from (subset of :data:`SHAPES`).
        floating_fraction: share of objects given a random 3D orientation and hung at a random
            height; the others stand on the floor with a random yaw.
        wall_margin: objects keep at least this far from the walls, leaving room for cameras.
        num_clutter_range: small objects (``clutter_size_range``) standing on tables, shelves, boxes or the
            floor.
        outdoor_fraction: share of outdoor-like scenes (ground, building blocks, sky; see the module doc).
        num_lights_range: lights per scene; the first casts shadows, the others are fill lights.
        light_colours: random light colour temperatures (warm to cool) instead of white.
        ambient_range: per-scene ambient share of light (None: ``ShadingConfig.ambient``).
        textures, wall_textures: how object and room-surface textures are drawn (None: as objects).
    """

    size_x_range: tuple[float, float] = (4.0, 7.0)
    size_y_range: tuple[float, float] = (3.5, 6.0)
    height_range: tuple[float, float] = (2.4, 3.2)
    num_objects_range: tuple[int, int] = (5, 12)
    object_size_range: tuple[float, float] = (0.35, 1.1)
    shapes: tuple[str, ...] = SHAPES
    floating_fraction: float = 0.25
    wall_margin: float = 0.6
    num_clutter_range: tuple[int, int] = (0, 0)
    clutter_size_range: tuple[float, float] = (0.06, 0.3)
    outdoor_fraction: float = 0.0
    num_lights_range: tuple[int, int] = (1, 1)
    light_colours: bool = False
    ambient_range: tuple[float, float] | None = None
    textures: TextureConfig = field(default_factory=TextureConfig)
    wall_textures: TextureConfig | None = None

    def __post_init__(self) -> None:
        unknown = set(self.shapes) - set(ALL_SHAPES)
        if unknown or not self.shapes:
            raise ValueError(
                f"RoomConfig.shapes: expected a non-empty subset of {ALL_SHAPES}, got {self.shapes}"
            )
        if not 0 <= self.num_objects_range[0] <= self.num_objects_range[1]:
            raise ValueError(
                f"RoomConfig.num_objects_range: expected 0 <= lo <= hi, got {self.num_objects_range}"
            )
        for name in ("num_clutter_range", "num_lights_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi or (name == "num_lights_range" and lo < 1):
                raise ValueError(
                    f"RoomConfig.{name}: expected 0 <= lo <= hi (at least 1 light), got {(lo, hi)}"
                )
        if not 0 <= self.outdoor_fraction <= 1 or not 0 <= self.floating_fraction <= 1:
            raise ValueError("RoomConfig: outdoor_fraction and floating_fraction must lie in [0, 1]")
        if self.ambient_range is not None and not 0 <= self.ambient_range[0] <= self.ambient_range[1] <= 1:
            raise ValueError(
                f"RoomConfig.ambient_range: expected 0 <= lo <= hi <= 1, got {self.ambient_range}"
            )
        for name in (
            "size_x_range",
            "size_y_range",
            "height_range",
            "object_size_range",
            "clutter_size_range",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"RoomConfig.{name}: expected 0 < lo <= hi, got {(lo, hi)}")
        if min(self.size_x_range[0], self.size_y_range[0]) <= 2 * self.wall_margin:
            raise ValueError("RoomConfig: the smallest room must be wider than twice wall_margin")


@dataclass(frozen=True, kw_only=True)
class SurfacePart:
    """One textured part of a scene: a room surface or an object."""

    kind: str  # a ROOM_SURFACES name or a SHAPES name
    texture: Texture


@dataclass(frozen=True, kw_only=True)
class Light:
    """A point light at ``position`` or, when ``directional``, a sun shining along ``-position`` (unit)."""

    position: np.ndarray
    colour: np.ndarray  # (3,) RGB weight; the lights' weights of a scene sum to 1 per channel on average
    directional: bool = False
    shadows: bool = True


@dataclass(kw_only=True)
class SyntheticScene:
    """A generated room.

    Fields:
        mesh: all triangles in the world frame; faces are grouped by part, in ``parts`` order.
        face_part: ``(F,)`` int, the part index of every face.
        parts: the room surfaces (first 6, in :data:`ROOM_SURFACES` order) then the objects.
        room_min, room_max: ``(3,)`` corners of the room box.
        light_position: ``(3,)`` a point light below the ceiling (the first light).
        seed: the seed that generated the scene.
        lights: all lights (empty: one white point light at ``light_position`` with shadows).
        ambient: per-scene ambient share of light (None: the renderer's ``ShadingConfig.ambient``).
        sky: ``(2, 3)`` horizon and zenith colours for rays that miss (None: black), outdoor scenes.
        outdoor: whether this is an outdoor-like scene (no ceiling).
    """

    mesh: trimesh.Trimesh
    face_part: np.ndarray
    parts: list[SurfacePart]
    room_min: np.ndarray
    room_max: np.ndarray
    light_position: np.ndarray
    seed: int
    object_kinds: list[str] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    ambient: float | None = None
    sky: np.ndarray | None = None
    outdoor: bool = False

    def albedo(
        self, points: np.ndarray, part_ids: np.ndarray, normals: np.ndarray | None = None
    ) -> np.ndarray:
        """Texture colour ``(N, 3)`` in [0, 1] of surface points ``(N, 3)`` lying on parts ``(N,)``
        (world normals ``(N, 3)`` lay out the in-plane patterns; see :mod:`texture`)."""
        out = np.zeros((points.shape[0], 3))
        for part in np.unique(part_ids):
            sel = part_ids == part
            out[sel] = evaluate(
                self.parts[int(part)].texture, points[sel], None if normals is None else normals[sel]
            )
        return out

    def coloured_mesh(self) -> trimesh.Trimesh:
        """The mesh with per-vertex albedo baked in, for viewing the GT (PLY export)."""
        mesh = self.mesh.copy()
        vertex_part = np.zeros(len(mesh.vertices), dtype=np.int64)
        vertex_part[mesh.faces.reshape(-1)] = np.repeat(self.face_part, 3)
        colours = self.albedo(mesh.vertices, vertex_part, np.asarray(mesh.vertex_normals))
        mesh.visual.vertex_colors = np.concatenate(
            [(colours * 255).round().astype(np.uint8), np.full((len(colours), 1), 255, np.uint8)], axis=1
        )
        return mesh


def make_scene(config: RoomConfig = RoomConfig(), *, seed: int) -> SyntheticScene:
    """Draw a room (or yard) and its objects; the same ``(config, seed)`` always gives the same scene."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CE7E]))
    size = np.array(
        [
            rng.uniform(*config.size_x_range),
            rng.uniform(*config.size_y_range),
            rng.uniform(*config.height_range),
        ]
    )
    outdoor = config.outdoor_fraction > 0 and rng.uniform() < config.outdoor_fraction
    wall_textures = config.wall_textures or config.textures
    if outdoor:
        meshes = _yard_surfaces(size, rng)
        facade = dataclasses.replace(wall_textures, patterns=("facade", "facade", "bricks", "plain", "tiles"))
        ground = dataclasses.replace(wall_textures, patterns=("pink", "tiles", "bricks", "fbm", "planks"))
        parts = [
            SurfacePart(
                kind=name, texture=random_texture(rng, config=(ground if name == "floor" else facade))
            )
            for name in ROOM_SURFACES
        ]
    else:
        meshes = list(_room_surfaces(size))
        parts = [
            SurfacePart(kind=name, texture=random_texture(rng, config=wall_textures))
            for name in ROOM_SURFACES
        ]
    part_of_mesh = list(range(len(meshes)))
    kinds: list[str] = []
    supports: list[
        tuple[np.ndarray, float, np.ndarray]
    ] = []  # (local top rectangle (2, 2), z, world_from_local)
    num_objects = int(rng.integers(config.num_objects_range[0], config.num_objects_range[1] + 1))
    for _ in range(num_objects):
        kind = config.shapes[rng.integers(len(config.shapes))]
        scale = rng.uniform(*config.object_size_range)
        mesh, tops = _make_object(kind, scale, rng)
        transform = _place(mesh, size, config, rng, upright=kind in FURNITURE)
        if abs(transform[2, 2] - 1.0) < 1e-9:  # standing: its tops are level
            supports.extend((top, z, transform) for top, z in tops)
        meshes.append(mesh)
        part_of_mesh.append(len(parts))
        parts.append(SurfacePart(kind=kind, texture=random_texture(rng, config=config.textures)))
        kinds.append(kind)
    num_clutter = int(rng.integers(config.num_clutter_range[0], config.num_clutter_range[1] + 1))
    for _ in range(num_clutter):
        kind = SHAPES[rng.integers(len(SHAPES))]
        mesh = _make_shape(kind, rng.uniform(*config.clutter_size_range), rng)
        _place_on_support(mesh, supports, size, config, rng)
        meshes.append(mesh)
        part_of_mesh.append(len(parts))
        parts.append(SurfacePart(kind=kind, texture=random_texture(rng, config=config.textures)))
        kinds.append(kind)
    face_part = np.concatenate([np.full(len(m.faces), i) for i, m in zip(part_of_mesh, meshes)])
    merged = trimesh.util.concatenate(meshes)
    light = np.array([rng.uniform(0.3, 0.7) * size[0], rng.uniform(0.3, 0.7) * size[1], size[2] - 0.25])
    lights, ambient, sky = [], None, None
    if (
        config.num_lights_range != (1, 1)
        or config.light_colours
        or outdoor
        or config.ambient_range is not None
    ):
        lights, ambient, sky = _lighting(config, size, light, outdoor, rng)
    return SyntheticScene(
        mesh=merged,
        face_part=face_part,
        parts=parts,
        room_min=np.zeros(3),
        room_max=size,
        light_position=light,
        seed=seed,
        object_kinds=kinds,
        lights=lights,
        ambient=ambient,
        sky=sky,
        outdoor=outdoor,
    )


def _light_colour(rng: np.random.Generator, enabled: bool) -> np.ndarray:
    """A colour temperature between warm (~2700 K) and cool (~6500 K) white, mean 1."""
    if not enabled:
        return np.ones(3)
    t = rng.uniform()
    colour = (1 - t) * np.array([1.0, 0.78, 0.55]) + t * np.array([0.85, 0.92, 1.0])
    return colour / colour.mean()


def _lighting(
    config: RoomConfig, size: np.ndarray, first: np.ndarray, outdoor: bool, rng: np.random.Generator
):
    """Lights (weights summing to 1 on average), ambient share and sky colours of a scene."""
    count = int(rng.integers(config.num_lights_range[0], config.num_lights_range[1] + 1))
    weights = rng.dirichlet(np.full(count, 2.0)) if count > 1 else np.ones(1)
    weights = np.sort(weights)[::-1]  # the key light (with shadows) is the brightest
    lights = []
    for i in range(count):
        colour = weights[i] * _light_colour(rng, config.light_colours)
        if outdoor and i == 0:  # the sun: azimuth anywhere, elevation 20-70 deg
            azimuth, elevation = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(20, 70))
            to_sun = np.array(
                [np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)]
            )
            lights.append(Light(position=to_sun, colour=colour, directional=True))
            continue
        position = (
            first
            if i == 0
            else np.array(
                [
                    rng.uniform(0.1, 0.9) * size[0],
                    rng.uniform(0.1, 0.9) * size[1],
                    rng.uniform(0.5, 0.92) * size[2],
                ]
            )
        )
        lights.append(Light(position=position, colour=colour, shadows=i == 0))
    ambient_range = config.ambient_range or ((0.3, 0.5) if outdoor else (0.2, 0.45))
    ambient = float(rng.uniform(*ambient_range))
    sky = None
    if outdoor:
        horizon = np.array([0.85, 0.88, 0.92]) * rng.uniform(0.9, 1.0)
        zenith = np.array([rng.uniform(0.25, 0.6), rng.uniform(0.45, 0.7), rng.uniform(0.75, 0.95)])
        sky = np.stack([horizon, zenith])
    return lights, ambient, sky


def _yard_surfaces(size: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """Ground (reaching 30 m beyond the yard), no ceiling, and one row of building blocks per yard side."""
    x, y, _ = size
    far = 30.0
    xs, ys = (
        (-far, -1.0, x + 1.0, x + far),
        (-far, -1.0, y + 1.0, y + far),
    )  # 3 x 3 tiles: the yard's is the middle
    tiles = [_slab((xs[i], ys[j], -0.01), (xs[i + 1], ys[j + 1], 0.0)) for i in range(3) for j in range(3)]
    ground = trimesh.util.concatenate(tiles)
    ground.update_faces(ground.face_normals[:, 2] > 0.5)  # keep the upward faces only
    meshes = [ground, trimesh.Trimesh()]
    for side in ("wall_x0", "wall_x1", "wall_y0", "wall_y1"):
        length = y if side.startswith("wall_x") else x
        blocks, at = [], -2.0
        while at < length + 2.0:
            width = rng.uniform(3.0, 9.0)
            if rng.uniform() < 0.8:  # else a gap: a view down a street
                depth, height = rng.uniform(4.0, 10.0), rng.uniform(3.5, 15.0)
                inset = rng.uniform(0.0, 1.5)
                block = trimesh.creation.box(
                    extents=(depth, width, height) if side.startswith("wall_x") else (width, depth, height)
                )
                centre_along = at + width / 2
                if side == "wall_x0":
                    centre = (-inset - depth / 2, centre_along, height / 2)
                elif side == "wall_x1":
                    centre = (x + inset + depth / 2, centre_along, height / 2)
                elif side == "wall_y0":
                    centre = (centre_along, -inset - depth / 2, height / 2)
                else:
                    centre = (centre_along, y + inset + depth / 2, height / 2)
                block.apply_translation(centre)
                blocks.append(block)
            at += width + rng.uniform(0.0, 1.0)
        meshes.append(trimesh.util.concatenate(blocks) if blocks else trimesh.Trimesh())
    return meshes


def _room_surfaces(size: np.ndarray):
    """Six quads (2 triangles each) with normals pointing into the room, in ROOM_SURFACES order."""
    x, y, z = size
    corners = {
        "floor": [(0, 0, 0), (0, y, 0), (x, y, 0), (x, 0, 0)],
        "ceiling": [(0, 0, z), (x, 0, z), (x, y, z), (0, y, z)],
        "wall_x0": [(0, 0, 0), (0, 0, z), (0, y, z), (0, y, 0)],
        "wall_x1": [(x, 0, 0), (x, y, 0), (x, y, z), (x, 0, z)],
        "wall_y0": [(0, 0, 0), (x, 0, 0), (x, 0, z), (0, 0, z)],
        "wall_y1": [(0, y, 0), (0, y, z), (x, y, z), (x, y, 0)],
    }
    inward = {
        "floor": (0, 0, 1),
        "ceiling": (0, 0, -1),
        "wall_x0": (1, 0, 0),
        "wall_x1": (-1, 0, 0),
        "wall_y0": (0, 1, 0),
        "wall_y1": (0, -1, 0),
    }
    for name in ROOM_SURFACES:
        quad = trimesh.Trimesh(
            vertices=np.array(corners[name], dtype=np.float64), faces=[[0, 1, 2], [0, 2, 3]], process=False
        )
        if np.dot(quad.face_normals[0], inward[name]) < 0:
            quad.invert()
        yield quad


def _make_shape(kind: str, scale: float, rng: np.random.Generator) -> trimesh.Trimesh:
    if kind == "box":
        return trimesh.creation.box(extents=scale * rng.uniform(0.4, 1.0, size=3))
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=0.5 * scale)
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=scale * rng.uniform(0.2, 0.45), height=scale, sections=40)
    if kind == "capsule":
        radius = scale * rng.uniform(0.15, 0.3)
        return trimesh.creation.capsule(height=max(scale - 2 * radius, 0.05), radius=radius, count=[24, 24])
    if kind == "cone":
        return trimesh.creation.cone(radius=scale * rng.uniform(0.25, 0.5), height=scale, sections=40)
    if kind == "convex_hull":
        points = rng.normal(size=(int(rng.integers(10, 25)), 3)) * scale * rng.uniform(0.2, 0.4, size=3)
        return trimesh.convex.convex_hull(points)
    if kind == "torus":
        major = 0.35 * scale
        return trimesh.creation.torus(
            major_radius=major,
            minor_radius=major * rng.uniform(0.2, 0.4),
            major_sections=48,
            minor_sections=24,
        )
    raise ValueError(f"unknown shape {kind!r}; expected one of {ALL_SHAPES}")


def _slab(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation(0.5 * (lo + hi))
    return box


def _make_object(kind: str, scale: float, rng: np.random.Generator):
    """A mesh centred near the origin and its flat tops ``[(rect (2, 2) lo/hi in x, y), z]`` where clutter can
    stand."""
    if kind == "table":
        w, d, h = scale * rng.uniform(0.8, 1.6), scale * rng.uniform(0.5, 1.0), rng.uniform(0.45, 1.0)
        t, leg = rng.uniform(0.02, 0.05), rng.uniform(0.025, 0.05)
        parts = [_slab((-w / 2, -d / 2, h - t), (w / 2, d / 2, h))]
        parts += [
            _slab(
                (sx * (w / 2 - leg) - leg, sy * (d / 2 - leg) - leg, 0),
                (sx * (w / 2 - leg) + leg, sy * (d / 2 - leg) + leg, h - t),
            )
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
        return trimesh.util.concatenate(parts), [(np.array([[-w / 2, -d / 2], [w / 2, d / 2]]), h)]
    if kind == "shelf":
        w, d, h = scale * rng.uniform(0.6, 1.4), rng.uniform(0.25, 0.45), rng.uniform(0.8, 2.0)
        t, boards = 0.02, int(rng.integers(3, 6))
        parts = [
            _slab((-w / 2, -d / 2, 0), (-w / 2 + t, d / 2, h)),
            _slab((w / 2 - t, -d / 2, 0), (w / 2, d / 2, h)),
            _slab((-w / 2, d / 2 - t, 0), (w / 2, d / 2, h)),
        ]
        tops = []
        for z in np.linspace(0.05, h - t, boards):
            parts.append(_slab((-w / 2 + t, -d / 2, z), (w / 2 - t, d / 2 - t, z + t)))
            tops.append((np.array([[-w / 2 + t, -d / 2], [w / 2 - t, d / 2 - t]]), z + t))
        return trimesh.util.concatenate(parts), tops
    if kind == "pole":
        return trimesh.creation.cylinder(
            radius=rng.uniform(0.01, 0.03), height=rng.uniform(0.6, 2.0), sections=12
        ), []
    if kind == "panel":
        return trimesh.creation.box(
            extents=(scale * rng.uniform(0.5, 1.2), rng.uniform(0.01, 0.03), scale * rng.uniform(0.6, 1.5))
        ), []
    mesh = _make_shape(kind, scale, rng)
    if kind == "box":
        lo, hi = mesh.bounds
        return mesh, [(np.array([lo[:2], hi[:2]]), hi[2])]
    return mesh, []


def _place_on_support(
    mesh: trimesh.Trimesh, supports, size: np.ndarray, config: RoomConfig, rng: np.random.Generator
) -> None:
    """Stand a small object (random yaw) on a random flat top of another object, or on the floor."""
    mesh.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1]))
    lo, hi = mesh.bounds
    half = 0.5 * (hi - lo)
    if supports and rng.uniform() < 0.8:
        rect, z, world_from_local = supports[rng.integers(len(supports))]
        margin = np.minimum(half[:2].max(), 0.5 * np.abs(rect[1] - rect[0]))
        low = np.minimum(rect[0], rect[1]) + margin
        high = np.maximum(
            np.maximum(rect[0], rect[1]) - margin, low
        )  # rounding can make a tight top inverted
        local = np.array([*rng.uniform(low, high), z, 1.0])
        base = (world_from_local @ local)[:3]
    else:
        margin = 0.3 + half[:2]
        base = np.array([*rng.uniform(margin, np.maximum(size[:2] - margin, margin)), 0.0])
    mesh.apply_translation(base + np.array([0.0, 0.0, half[2]]) - 0.5 * (lo + hi))


def _place(
    mesh: trimesh.Trimesh,
    size: np.ndarray,
    config: RoomConfig,
    rng: np.random.Generator,
    *,
    upright: bool = False,
) -> np.ndarray:
    """Rotate and translate ``mesh`` in place: standing on the floor (random yaw) or floating (random
    rotation).

    ``upright`` objects always stand. Returns the ``(4, 4)`` transform applied.
    """
    floating = rng.uniform() < config.floating_fraction and not upright
    if floating:
        q = rng.normal(size=4)
        rotation = trimesh.transformations.quaternion_matrix(q / np.linalg.norm(q))
    else:
        rotation = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
    mesh.apply_transform(rotation)
    lo, hi = mesh.bounds
    half = 0.5 * (hi - lo)
    margin = config.wall_margin
    xy_lo = margin + half[:2]
    xy_hi = np.maximum(size[:2] - margin - half[:2], xy_lo)
    centre_xy = rng.uniform(xy_lo, xy_hi)
    if floating:
        z_lo, z_hi = 0.4 + half[2], max(size[2] - 0.4 - half[2], 0.4 + half[2])
        centre_z = rng.uniform(z_lo, z_hi)
    else:
        centre_z = half[2]  # resting on the floor
    translation = np.array([*centre_xy, centre_z]) - 0.5 * (lo + hi)
    mesh.apply_translation(translation)
    return trimesh.transformations.translation_matrix(translation) @ rotation

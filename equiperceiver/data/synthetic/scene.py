"""Random indoor-like rooms: a closed box (floor, ceiling, 4 walls) holding textured trimesh objects.

World frame: metres, z up, floor at z = 0, the room spans ``[0, size_x] x [0, size_y] x [0, size_z]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from equiperceiver.data.synthetic.texture import Texture, evaluate, random_texture

SHAPES = ("box", "sphere", "cylinder", "capsule", "cone", "convex_hull", "torus")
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
    """

    size_x_range: tuple[float, float] = (4.0, 7.0)
    size_y_range: tuple[float, float] = (3.5, 6.0)
    height_range: tuple[float, float] = (2.4, 3.2)
    num_objects_range: tuple[int, int] = (5, 12)
    object_size_range: tuple[float, float] = (0.35, 1.1)
    shapes: tuple[str, ...] = SHAPES
    floating_fraction: float = 0.25
    wall_margin: float = 0.6

    def __post_init__(self) -> None:
        unknown = set(self.shapes) - set(SHAPES)
        if unknown or not self.shapes:
            raise ValueError(f"RoomConfig.shapes: expected a non-empty subset of {SHAPES}, got {self.shapes}")
        if not 0 <= self.num_objects_range[0] <= self.num_objects_range[1]:
            raise ValueError(f"RoomConfig.num_objects_range: expected 0 <= lo <= hi, got {self.num_objects_range}")
        for name in ("size_x_range", "size_y_range", "height_range", "object_size_range"):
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


@dataclass(kw_only=True)
class SyntheticScene:
    """A generated room.

    Fields:
        mesh: all triangles in the world frame; faces are grouped by part, in ``parts`` order.
        face_part: ``(F,)`` int, the part index of every face.
        parts: the room surfaces (first 6, in :data:`ROOM_SURFACES` order) then the objects.
        room_min, room_max: ``(3,)`` corners of the room box.
        light_position: ``(3,)`` a point light below the ceiling.
        seed: the seed that generated the scene.
    """

    mesh: trimesh.Trimesh
    face_part: np.ndarray
    parts: list[SurfacePart]
    room_min: np.ndarray
    room_max: np.ndarray
    light_position: np.ndarray
    seed: int
    object_kinds: list[str] = field(default_factory=list)

    def albedo(self, points: np.ndarray, part_ids: np.ndarray) -> np.ndarray:
        """Texture colour ``(N, 3)`` in [0, 1] of surface points ``(N, 3)`` lying on parts ``(N,)``."""
        out = np.zeros((points.shape[0], 3))
        for part in np.unique(part_ids):
            sel = part_ids == part
            out[sel] = evaluate(self.parts[int(part)].texture, points[sel])
        return out

    def coloured_mesh(self) -> trimesh.Trimesh:
        """The mesh with per-vertex albedo baked in, for viewing the GT (PLY export)."""
        mesh = self.mesh.copy()
        vertex_part = np.zeros(len(mesh.vertices), dtype=np.int64)
        vertex_part[mesh.faces.reshape(-1)] = np.repeat(self.face_part, 3)
        colours = self.albedo(mesh.vertices, vertex_part)
        mesh.visual.vertex_colors = np.concatenate(
            [(colours * 255).round().astype(np.uint8), np.full((len(colours), 1), 255, np.uint8)], axis=1
        )
        return mesh


def make_scene(config: RoomConfig = RoomConfig(), *, seed: int) -> SyntheticScene:
    """Draw a room and its objects; the same ``(config, seed)`` always gives the same scene."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CE7E]))
    size = np.array(
        [rng.uniform(*config.size_x_range), rng.uniform(*config.size_y_range), rng.uniform(*config.height_range)]
    )
    meshes = list(_room_surfaces(size))
    parts = [SurfacePart(kind=name, texture=random_texture(rng)) for name in ROOM_SURFACES]
    kinds: list[str] = []
    num_objects = int(rng.integers(config.num_objects_range[0], config.num_objects_range[1] + 1))
    for _ in range(num_objects):
        kind = config.shapes[rng.integers(len(config.shapes))]
        scale = rng.uniform(*config.object_size_range)
        mesh = _make_shape(kind, scale, rng)
        _place(mesh, size, config, rng)
        meshes.append(mesh)
        parts.append(SurfacePart(kind=kind, texture=random_texture(rng)))
        kinds.append(kind)
    face_part = np.concatenate([np.full(len(m.faces), i) for i, m in enumerate(meshes)])
    merged = trimesh.util.concatenate(meshes)
    light = np.array([rng.uniform(0.3, 0.7) * size[0], rng.uniform(0.3, 0.7) * size[1], size[2] - 0.25])
    return SyntheticScene(
        mesh=merged,
        face_part=face_part,
        parts=parts,
        room_min=np.zeros(3),
        room_max=size,
        light_position=light,
        seed=seed,
        object_kinds=kinds,
    )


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
    inward = {"floor": (0, 0, 1), "ceiling": (0, 0, -1), "wall_x0": (1, 0, 0), "wall_x1": (-1, 0, 0),
              "wall_y0": (0, 1, 0), "wall_y1": (0, -1, 0)}
    for name in ROOM_SURFACES:
        quad = trimesh.Trimesh(vertices=np.array(corners[name], dtype=np.float64), faces=[[0, 1, 2], [0, 2, 3]], process=False)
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
        return trimesh.creation.torus(major_radius=major, minor_radius=major * rng.uniform(0.2, 0.4),
                                      major_sections=48, minor_sections=24)
    raise ValueError(f"unknown shape {kind!r}; expected one of {SHAPES}")


def _place(mesh: trimesh.Trimesh, size: np.ndarray, config: RoomConfig, rng: np.random.Generator) -> None:
    """Rotate and translate ``mesh`` in place: standing on the floor (random yaw) or floating (random rotation)."""
    floating = rng.uniform() < config.floating_fraction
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
    mesh.apply_translation(np.array([*centre_xy, centre_z]) - 0.5 * (lo + hi))

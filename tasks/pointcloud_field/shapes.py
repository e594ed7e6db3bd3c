"""Generated shapes with ground truth: trimesh primitives, their surface point clouds, and occupancy
from Open3D's ``RaycastingScene`` (exact inside/outside of a watertight mesh)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from .config import PointcloudFieldConfig, ShapeData

KINDS = ("box", "ellipsoid", "cylinder", "capsule", "cone", "torus")


@dataclass
class Shape:
    """A watertight mesh in the world frame: ``vertices (N, 3)``, ``faces (M, 3)``; ``kind`` its primitive."""

    vertices: np.ndarray
    faces: np.ndarray
    kind: str


def make_shape(data: ShapeData, rng: np.random.Generator) -> Shape:
    """One random primitive, scaled to ``[min_size, max_size]``, rotated and offset at random."""
    kind = data.kinds[int(rng.integers(len(data.kinds)))]
    if kind not in KINDS:
        raise ValueError(f"data.kinds: unknown shape {kind!r}; known: {', '.join(KINDS)}")
    lo, hi = data.min_size, data.max_size
    size = lambda: float(rng.uniform(lo, hi))  # noqa: E731
    if kind == "box":
        mesh = trimesh.creation.box(extents=[size(), size(), size()])
    elif kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
        mesh.apply_scale([size(), size(), size()])
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size() / 2, height=size(), sections=32)
    elif kind == "capsule":
        radius = size() / 4
        mesh = trimesh.creation.capsule(height=max(size() - 2 * radius, 0.05), radius=radius, count=[16, 16])
    elif kind == "cone":
        mesh = trimesh.creation.cone(radius=size() / 2, height=size(), sections=32)
    else:
        major = size() / 2
        mesh = trimesh.creation.torus(major_radius=major * 0.7, minor_radius=major * rng.uniform(0.15, 0.3))
    rot = Rotation.random(random_state=rng).as_matrix()
    offset = rng.uniform(-data.max_offset, data.max_offset, 3)
    vertices = (np.asarray(mesh.vertices) - np.asarray(mesh.bounds).mean(axis=0)) @ rot.T + offset
    return Shape(vertices=vertices, faces=np.asarray(mesh.faces), kind=kind)


def surface_cloud(
    shape: Shape, count: int, rng: np.random.Generator, *, noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniformly on the surface (plus Gaussian ``noise``) and their outward unit normals."""
    mesh = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
    points, face = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(2**31)))
    normals = np.asarray(mesh.face_normals)[face]
    return np.asarray(points) + noise * rng.standard_normal((count, 3)), normals


def occupancy(shape: Shape, points: np.ndarray) -> np.ndarray:
    """1.0 inside, 0.0 outside, for ``points (N, 3)`` (Open3D ``RaycastingScene.compute_occupancy``)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(shape.vertices.astype(np.float32)), o3d.core.Tensor(shape.faces.astype(np.uint32))
    )
    return scene.compute_occupancy(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float32)


def query_box(points: np.ndarray, padding: float) -> tuple[np.ndarray, np.ndarray]:
    """The cloud's axis-aligned bounding box grown by ``padding`` x its size per side:
    ``lower, upper (3,)``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = padding * (hi - lo).max()
    return lo - pad, hi + pad


def make_sample(cfg: PointcloudFieldConfig, shape: Shape, rng: np.random.Generator, *, split: str) -> dict:
    """Everything one item holds (float32 numpy): the cloud, its query box, and training queries with
    occupancy (train) or uniform evaluation queries with occupancy and GT surface samples (eval)."""
    from equiperceiver.geometry.fields import grid_points
    from equiperceiver.metrics.surface import sample_surface

    points, normals = surface_cloud(shape, cfg.cloud_points, rng, noise=cfg.noise)
    lower, upper = query_box(points, cfg.padding)
    item = {"points": points, "normals": normals, "lower": lower, "upper": upper}
    if split == "train":
        half = cfg.query_pool // 2
        surface, _ = surface_cloud(shape, cfg.query_pool - half, rng)
        queries = np.concatenate(
            [
                rng.uniform(lower, upper, (half, 3)),
                surface + cfg.near_surface_std * rng.standard_normal(surface.shape),
            ]
        )
    else:
        queries = rng.uniform(lower, upper, (cfg.eval_queries, 3))
        item["surface"] = sample_surface(
            shape.vertices, shape.faces, cfg.surface_samples, seed=int(rng.integers(2**31))
        )
        r = cfg.grid
        grid = grid_points(torch.from_numpy(lower)[None], torch.from_numpy(upper)[None], r)[0].reshape(
            r, r, r, 3
        )[:, :, r // 2]
        item["slice_occupancy"] = occupancy(shape, grid.reshape(-1, 3).numpy()).reshape(r, r)  # for previews
    item["queries"], item["occupancy"] = queries, occupancy(shape, queries)
    return {k: np.asarray(v, np.float32) for k, v in item.items()}

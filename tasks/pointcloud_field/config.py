"""Typed config of the point-cloud field task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ShapeData:
    """Generated shapes: one trimesh primitive per sample (box, ellipsoid, cylinder, capsule, cone, torus)
    with random proportions, a random rotation and a random offset up to ``max_offset`` metres."""

    kinds: list[str] = field(
        default_factory=lambda: ["box", "ellipsoid", "cylinder", "capsule", "cone", "torus"]
    )
    min_size: float = 0.3  # metres: smallest / largest extent of a shape
    max_size: float = 1.0
    max_offset: float = 1.0
    train_shapes: int = 256
    eval_shapes: int = 24
    seed: int = 0
    eval_seed: int = 400_000


@dataclass
class PointcloudFieldConfig:
    data: ShapeData = field(default_factory=ShapeData)
    cloud_points: int = 512  # input points sampled on the surface
    normals: bool = True  # give the model the points' normals (the model's point tokens follow)
    noise: float = 0.005  # std (metres) of Gaussian noise on the input points
    query_pool: int = (
        8192  # training queries precomputed per shape (half uniform in the box, half near the surface)
    )
    train_queries: int = 1024  # drawn from the pool per sample and step
    near_surface_std: float = 0.05
    padding: float = 0.1  # the query box is the cloud's bounding box grown by this fraction per side
    eval_queries: int = 8192  # uniform points in the box for IoU
    grid: int = 32  # marching-cubes grid resolution (grid^3 queries per shape)
    surface_samples: int = 8192  # points per surface for the Chamfer distance
    threshold: float = 0.5  # occupancy probability of the surface

"""A synthetic capture to try and measure reconstruction on: N rendered views of one room around a
common target, written in the synthetic scene layout (``images/``, ``depth/`` 16-bit mm,
``cameras.json`` with the GT poses, ``mesh.ply``), plus what evaluation needs.

The cameras are drawn like the SfM test's: baselines 0.2-0.7 m, at least 60% overlap with view 0,
so COLMAP registers them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from equiperceiver.data.synthetic.camera_sampling import (
    CameraSamplingConfig,
    pinhole_intrinsics,
    sample_camera_set,
)
from equiperceiver.data.synthetic.generate import views_from_renderings
from equiperceiver.data.synthetic.render import Renderer
from equiperceiver.data.synthetic.scene import make_scene
from equiperceiver.data.synthetic.scene_folder import write_scene_folder
from equiperceiver.geometry.depth_maps import unproject_depth

CAPTURE_CAMERAS = CameraSamplingConfig(
    baseline_range=(0.2, 0.4),
    rotation_range_deg=(3, 20),
    min_overlap=0.6,
    extra_baseline_range=(0.2, 0.7),
    extra_min_overlap=0.6,
    min_visible_parts=3,
)


@dataclass(kw_only=True)
class SyntheticCapture:
    """``scene_dir`` holds ``images/NNNN.png`` etc.; ``cam_from_world`` maps image names to GT poses
    ``(4, 4)``; ``depth (V, H, W)`` GT z-depth (metres); ``intrinsics (3, 3)``; the GT mesh is
    ``vertices``/``triangles``."""

    scene_dir: Path
    image_dir: Path
    cam_from_world: dict[str, np.ndarray]
    intrinsics: np.ndarray
    depth: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray

    def surface_samples(self, *, stride: int = 2) -> np.ndarray:
        """``(M, 3)`` GT surface points seen by the cameras: every ``stride``-th pixel's GT depth lifted to
        3D."""
        out = []
        k = torch.from_numpy(np.diag([1 / stride, 1 / stride, 1.0]) @ self.intrinsics)
        for (name, pose), depth in zip(sorted(self.cam_from_world.items()), self.depth):
            d = torch.from_numpy(depth[stride // 2 :: stride, stride // 2 :: stride].astype(np.float64))
            out.append(unproject_depth(d, k, torch.from_numpy(pose), d > 0).numpy())
        return np.concatenate(out)


def write_synthetic_capture(
    out_dir: str | Path,
    *,
    num_views: int = 12,
    height: int = 240,
    width: int = 320,
    hfov_deg: float = 60.0,
    seed: int = 3,
) -> SyntheticCapture:
    """Render ``num_views`` views of ``make_scene(seed=seed)`` and write them to ``out_dir``."""
    renderer = Renderer(make_scene(seed=seed))
    k = pinhole_intrinsics(height=height, width=width, hfov_deg=hfov_deg)
    cameras = sample_camera_set(
        renderer,
        intrinsics=k,
        height=height,
        width=width,
        num_extra=num_views - 2,
        config=CAPTURE_CAMERAS,
        rng=np.random.default_rng(seed),
    )
    renderings = [
        renderer.render(intrinsics=k, cam_from_world=p, height=height, width=width)
        for p in cameras.cam_from_world
    ]
    views = views_from_renderings(renderings, cameras)
    out_dir = Path(out_dir)
    mesh_ply = renderer.scene.coloured_mesh().export(file_type="ply")
    write_scene_folder(
        out_dir,
        views=views,
        sets=[list(range(num_views))],
        roles=["extra"] * num_views,
        mesh_ply=mesh_ply,
        intrinsics=cameras.intrinsics,
        cam_from_world=cameras.cam_from_world,
    )
    names = [f"{i:04d}.png" for i in range(num_views)]
    mesh = renderer.scene.mesh
    return SyntheticCapture(
        scene_dir=out_dir,
        image_dir=out_dir / "images",
        cam_from_world=dict(zip(names, cameras.cam_from_world)),
        intrinsics=k,
        depth=np.stack([r.depth for r in renderings]),
        vertices=np.asarray(mesh.vertices),
        triangles=np.asarray(mesh.faces),
    )


def write_capture_colmap_model(
    capture: SyntheticCapture,
    model_dir: str | Path,
    *,
    units_per_metre: float = 1.0,
    points_per_view: int = 150,
    seed: int = 0,
) -> Path:
    """A COLMAP text model of ``capture`` with its GT cameras, the world scaled by ``units_per_metre``.

    Sparse points: per view ``points_per_view`` random pixel centres with GT depth, lifted to 3D; each is
    observed in its view and in every other view where it projects inside the image and the GT depth
    there agrees within 1% (not occluded). Camera ``PINHOLE`` with the capture's intrinsics.
    """
    from scipy.spatial.transform import Rotation

    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    names = sorted(capture.cam_from_world)
    poses = np.stack([capture.cam_from_world[n] for n in names])
    k = capture.intrinsics
    _, h, w = capture.depth.shape
    points = []
    for pose, depth in zip(poses, capture.depth):
        v, u = np.nonzero(depth > 0)
        pick = rng.choice(len(u), size=min(points_per_view, len(u)), replace=False)
        pix = np.stack([u[pick] + 0.5, v[pick] + 0.5, np.ones(len(pick))], axis=1)
        cam = (pix @ np.linalg.inv(k).T) * depth[v[pick], u[pick], None]
        world_from_cam = np.linalg.inv(pose)
        points.append(cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3])
    points = np.concatenate(points)
    tracks: list[list[str]] = [[] for _ in points]
    lines = []
    for j, (name, pose, depth) in enumerate(zip(names, poses, capture.depth)):
        cam = points @ pose[:3, :3].T + pose[:3, 3]
        z = cam[:, 2]
        uv = cam @ k.T
        xy = uv[:, :2] / np.where(z > 0, z, 1.0)[:, None]
        ui, vi = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
        seen = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        d = np.zeros(len(z))
        d[seen] = depth[vi[seen], ui[seen]]
        seen &= (d > 0) & (np.abs(d - z) < 0.01 * z)
        obs = []
        for i in np.flatnonzero(seen):
            tracks[i].append(f"{j + 1} {len(obs)}")
            obs.append(f"{xy[i, 0]:.9f} {xy[i, 1]:.9f} {i + 1}")
        x, y, zq, wq = Rotation.from_matrix(pose[:3, :3]).as_quat()
        t = pose[:3, 3] * units_per_metre
        numbers = " ".join(f"{q:.17g}" for q in (wq, x, y, zq, *t))
        lines.append(f"{j + 1} {numbers} 1 {name}\n{' '.join(obs)}\n")
    params = " ".join(f"{q:.17g}" for q in (k[0, 0], k[1, 1], k[0, 2], k[1, 2]))
    (model_dir / "cameras.txt").write_text(f"1 PINHOLE {w} {h} {params}\n")
    (model_dir / "images.txt").write_text("".join(lines))
    scaled = points * units_per_metre
    (model_dir / "points3D.txt").write_text(
        "".join(
            f"{i + 1} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g} 128 128 128 0.1 {' '.join(tr)}\n"
            for i, (p, tr) in enumerate(zip(scaled, tracks))
            if tr
        )
    )
    return model_dir

"""Point-cloud field: input an oriented point cloud (``PointCloud``, tokens ``Y^l(p - p̄)`` + normals);
queries 3D points (``PointQueries``: ``R^T (q - p̄)`` with Fourier features in EPIO); output the
occupancy of the underlying shape. Loss: binary cross-entropy on occupancy logits.

Metrics per shape (Occupancy Networks' protocol): IoU on uniform points of the query box, and, via
marching cubes of the predicted occupancy on a ``grid^3`` grid, the Chamfer-L1 distance to the GT
mesh (metres). Exports: the reconstructed mesh (PLY, written with Open3D) and a PNG preview.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import default_collate

from equiperceiver.containers import PointCloud, PointQueries
from equiperceiver.data.cache import CachedDataset
from equiperceiver.data.depth_preview import colorize_depth
from equiperceiver.files import write_png_atomic
from equiperceiver.geometry.fields import grid_points, marching_cubes
from equiperceiver.metrics.surface import chamfer_l1, occupancy_iou, sample_surface
from equiperceiver.tasks import Task, TaskSpec
from equiperceiver.tasks.toolkit.seeding import keyed_generator

from .config import PointcloudFieldConfig
from .shapes import make_sample, make_shape


class OccupancyHead(nn.Module):
    """``(B, Q, width) -> (B, Q, 1)`` occupancy logits."""

    def __init__(self, width: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(features)


class _ShapeDataset(torch.utils.data.Dataset):
    """Item ``i``: shape ``i`` drawn from ``rng([seed, i])``, with its cloud and GT (see ``make_sample``)."""

    def __init__(self, cfg: PointcloudFieldConfig, split: str):
        self.cfg, self.split = cfg, split
        d = cfg.data
        self.count, self.seed = (d.train_shapes, d.seed) if split == "train" else (d.eval_shapes, d.eval_seed)

    def __len__(self):
        return self.count

    def __getitem__(self, index):
        rng = np.random.default_rng([self.seed, index])
        shape = make_shape(self.cfg.data, rng)
        item = {
            k: torch.from_numpy(v) for k, v in make_sample(self.cfg, shape, rng, split=self.split).items()
        }
        item["index"] = index
        return item


class PointcloudFieldTask(Task):
    inputs = PointCloud
    queries = PointQueries
    invariant_outputs = ("logits",)

    def __init__(self, cfg: PointcloudFieldConfig):
        self.cfg = cfg
        self.point_normals = cfg.normals

    def build_dataset(self, split: str, source: str | None = None):
        if source is not None:
            raise ValueError(
                "pointcloud_field generates its shapes: --data is not supported (set task.data.* instead)"
            )
        return CachedDataset(_ShapeDataset(self.cfg, split), description=f"generate {split} shapes").fill()

    def collate(self, samples: list[dict]) -> dict:
        batch = default_collate(samples)
        batch["cloud"] = PointCloud(batch.pop("points"), batch.pop("normals") if self.cfg.normals else None)
        return batch

    def head_factory(self, width: int):
        return OccupancyHead(width)

    def training_loss(self, model, batch: dict, *, step: int):
        pool, occ = batch["queries"], batch["occupancy"]
        picks = torch.stack(
            [
                torch.randint(
                    0, pool.shape[1], (self.cfg.train_queries,), generator=keyed_generator(step, int(i))
                )
                for i in batch["index"]
            ]
        ).to(pool.device)
        queries = torch.gather(pool, 1, picks[..., None].expand(-1, -1, 3))
        target = torch.gather(occ, 1, picks)
        logits = model(batch["cloud"], PointQueries(queries)).prediction[..., 0]
        loss = nn.functional.binary_cross_entropy_with_logits(logits, target)
        accuracy = float(((logits > 0) == (target > 0.5)).float().mean())
        return loss, {"accuracy": accuracy}

    def predict(self, model, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict:
        """Logits at the uniform eval points and on the grid ``(B, Q + grid^3)``; ``grid`` marks where the
        grid starts."""
        cloud = batch["cloud"]
        grid = grid_points(batch["lower"], batch["upper"], self.cfg.grid)
        queries = PointQueries(torch.cat([batch["queries"], grid], dim=1))
        if new_from_old is not None:
            g = new_from_old.to(cloud.points)
            cloud, queries = cloud.with_world_change(g), queries.with_world_change(g)
        logits = model(cloud, queries).prediction[..., 0]
        return {"logits": logits, "grid_start": batch["queries"].shape[1]}

    def _mesh(self, grid_logits: torch.Tensor, lower, upper):
        r = self.cfg.grid
        prob = torch.sigmoid(grid_logits.double()).reshape(r, r, r).cpu().numpy()
        return marching_cubes(
            prob, level=self.cfg.threshold, lower=lower.cpu().numpy(), upper=upper.cpu().numpy()
        )

    def _shape_metrics(
        self, logits: torch.Tensor, occupancy: torch.Tensor, mesh, surface: np.ndarray
    ) -> dict:
        threshold = float(np.log(self.cfg.threshold / (1 - self.cfg.threshold)))
        inside = logits > threshold
        row = {
            "iou": occupancy_iou(inside, occupancy > 0.5),
            "accuracy": float((inside == (occupancy > 0.5)).float().mean()),
            "mesh_empty": float(mesh is None),
            "chamfer_l1": float("nan"),
        }
        if mesh is not None:
            row["chamfer_l1"] = chamfer_l1(sample_surface(*mesh, len(surface), seed=0), surface)
        return row

    def metrics(self, prediction: dict, batch: dict) -> list[dict]:
        q = prediction["grid_start"]
        rows = []
        for b in range(prediction["logits"].shape[0]):
            mesh = self._mesh(prediction["logits"][b, q:], batch["lower"][b], batch["upper"][b])
            rows.append(
                self._shape_metrics(
                    prediction["logits"][b, :q],
                    batch["occupancy"][b],
                    mesh,
                    batch["surface"][b].cpu().numpy(),
                )
            )
        return rows

    def train_statistics(self, dataset) -> dict:
        occ = torch.stack([dataset[i]["occupancy"] for i in range(len(dataset))])
        return {"inside_fraction": float(occ.mean())}

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict]:
        """A ball at the cloud's centroid with the points' RMS radius: a shape-agnostic guess."""
        cloud = batch["cloud"]
        centre = cloud.points.mean(dim=1, keepdim=True)
        radius = (cloud.points - centre).norm(dim=-1).square().mean(dim=1, keepdim=True).sqrt()  # (B, 1)
        grid = grid_points(batch["lower"], batch["upper"], self.cfg.grid)
        rows = []
        for b in range(cloud.points.shape[0]):
            ball = lambda x: (radius[b] - (x - centre[b]).norm(dim=-1)) * 100.0  # noqa: E731 - a sharp logit
            mesh = self._mesh(ball(grid[b]), batch["lower"][b], batch["upper"][b])
            rows.append(
                self._shape_metrics(
                    ball(batch["queries"][b]), batch["occupancy"][b], mesh, batch["surface"][b].cpu().numpy()
                )
            )
        return rows

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
        """Per shape: ``{prefix}_{b}.ply`` (the marching-cubes mesh, via Open3D; absent when empty) and a PNG
        of the input cloud, the GT occupancy and the predicted occupancy on the grid's middle slice."""
        import open3d as o3d

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        q, r = prediction["grid_start"], self.cfg.grid
        paths = []
        for b in range(prediction["logits"].shape[0]):
            lower, upper = batch["lower"][b], batch["upper"][b]
            mesh = self._mesh(prediction["logits"][b, q:], lower, upper)
            if mesh is not None:
                path = out_dir / f"{prefix}_{b}.ply"
                tri = o3d.geometry.TriangleMesh(
                    o3d.utility.Vector3dVector(mesh[0]), o3d.utility.Vector3iVector(mesh[1].astype(np.int32))
                )
                tri.compute_vertex_normals()
                tmp = path.with_name(path.name + ".tmp.ply")
                if not o3d.io.write_triangle_mesh(str(tmp), tri):
                    raise OSError(f"Open3D could not write {tmp}")
                tmp.replace(path)
                paths.append(path)
            paths.append(
                self._preview(
                    prediction["logits"][b, q:].reshape(r, r, r), batch, b, out_dir / f"{prefix}_{b}.png"
                )
            )
        return paths

    def _preview(self, grid_logits: torch.Tensor, batch: dict, b: int, path: Path, *, scale: int = 4) -> Path:
        """Three panels (``scale`` x upscaled): input point density over (x, y) | GT occupancy | predicted
        probability, both on the grid's middle z slice."""
        r = self.cfg.grid
        lower, upper = batch["lower"][b].cpu().numpy(), batch["upper"][b].cpu().numpy()
        pts = batch["cloud"].points[b].cpu().numpy()
        density = np.zeros((r, r))
        ij = np.clip(((pts[:, :2] - lower[:2]) / (upper[:2] - lower[:2]) * r).astype(int), 0, r - 1)
        np.add.at(density, (ij[:, 0], ij[:, 1]), 1.0)
        ones = np.ones((r, r), bool)
        panels = [
            colorize_depth(
                np.log1p(density),
                valid=density > 0,
                vmin=0.0,
                vmax=float(np.log1p(density).max()),
                cmap="viridis",
            ),
            colorize_depth(
                batch["slice_occupancy"][b].cpu().numpy(), valid=ones, vmin=0.0, vmax=1.0, cmap="gray"
            ),
            colorize_depth(
                torch.sigmoid(grid_logits[:, :, r // 2].double()).cpu().numpy(),
                valid=ones,
                vmin=0.0,
                vmax=1.0,
                cmap="gray",
            ),
        ]
        return write_png_atomic(
            path, np.concatenate([np.kron(p, np.ones((scale, scale, 1), np.uint8)) for p in panels], axis=1)
        )


TASK = TaskSpec(
    name="pointcloud_field",
    description="Point-cloud field: oriented point cloud of a shape -> occupancy at 3D points (IoU, Chamfer "
    "via marching cubes, mesh export)",
    config_class=PointcloudFieldConfig,
    build=PointcloudFieldTask,
)

"""Pose: inputs ``num_inputs`` posed images; the query is one more image whose pose is unknown (its
pooled backbone features only: no ray, no pose); output that camera's ``world_from_cam``.

The head predicts ``(R̃, t̃)`` in EPIO's canonical frame; ``world_from_cam = (R R̃, R t̃ + t̄)``, so the
output is SE(3)-equivariant: a world change ``g`` moves the predicted pose by exactly ``g``.
Loss: ``|R_pred - R_gt|_F^2 + translation_weight * |c_pred - c_gt|`` (+ ``correspondence_weight`` x the
correspondence loss of the query's cells, from its GT depth). Metrics: rotation error (deg)
and camera-centre error (m), mean and median; reference: the mean input camera.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from equiperceiver.containers import ImageQueries, Views
from equiperceiver.data.files import write_png_atomic
from equiperceiver.geometry.se3 import make_se3, mean_rotation
from equiperceiver.metrics import pose_errors, summarize_pose_errors
from equiperceiver.model import PoseHead, pose_from_output
from equiperceiver.tasks import Task, TaskSpec
from equiperceiver.tasks.toolkit.camera_jitter import camera_jitter
from equiperceiver.tasks.toolkit.camera_sets import InputsAndTarget, camera_sets
from equiperceiver.tasks.toolkit.correspondence_loss import correspondence_loss
from equiperceiver.tasks.toolkit.seeding import keyed_generator

from .config import PoseConfig


def mean_camera(world_from_cam: torch.Tensor) -> torch.Tensor:
    """The average of cameras ``(B, V, 4, 4)``: mean centre, rotation = the mean rotation matrix projected
    onto SO(3) (chordal L2 mean). ``(B, 4, 4)``; moves with the world frame like any pose."""
    return make_se3(mean_rotation(world_from_cam[..., :3, :3]), world_from_cam[..., :3, 3].mean(dim=1))


class PoseTask(Task):
    queries = ImageQueries  # the unposed image's pooled backbone features: no ray, no pose
    equivariant_outputs = ("world_from_cam",)

    def __init__(self, cfg: PoseConfig):
        self.cfg = cfg

    def build_dataset(self, split: str, source: str | None = None):
        base = camera_sets(self.cfg.data, split, source)
        # depth only supervises the correspondences in training
        depth = split == "train" and self.cfg.correspondence_weight > 0
        return InputsAndTarget(base, self.cfg.num_inputs, depth=depth)

    def head_factory(self, width: int):
        return PoseHead(width)

    def _forward(self, model, views: Views, query: Views) -> torch.Tensor:
        """Predicted ``world_from_cam (B, 4, 4)`` of the query image, in the frame of ``views``."""
        return self._pose(model(views, ImageQueries(query.images)))

    @staticmethod
    def _pose(out) -> torch.Tensor:
        return pose_from_output(out.prediction, out.frame, out.centre)[:, 0]

    def _swap_roles(self, batch: dict, step: int) -> tuple[Views, Views]:
        """``(inputs, query)`` where, with probability ``swap_roles`` per sample (keyed by step and index),
        the query is a random input view and the original query joins the inputs in its place."""
        views, query = batch["views"], batch["target"]
        n = views.num_views
        order = []
        for i in batch["index"]:
            gen = keyed_generator(step, int(i), 1)
            row = list(range(n + 1))
            if float(torch.rand((), generator=gen)) < self.cfg.swap_roles:
                k = int(torch.randint(n, (), generator=gen))
                row[k], row[n] = n, k
            order.append(row)
        order = torch.tensor(order)  # (B, n + 1): input views, then the query
        rows = torch.arange(order.shape[0])[:, None]

        def pick(field: str, cols: torch.Tensor) -> torch.Tensor:
            both = torch.cat([getattr(views, field), getattr(query, field)], dim=1)
            return both[rows, cols.to(both.device)]

        def part(cols: torch.Tensor) -> Views:
            depth = views.depth is not None and query.depth is not None
            return Views(
                images=pick("images", cols),
                intrinsics=pick("intrinsics", cols),
                cam_from_world=pick("cam_from_world", cols),
                depth=pick("depth", cols) if depth else None,
                mask=pick("mask", cols) if depth and views.mask is not None else None,
            )

        return part(order[:, :n]), part(order[:, n:])

    def training_loss(self, model, batch: dict, *, step: int):
        views, query = batch["views"], batch["target"]
        if self.cfg.swap_roles > 0:
            views, query = self._swap_roles(batch, step)
        gt = query.world_from_cam[:, 0]
        if self.cfg.jitter:
            gens = [keyed_generator(step, int(i)) for i in batch["index"]]
            g = camera_jitter(
                views,
                gens,
                rotation_deg=self.cfg.jitter_rotation_deg,
                translation=self.cfg.jitter_translation,
            )
            views, query, gt = views.with_world_change(g), query.with_world_change(g), g @ gt
        out = model(views, ImageQueries(query.images))
        pred = self._pose(out)
        rot = (pred[:, :3, :3] - gt[:, :3, :3]).square().sum((-1, -2)).mean()
        trans = (pred[:, :3, 3] - gt[:, :3, 3]).norm(dim=-1).mean()
        loss = rot + self.cfg.translation_weight * trans
        logs = {"loss_rotation": float(rot.detach()), "loss_translation": float(trans.detach())}
        if self.cfg.correspondence_weight > 0:
            if "correspondence_logits" not in out.extras:
                raise ValueError(
                    "task.correspondence_weight > 0 needs image correspondences: set "
                    "model.matching.correspondence_cells"
                )
            extra, extra_logs = correspondence_loss(out.extras, query, views, out.frame, out.centre)
            loss = loss + self.cfg.correspondence_weight * extra
            logs.update(extra_logs)
        return loss, logs

    def predict(self, model, batch: dict, *, new_from_old: torch.Tensor | None = None) -> dict:
        """Poses in the (possibly changed) world frame: predicted and GT query pose ``(B, 4, 4)``, input poses
        ``(B, V, 4, 4)``."""
        views, gt = batch["views"], batch["target"].world_from_cam[:, 0]
        if new_from_old is not None:
            g = new_from_old.to(gt)
            views, gt = views.with_world_change(g), g @ gt
        return {
            "world_from_cam": self._forward(model, views, batch["target"]),
            "gt_world_from_cam": gt,
            "inputs_world_from_cam": views.world_from_cam,
        }

    def apply_world_change(self, prediction: dict, g: torch.Tensor) -> dict:
        """Every pose moves with the world: ``world_from_cam -> g @ world_from_cam``."""
        out = dict(prediction)
        for key in ("world_from_cam", "gt_world_from_cam"):
            out[key] = g.to(prediction[key]) @ prediction[key]
        out["inputs_world_from_cam"] = (
            g.to(prediction["inputs_world_from_cam"]) @ prediction["inputs_world_from_cam"]
        )
        return out

    def metrics(self, prediction: dict, batch: dict) -> list[dict]:
        return pose_errors(prediction["world_from_cam"], prediction["gt_world_from_cam"])

    def aggregate_metrics(self, rows: list[dict]) -> dict:
        return summarize_pose_errors(rows)

    def reference_metrics(self, batch: dict, train_statistics: dict) -> list[dict]:
        """The mean input camera as the guess (the unposed image's camera sees the same scene part)."""
        return pose_errors(mean_camera(batch["views"].world_from_cam), batch["target"].world_from_cam[:, 0])

    def export(self, prediction: dict, batch: dict, out_dir: Path, *, prefix: str) -> list[Path]:
        """Per sample a PNG: the input images and the unposed image, above a 3D plot of the input cameras
        (blue), the GT pose of the unposed image (green) and the prediction (red)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        paths = []
        views, query = batch["views"], batch["target"]
        errors = self.metrics(prediction, batch)
        for b in range(prediction["world_from_cam"].shape[0]):
            n = views.num_views + 1
            fig = plt.figure(figsize=(2.2 * max(n, 3), 5.2), dpi=80)
            for i in range(n):
                ax = fig.add_subplot(2, n, i + 1)
                img = (
                    (views.images[b, i] if i < views.num_views else query.images[b, 0])
                    .permute(1, 2, 0)
                    .clamp(0, 1)
                    .cpu()
                    .numpy()
                )
                ax.imshow(img)
                ax.set_title(f"input {i}" if i < views.num_views else "unposed", fontsize=8)
                ax.axis("off")
            ax = fig.add_subplot(2, 1, 2, projection="3d")
            poses = [(p, "tab:blue") for p in prediction["inputs_world_from_cam"][b]]
            poses += [
                (prediction["gt_world_from_cam"][b], "tab:green"),
                (prediction["world_from_cam"][b], "tab:red"),
            ]
            for pose, colour in poses:
                c, z = pose[:3, 3].cpu().numpy(), pose[:3, 2].cpu().numpy()
                ax.scatter(*c, color=colour, s=20)
                ax.quiver(*c, *(0.3 * z), color=colour)
            e = errors[b]
            ax.set_title(
                f"rotation error {e['rotation_error_deg']:.1f} deg, centre error "
                f"{e['translation_error']:.2f} m",
                fontsize=8,
            )
            buf = io.BytesIO()
            fig.savefig(buf, format="png")
            plt.close(fig)
            buf.seek(0)
            from PIL import Image

            with Image.open(buf) as im:
                array = np.asarray(im.convert("RGB"))
            path = Path(out_dir) / f"{prefix}_{b}.png"
            write_png_atomic(path, array)
            paths.append(path)
        return paths


TASK = TaskSpec(
    name="pose",
    description="Pose of an unposed image from N posed views: world_from_cam, SE(3)-equivariant (moves "
    "exactly with the world frame)",
    config_class=PoseConfig,
    build=PoseTask,
)

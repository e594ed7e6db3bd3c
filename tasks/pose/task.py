"""Pose: inputs ``num_inputs`` posed images; the query is one more image whose pose is unknown (its
pooled backbone features only: no ray, no pose); output that camera's ``world_from_cam``.

The head predicts ``(R̃, t̃)`` in EPIO's canonical frame; ``world_from_cam = (R R̃, R t̃ + t̄)``, so the
output is SE(3)-equivariant: a world change ``g`` moves the predicted pose by exactly ``g``.
Loss: ``|R_pred - R_gt|_F^2 + translation_weight * |c_pred - c_gt|`` (+ ``correspondence_weight`` x the
correspondence loss of the query's cells, from its GT depth). At evaluation the head's pose is refined by
photometric alignment of the unposed image to the input views, lifted by a stereo model's depth
(``refine``). Metrics: rotation error (deg) and camera-centre error (m), mean and median (with refinement
also the head's, ``head_*``); reference: the mean input camera.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from equiperceiver.containers import ImageQueries, Views
from equiperceiver.files import write_png_atomic
from equiperceiver.geometry.photometric_alignment import AlignmentOptions, align_camera
from equiperceiver.geometry.se3 import make_se3, mean_rotation
from equiperceiver.metrics import pose_errors, summarize_pose_errors
from equiperceiver.model import PoseHead, pose_from_output
from equiperceiver.tasks import Batch, Task, TaskSpec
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
    summary_metrics = (
        "rotation_error_deg",
        "rotation_error_deg_median",
        "translation_error",
        "translation_error_median",
        "within_10deg_50cm",
        "head_rotation_error_deg_median",
        "head_translation_error_median",
    )

    def __init__(self, cfg: PoseConfig):
        self.cfg = cfg
        self._depth_models: dict = {}

    def build_dataset(self, split: str, source: str | None = None):
        base = camera_sets(self.cfg.data, split, source)
        # depth supervises the correspondences in training, and is the refinement's with refine.depth: inputs
        depth = (split == "train" and self.cfg.correspondence_weight > 0) or self.cfg.refine.depth == "inputs"
        return InputsAndTarget(base, self.cfg.num_inputs, depth=depth)

    def head_factory(self, width: int):
        return PoseHead(width)

    def _forward(self, model, views: Views, query: Views) -> torch.Tensor:
        """Predicted ``world_from_cam (B, 4, 4)`` of the query image, in the frame of ``views``."""
        return self._pose(model(views, ImageQueries(query.images)))

    @staticmethod
    def _pose(out) -> torch.Tensor:
        return pose_from_output(out.prediction, out.frame, out.centre)[:, 0]

    def _swap_roles(self, batch: Batch, step: int) -> tuple[Views, Views]:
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

    def training_loss(self, model, batch: Batch, *, step: int):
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

    def predict(self, model, batch: Batch, *, new_from_old: torch.Tensor | None = None) -> dict:
        """Poses in the (possibly changed) world frame: predicted and GT query pose ``(B, 4, 4)``, input poses
        ``(B, V, 4, 4)``; with refinement (``refine.depth`` not ``none``) ``world_from_cam`` is the refined
        pose and ``head_world_from_cam`` the head's."""
        views, query = batch["views"], batch["target"]
        gt = query.world_from_cam[:, 0]
        if new_from_old is not None:
            g = new_from_old.to(gt)
            views, gt = views.with_world_change(g), g @ gt
        head = self._forward(model, views, query)
        out = {"world_from_cam": head, "gt_world_from_cam": gt, "inputs_world_from_cam": views.world_from_cam}
        if self.cfg.refine.depth != "none":
            out["head_world_from_cam"] = head
            out["world_from_cam"] = self.refine(views, query, head)
        return out

    def refine(self, views: Views, query: Views, world_from_cam: torch.Tensor) -> torch.Tensor:
        """The unposed image's pose ``(B, 4, 4)`` photometrically aligned to the input ``views``, starting at
        ``world_from_cam``; the input views' depth comes from ``refine.depth``."""
        cfg = self.cfg.refine
        if cfg.depth == "inputs":
            if views.depth is None:
                raise ValueError(
                    "task.refine.depth: 'inputs' needs camera sets with depth maps; these have none (use "
                    "'model' for a stereo depth checkpoint)"
                )
            depth = views.depth if views.mask is None else torch.where(views.mask, views.depth, 0.0)
        else:
            depth = self._model_depth(views)
        options = AlignmentOptions(
            sigmas=tuple(cfg.sigmas), iterations=cfg.iterations, robust_scale=cfg.robust_scale
        )
        aligned = align_camera(
            world_from_cam,
            query.images[:, 0].to(world_from_cam),
            query.intrinsics[:, 0].to(world_from_cam),
            views.images.to(world_from_cam),
            views.intrinsics.to(world_from_cam),
            views.cam_from_world.to(world_from_cam),
            depth.to(world_from_cam),
            options,
        )
        return aligned.world_from_cam

    def _model_depth(self, views: Views) -> torch.Tensor:
        """Z-depth ``(B, V, H, W)`` of the input views from the ``refine.depth_checkpoint`` stereo model
        (loaded once per device and dtype): run on the views resized by ``refine.depth_scale`` at every
        ``refine.depth_stride``-th pixel, then resized to the views' own resolution."""
        import equiperceiver
        from equiperceiver.tasks.toolkit.depth_evaluation import predict_depth_maps

        cfg = self.cfg.refine
        key = (views.images.device, views.images.dtype)
        if key not in self._depth_models:
            depth_model = equiperceiver.load(cfg.depth_checkpoint, device="cpu").model
            self._depth_models[key] = depth_model.to(device=key[0], dtype=key[1]).eval()
        b, v, _, h, w = views.images.shape
        size = (
            max(cfg.depth_stride, round(h * cfg.depth_scale)),
            max(cfg.depth_stride, round(w * cfg.depth_scale)),
        )
        images = F.interpolate(
            views.images.flatten(0, 1), size=size, mode="bilinear", align_corners=False, antialias=True
        ).view(b, v, 3, *size)
        intrinsics = views.intrinsics.clone()
        intrinsics[..., 0, :] *= size[1] / w
        intrinsics[..., 1, :] *= size[0] / h
        resized = Views(images=images, intrinsics=intrinsics, cam_from_world=views.cam_from_world)
        with torch.no_grad():
            depth = predict_depth_maps(
                self._depth_models[key],
                resized,
                intrinsics,
                views.cam_from_world,
                *size,
                stride=cfg.depth_stride,
            )[0]
        return F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False)

    def apply_world_change(self, prediction: dict, g: torch.Tensor) -> dict:
        """Every pose moves with the world: ``world_from_cam -> g @ world_from_cam``."""
        out = dict(prediction)
        for key in ("world_from_cam", "head_world_from_cam", "gt_world_from_cam", "inputs_world_from_cam"):
            if key in prediction:
                out[key] = g.to(prediction[key]) @ prediction[key]
        return out

    def metrics(self, prediction: dict, batch: Batch) -> list[dict]:
        """Errors of the (refined) pose; with refinement also the head's (``head_*``)."""
        rows = pose_errors(prediction["world_from_cam"], prediction["gt_world_from_cam"])
        if "head_world_from_cam" in prediction:
            head = pose_errors(prediction["head_world_from_cam"], prediction["gt_world_from_cam"])
            for row, h in zip(rows, head):
                row.update({f"head_{k}": x for k, x in h.items()})
        return rows

    def aggregate_metrics(self, rows: list[dict]) -> dict:
        out = summarize_pose_errors(rows)
        if rows and "head_rotation_error_deg" in rows[0]:
            head = summarize_pose_errors(
                [{k[5:]: x for k, x in r.items() if k.startswith("head_")} for r in rows]
            )
            out.update({f"head_{k}": x for k, x in head.items()})
        return out

    def reference_metrics(self, batch: Batch, train_statistics: dict) -> list[dict]:
        """The mean input camera as the guess (the unposed image's camera sees the same scene part)."""
        return pose_errors(mean_camera(batch["views"].world_from_cam), batch["target"].world_from_cam[:, 0])

    def export(self, prediction: dict, batch: Batch, out_dir: Path, *, prefix: str) -> list[Path]:
        """Per sample a PNG: the input images and the unposed image, above a 3D plot of the input cameras
        (blue), the GT pose of the unposed image (green), the prediction (red) and, with refinement, the
        head's pose before it (orange)."""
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
            if "head_world_from_cam" in prediction:
                poses.append((prediction["head_world_from_cam"][b], "tab:orange"))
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
                f"{e['translation_error']:.2f} m"
                + (
                    f" (head: {e['head_rotation_error_deg']:.1f} deg, {e['head_translation_error']:.2f} m)"
                    if "head_rotation_error_deg" in e
                    else ""
                ),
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

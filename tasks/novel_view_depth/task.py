"""Novel-view depth: inputs ``num_inputs`` posed images; queries the rays of another camera (the last view
of each synthetic camera set, never an input); output its metric depth per pixel.

Loss: L1 on log z-depth over the query camera's rays, plus ``input_weight`` x the same over rays of
the input views (auxiliary). With ``train_num_inputs`` each training step uses the first ``n`` views of
the sets, ``n`` drawn from that list, so one model learns every input count. Metrics, reference and
previews are those of stereo depth, on the query camera only.
"""

from __future__ import annotations

import torch

from equiperceiver.model import DepthHead
from equiperceiver.tasks import Batch, TaskSpec
from equiperceiver.tasks.toolkit.camera_jitter import camera_jitter
from equiperceiver.tasks.toolkit.camera_sets import InputsAndTarget, camera_sets
from equiperceiver.tasks.toolkit.depth_task import (
    DepthEvaluation,
    DepthTask,
    sample_rays_per_view,
    stack_depth_rays,
    two_part_log_l1,
    valid_depth,
)
from equiperceiver.tasks.toolkit.seeding import keyed_generator

from .config import NovelViewDepthConfig


class NovelViewDepthTask(DepthTask):
    """Depth of the query camera (``batch["target"]``, never an input), scored there."""

    def __init__(self, cfg: NovelViewDepthConfig):
        super().__init__(
            DepthEvaluation(
                min_depth=cfg.min_depth, max_depth=cfg.max_depth, stride=cfg.eval_stride, target="target"
            )
        )
        self.cfg = cfg

    def build_dataset(self, split: str, source: str | None = None):
        base = camera_sets(self.cfg.data, split, source)
        counts = self.cfg.train_num_inputs if split == "train" else []
        return InputsAndTarget(base, max(counts, default=self.cfg.num_inputs))

    def step_num_inputs(self, step: int) -> int | None:
        """The input count of training step ``step``, drawn from ``train_num_inputs`` (None: not set)."""
        counts = self.cfg.train_num_inputs
        if not counts:
            return None
        pick = torch.randint(len(counts), (), generator=keyed_generator(step, len(counts)))
        return counts[int(pick)]

    def head_factory(self, width: int):
        return DepthHead(width, min_depth=self.cfg.min_depth, max_depth=self.cfg.max_depth)

    # --- training -------------------------------------------------------------------------------
    def training_loss(self, model, batch: Batch, *, step: int):
        cfg = self.cfg
        views, target = batch["views"], batch["target"]
        count = self.step_num_inputs(step)
        if count is not None and count < views.num_views:
            views = views.select(list(range(count)))
        gens = [keyed_generator(step, int(i)) for i in batch["index"]]
        kw = dict(min_depth=cfg.min_depth, max_depth=cfg.max_depth)
        target_valid = valid_depth(target.depth, target.mask, **kw)  # (B, 1, H, W)
        inputs_valid = valid_depth(views.depth, views.mask, **kw) if cfg.input_queries else None
        per_sample = []
        for b, gen in enumerate(gens):
            # the target's rays first (is_target below), then each input view's
            rays = sample_rays_per_view(target, b, target_valid[b], count=cfg.target_queries, generator=gen)
            if cfg.input_queries:
                rays += sample_rays_per_view(
                    views, b, inputs_valid[b], count=cfg.input_queries, generator=gen, weight=cfg.input_weight
                )
            per_sample.append(rays)
        queries, rays = stack_depth_rays(per_sample)
        if cfg.jitter:
            g = camera_jitter(
                views, gens, rotation_deg=cfg.jitter_rotation_deg, translation=cfg.jitter_translation
            )
            views, queries = views.with_world_change(g), queries.with_world_change(g)
        range_pred = model(views, queries).prediction[..., 0]
        is_target = torch.zeros_like(rays.weight, dtype=torch.bool)
        is_target[:, : cfg.target_queries] = True
        loss, loss_target, loss_inputs = two_part_log_l1(
            range_pred, rays, is_target, secondary_weight=cfg.input_weight, **kw
        )
        return loss, {
            "loss_target": float(loss_target.detach().mean()),
            "loss_inputs": float(loss_inputs.detach().mean()),
        }


TASK = TaskSpec(
    name="novel_view_depth",
    description="Novel-view depth: 2-4 posed images -> metric depth of every pixel of another camera (not "
    "an input)",
    config_class=NovelViewDepthConfig,
    build=NovelViewDepthTask,
)

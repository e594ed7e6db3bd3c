"""Typed config of the pose task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, check_num_inputs


@dataclass
class PoseData(CameraSetData):
    """Camera sets of ``2 + num_extra_views`` views: views ``0 .. num_inputs-1`` are the posed inputs;
    the LAST view is the image whose pose is predicted."""

    num_extra_views: int = 1
    train_scenes: int = 60
    train_sets_per_scene: int = 4
    eval_scenes: int = 8
    eval_seed: int = 300_000


@dataclass
class PoseRefineConfig:
    """Evaluation-time refinement of the head's pose by photometric alignment of the unposed image to the
    input views (``equiperceiver.geometry.photometric_alignment``); needs the unposed image's intrinsics.

    ``depth``: where the input views' depth comes from: ``"model"`` (a stereo depth checkpoint,
    ``depth_checkpoint``, run on the input views resized by ``depth_scale`` at every ``depth_stride``-th
    pixel, its depth resized back to the views), ``"inputs"`` (the camera sets' own depth maps, e.g. RGB-D
    data), or ``"none"`` (no refinement: the head's pose). ``sigmas``, ``iterations``, ``robust_scale``: see
    ``AlignmentOptions``."""

    depth: Literal["model", "inputs", "none"] = "model"
    depth_checkpoint: str = "pretrained:stereo-epio"
    depth_scale: float = 1.5
    depth_stride: int = 2
    sigmas: list[float] = field(default_factory=lambda: [4.0, 2.0, 1.0])
    iterations: int = 15
    robust_scale: float = 0.1

    def __post_init__(self) -> None:
        if self.depth_scale <= 0 or self.depth_stride < 1:
            raise ValueError(
                "refine.depth_scale and refine.depth_stride: expected > 0 and >= 1, got "
                f"{self.depth_scale!r} and {self.depth_stride!r}"
            )


@dataclass
class PoseConfig:
    data: PoseData = field(default_factory=PoseData)
    num_inputs: int = 2
    translation_weight: float = 1.0  # loss = |R_pred - R_gt|_F^2 + translation_weight * |c_pred - c_gt|
    # training only, with model.matching.correspondence_cells: + this weight x the correspondence loss (the
    # cells' softmax against where their GT points project in the input views, and the triangulated points'
    # error; toolkit.correspondence_loss); needs depth maps in the camera sets
    correspondence_weight: float = 0.0
    # training only: with this probability a sample's unposed image is one of its input views instead (the
    # other views are the inputs), so every camera set gives num_inputs + 1 pose problems
    swap_roles: float = 0.0
    # canonical camera jittering (DeFiNe's CCJ), for the non-equivariant baseline
    jitter: bool = False
    jitter_rotation_deg: float = 20.0
    jitter_translation: float = 0.5
    refine: PoseRefineConfig = field(default_factory=PoseRefineConfig)

    def __post_init__(self) -> None:
        check_num_inputs(self.num_inputs, self.data, target="unposed image")
        if self.correspondence_weight < 0:
            raise ValueError(f"correspondence_weight: expected >= 0, got {self.correspondence_weight!r}")
        if not 0.0 <= self.swap_roles <= 1.0:
            raise ValueError(f"swap_roles: expected a probability in [0, 1], got {self.swap_roles!r}")

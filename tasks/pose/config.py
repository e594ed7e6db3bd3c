"""Typed config of the pose task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field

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

    def __post_init__(self) -> None:
        check_num_inputs(self.num_inputs, self.data, target="unposed image")
        if self.correspondence_weight < 0:
            raise ValueError(f"correspondence_weight: expected >= 0, got {self.correspondence_weight!r}")
        if not 0.0 <= self.swap_roles <= 1.0:
            raise ValueError(f"swap_roles: expected a probability in [0, 1], got {self.swap_roles!r}")

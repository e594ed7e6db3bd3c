"""Typed config of the pose task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PoseData:
    """``source``: ``synthetic`` or a folder written by ``equiperceiver synth --extra-views E`` with
    ``E >= num_inputs - 1``. Views ``0 .. num_inputs-1`` of each camera set are the posed inputs;
    the LAST view is the image whose pose is predicted."""

    source: str = "synthetic"
    height: int = 64
    width: int = 80
    hfov_deg: float = 60.0
    num_extra_views: int = 1
    train_scenes: int = 60
    train_sets_per_scene: int = 4
    eval_scenes: int = 8
    eval_sets_per_scene: int = 2
    seed: int = 0
    eval_seed: int = 300_000


@dataclass
class PoseConfig:
    data: PoseData = field(default_factory=PoseData)
    num_inputs: int = 2
    translation_weight: float = 1.0  # loss = |R_pred - R_gt|_F^2 + translation_weight * |c_pred - c_gt|
    # canonical camera jittering (DeFiNe's CCJ), for the non-equivariant baseline
    jitter: bool = False
    jitter_rotation_deg: float = 20.0
    jitter_translation: float = 0.5

    def __post_init__(self) -> None:
        if not 1 <= self.num_inputs <= 1 + self.data.num_extra_views:
            raise ValueError(f"num_inputs: expected 1..{1 + self.data.num_extra_views} (the last view of each set is the "
                             f"unposed image; data.num_extra_views = {self.data.num_extra_views}), got {self.num_inputs}")

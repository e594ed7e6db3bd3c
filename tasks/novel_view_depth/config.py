"""Typed config of the novel-view depth task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field

from equiperceiver.tasks.toolkit.camera_sets import CameraSetData, check_num_inputs


@dataclass
class NovelViewData(CameraSetData):
    """Camera sets of ``2 + num_extra_views`` views: the first ``num_inputs`` are the inputs, the LAST
    is the query (novel) camera, so runs with 2, 3 and 4 inputs on the same data predict the same target."""

    num_extra_views: int = 3
    eval_seed: int = 200_000


@dataclass
class NovelViewDepthConfig:
    data: NovelViewData = field(default_factory=NovelViewData)
    num_inputs: int = 2  # input views (the paper: 2 to 4); evaluation and prediction use this many
    # training only: each step draws its input count from this list (the same for the whole batch), so one
    # model learns every count; empty: always num_inputs
    train_num_inputs: list[int] = field(default_factory=list)
    target_queries: int = 1024  # training rays of the query camera per sample
    input_queries: int = 256  # training rays of each input view per sample (auxiliary)
    input_weight: float = 0.2  # loss weight of the input-view rays
    eval_stride: int = 1
    min_depth: float = 0.1
    max_depth: float = 10.0
    # canonical camera jittering (DeFiNe's CCJ), for the non-equivariant baseline
    jitter: bool = False
    jitter_rotation_deg: float = 20.0
    jitter_translation: float = 0.5

    def __post_init__(self) -> None:
        check_num_inputs(self.num_inputs, self.data, target="query (novel) camera")
        for n in self.train_num_inputs:
            check_num_inputs(n, self.data, target="query (novel) camera", key="train_num_inputs")

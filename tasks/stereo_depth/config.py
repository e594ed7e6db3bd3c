"""Typed config of the stereo-depth task (the ``task:`` section of a run config)."""

from __future__ import annotations

from dataclasses import dataclass, field

from equiperceiver.data.augment import AugmentConfig
from equiperceiver.data.transforms import check_image_size
from equiperceiver.tasks.toolkit.camera_sets import CameraSetData


@dataclass
class StereoData(CameraSetData):
    """Views 0 and 1 of each camera set are the stereo pair. ``equiperceiver eval --data`` also accepts
    ``scannet:DIR`` and ``tum:DIR`` recordings (pairs chosen by pose distance) and ``colmap:MODEL_DIR``
    (a COLMAP model with GT or COLMAP dense depth; pairs by co-visibility)."""

    height: int = 96
    width: int = 128
    train_scenes: int = 150
    train_sets_per_scene: int = 6
    eval_scenes: int = 10
    photo_like: bool = True  # handheld-photo variety of cameras, scenes, textures and light


@dataclass
class StereoDepthConfig:
    data: StereoData = field(default_factory=StereoData)
    train_queries: int = 768  # real query rays per input view per training sample
    # multi-resolution training: each step's batch is resized to the rendered size times one of these
    # factors (drawn per step; sides rounded to multiples of 8), so the matching works at several scales
    train_scales: tuple[float, ...] = (1.0,)
    # training windows (height, width) cut from each step's (scaled) batch, e.g. of larger renders, so the
    # model learns the pixel statistics of higher-resolution photos at the cost of a small step (None: the
    # whole image); view 1's window follows view 0's content (tasks/stereo_depth/task.py, training_crop)
    train_crop: tuple[int, int] | None = None
    eval_stride: int = 1  # evaluate every pixel (1) or a strided grid
    external_max_pairs: int = 200  # pairs evaluated from a ScanNet/TUM recording (``eval --data``)
    min_depth: float = 0.1
    max_depth: float = 10.0
    # virtual camera augmentation (DeFiNe): query cameras near the inputs, GT by z-buffered reprojection
    virtual_views: int = 1
    virtual_queries: int = 512
    virtual_weight: float = 0.2
    virtual_rotation_deg: float = 5.0
    virtual_translation: float = 0.15
    # per-pixel confidence: a Laplacian scale of the log-depth error, trained on the detached error
    confidence: bool = True
    confidence_weight: float = 0.1
    # canonical camera jittering (DeFiNe's CCJ): random SE(3) perturbation of the world frame
    jitter: bool = False
    jitter_rotation_deg: float = 20.0
    jitter_translation: float = 0.5
    # photometric augmentation of the input images, training only (equiperceiver/data/augment.py)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self):
        scales = tuple(self.train_scales)
        if not scales or not all(isinstance(x, (int, float)) and 0 < x <= 1 for x in scales):
            raise ValueError(f"train_scales: expected one or more numbers in (0, 1], got {scales!r}")
        self.train_scales = tuple(float(x) for x in scales)
        if self.train_crop is not None:
            self.train_crop = check_image_size(tuple(self.train_crop), "train_crop")

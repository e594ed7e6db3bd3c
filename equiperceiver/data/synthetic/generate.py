"""From a seed to posed, rendered views: the config of a synthetic dataset and the sample generator.

Seeding: scene ``s`` of a dataset with seed ``S`` is ``make_scene(seed=scene_seed(S, s))``; camera
set ``k`` of that scene draws from ``numpy.random.default_rng([S, s, k])``. A sample therefore
depends only on ``(config, S, s, k)``, never on what was generated before it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.synthetic.camera_sampling import (
    CameraSamplingConfig,
    CameraSet,
    pinhole_intrinsics,
    sample_camera_set,
)
from equiperceiver.data.synthetic.render import Renderer, Rendering, ShadingConfig
from equiperceiver.data.synthetic.scene import ALL_SHAPES, RoomConfig, make_scene
from equiperceiver.data.synthetic.texture import ALL_PATTERNS, TextureConfig


@dataclass(frozen=True, kw_only=True)
class SynthConfig:
    """Everything that shapes a synthetic sample.

    Fields:
        height, width: image size in pixels.
        hfov_deg: horizontal field of view of the pinhole cameras (principal point at the centre); unused
            when ``cameras.hfov_range_deg`` draws a camera per set.
        num_extra_views: views per camera set beyond the stereo pair (set size = 2 + this).
        room, cameras, shading: see :class:`RoomConfig`, :class:`CameraSamplingConfig`,
        :class:`ShadingConfig`.
    """

    height: int = 240
    width: int = 320
    hfov_deg: float = 60.0
    num_extra_views: int = 0
    room: RoomConfig = field(default_factory=RoomConfig)
    cameras: CameraSamplingConfig = field(default_factory=CameraSamplingConfig)
    shading: ShadingConfig = field(default_factory=ShadingConfig)

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise ValueError(f"SynthConfig: image size must be positive, got {self.height}x{self.width}")
        if self.num_extra_views < 0:
            raise ValueError(f"SynthConfig.num_extra_views: expected >= 0, got {self.num_extra_views}")

    @property
    def set_size(self) -> int:
        return 2 + self.num_extra_views

    def intrinsics(self) -> np.ndarray:
        return pinhole_intrinsics(height=self.height, width=self.width, hfov_deg=self.hfov_deg)


# Variety of handheld indoor/outdoor photos (docs/data.md, "Photo-like variety"); the stereo task's default.
PHOTO_ROOM = RoomConfig(
    size_x_range=(2.5, 8.0),
    size_y_range=(2.5, 8.0),
    height_range=(2.3, 4.0),
    num_objects_range=(6, 14),
    object_size_range=(0.2, 1.0),
    shapes=ALL_SHAPES,
    floating_fraction=0.1,
    wall_margin=0.5,
    num_clutter_range=(4, 12),
    clutter_size_range=(0.05, 0.3),
    outdoor_fraction=0.2,
    num_lights_range=(1, 3),
    light_colours=True,
    textures=TextureConfig(patterns=ALL_PATTERNS, saturation_range=(0.05, 0.85), gradient_range=(0.0, 0.2)),
    wall_textures=TextureConfig(
        patterns=("plain", "plain", "gradient", "pink", "tiles", "bricks", "planks", "poster", "fbm"),
        saturation_range=(0.0, 0.45),
        gradient_range=(0.05, 0.3),
    ),
)
PHOTO_CAMERAS = CameraSamplingConfig(
    baseline_range=(0.1, 0.6),
    rotation_range_deg=(0.0, 30.0),
    min_overlap=0.5,
    target_distance_range=(1.5, 5.0),
    height_range=(0.6, 2.0),
    min_clearance=0.2,
    max_roll_deg=10.0,
    hfov_range_deg=(50.0, 90.0),
    sensor_aspects=(4 / 3, 3 / 2, 16 / 9),
    portrait_probability=0.15,
    principal_point_jitter=0.03,
    pitch_range_deg=(-40.0, 20.0),
    close_fraction=0.3,
    close_distance_range=(0.5, 1.5),
    exposure_jitter=0.3,
    vignetting_range=(0.0, 0.3),
)


def photo_synth_config(*, height: int, width: int, num_extra_views: int = 0) -> SynthConfig:
    """A :class:`SynthConfig` with the handheld-photo variety (:data:`PHOTO_ROOM`, :data:`PHOTO_CAMERAS`)."""
    return SynthConfig(
        height=height, width=width, num_extra_views=num_extra_views, room=PHOTO_ROOM, cameras=PHOTO_CAMERAS
    )


def scene_seed(seed: int, scene_index: int) -> int:
    return int(np.random.SeedSequence([seed, scene_index]).generate_state(1)[0])


class SceneCache:
    """The renderers of the last few scenes (building a scene and its Embree BVH costs ~10-100 ms)."""

    def __init__(self, config: SynthConfig, seed: int, *, capacity: int = 2):
        self.config, self.seed, self.capacity = config, seed, capacity
        self._renderers: OrderedDict[int, Renderer] = OrderedDict()

    def renderer(self, scene_index: int) -> Renderer:
        if scene_index in self._renderers:
            self._renderers.move_to_end(scene_index)
            return self._renderers[scene_index]
        scene = make_scene(self.config.room, seed=scene_seed(self.seed, scene_index))
        renderer = Renderer(scene, shading=self.config.shading)
        self._renderers[scene_index] = renderer
        while len(self._renderers) > self.capacity:
            self._renderers.popitem(last=False)
        return renderer


def sample_cameras(
    renderer: Renderer, config: SynthConfig, *, seed: int, scene_index: int, set_index: int
) -> CameraSet:
    rng = np.random.default_rng([seed, scene_index, set_index])
    return sample_camera_set(
        renderer,
        intrinsics=config.intrinsics(),
        height=config.height,
        width=config.width,
        num_extra=config.num_extra_views,
        config=config.cameras,
        rng=rng,
    )


def render_set(renderer: Renderer, cameras: CameraSet, *, height: int, width: int) -> list[Rendering]:
    exposure = cameras.exposure if cameras.exposure is not None else np.ones(len(cameras.cam_from_world))
    return [
        renderer.render(
            intrinsics=k,
            cam_from_world=pose,
            height=height,
            width=width,
            exposure=float(e),
            vignetting=cameras.vignetting,
        )
        for k, pose, e in zip(cameras.intrinsics, cameras.cam_from_world, exposure)
    ]


def views_from_renderings(
    renderings: list[Rendering], cameras: CameraSet, *, names: list[str] | None = None
) -> Views:
    """Stack renderings into float32 :class:`Views` (``V`` views) with depth, mask and camera-frame
    normals."""
    return Views(
        images=torch.from_numpy(np.stack([r.rgb for r in renderings])).permute(0, 3, 1, 2).contiguous(),
        intrinsics=torch.from_numpy(cameras.intrinsics).float(),
        cam_from_world=torch.from_numpy(cameras.cam_from_world).float(),
        depth=torch.from_numpy(np.stack([r.depth for r in renderings])),
        mask=torch.from_numpy(np.stack([r.mask for r in renderings])),
        normals=torch.from_numpy(np.stack([r.normals for r in renderings])).permute(0, 3, 1, 2).contiguous(),
        names=names,
    )


def generate_views(cache: SceneCache, *, scene_index: int, set_index: int) -> Views:
    """The views of camera set ``set_index`` of scene ``scene_index`` (view 0, 1: stereo pair; 2..: extra)."""
    return generate_sample(cache, scene_index=scene_index, set_index=set_index)[0]


def generate_sample(cache: SceneCache, *, scene_index: int, set_index: int) -> tuple[Views, CameraSet]:
    """Like :func:`generate_views`, also returning the float64 :class:`CameraSet` the views were rendered
    from."""
    config = cache.config
    renderer = cache.renderer(scene_index)
    cameras = sample_cameras(renderer, config, seed=cache.seed, scene_index=scene_index, set_index=set_index)
    renderings = render_set(renderer, cameras, height=config.height, width=config.width)
    names = [f"scene{scene_index:04d}_set{set_index:03d}_view{v}" for v in range(len(renderings))]
    return views_from_renderings(renderings, cameras, names=names), cameras

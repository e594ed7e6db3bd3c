"""Shared fixtures for the data tests: one small synthetic scene, its renderer and a camera set."""

from __future__ import annotations

import numpy as np
import pytest

from equiperceiver.data.synthetic.camera_sampling import (
    CameraSamplingConfig,
    pinhole_intrinsics,
    sample_camera_set,
)
from equiperceiver.data.synthetic.render import Renderer
from equiperceiver.data.synthetic.scene import RoomConfig, make_scene


@pytest.fixture(scope="session")
def scene():
    return make_scene(RoomConfig(num_objects_range=(6, 8)), seed=7)


@pytest.fixture(scope="session")
def renderer(scene):
    return Renderer(scene)


@pytest.fixture(scope="session")
def small_set(renderer):
    """A camera set (pair + 2 extra views) at 48x64."""
    k = pinhole_intrinsics(height=48, width=64, hfov_deg=60)
    cameras = sample_camera_set(
        renderer,
        intrinsics=k,
        height=48,
        width=64,
        num_extra=2,
        rng=np.random.default_rng(3),
        config=CameraSamplingConfig(),
    )
    return cameras

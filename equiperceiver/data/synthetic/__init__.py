"""Built-in synthetic multi-view scenes: rooms (``scene``), textures (``texture``), Open3D ray casting
(``render``), camera sets (``cameras``), sample generation (``generate``), the on-disk layout
(``layout``, ``write``) and torch datasets (``dataset``)."""

from equiperceiver.data.synthetic.camera_sampling import (
    CameraSamplingConfig,
    CameraSet,
    look_at,
    pinhole_intrinsics,
    sample_camera_set,
)
from equiperceiver.data.synthetic.generate import SynthConfig
from equiperceiver.data.synthetic.render import Renderer, Rendering, ShadingConfig
from equiperceiver.data.synthetic.scene import RoomConfig, SyntheticScene, make_scene

__all__ = [
    "CameraSamplingConfig",
    "CameraSet",
    "Renderer",
    "Rendering",
    "RoomConfig",
    "ShadingConfig",
    "SynthConfig",
    "SyntheticScene",
    "look_at",
    "make_scene",
    "pinhole_intrinsics",
    "sample_camera_set",
]

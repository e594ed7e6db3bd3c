"""Shipped checkpoints: ``pretrained:NAME`` names a checkpoint folder inside the package.

A shipped checkpoint is an ordinary checkpoint folder (``model.safetensors`` + ``config.yaml``) under
``equiperceiver/weights/<name>/``. ``find_checkpoint("pretrained:stereo-epio")`` resolves it; the
environment variable ``EQUIPERCEIVER_WEIGHTS`` points the lookup at another folder holding the same
``<name>/`` sub-folders (weights installed elsewhere, tests).
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

PREFIX = "pretrained:"
WEIGHTS_ENV = "EQUIPERCEIVER_WEIGHTS"
DEFAULT_STEREO = "pretrained:stereo-epio"  # what `reconstruct` and `eval` use without a checkpoint

# shipped name -> (folder under equiperceiver/weights, what it is)
SHIPPED = {
    "stereo-epio": ("stereo-epio", "EPIO stereo depth (tasks/stereo_depth)"),
    "stereo-define-ccj": ("stereo-define-ccj", "DeFiNe + CCJ stereo depth (tasks/stereo_depth)"),
    "novel-view-epio": ("novel-view-epio", "EPIO novel-view depth, 2 input views (tasks/novel_view_depth)"),
    "pose-epio": ("pose-epio", "EPIO pose of an unposed image from 2 posed views (tasks/pose)"),
    "pointcloud-field-epio": (
        "pointcloud-field-epio",
        "EPIO occupancy of a point cloud (tasks/pointcloud_field)",
    ),
}


def is_pretrained(path: str | Path) -> bool:
    """True for ``pretrained:NAME`` references."""
    return str(path).startswith(PREFIX)


def weights_root() -> Path:
    """The folder holding the shipped ``<name>/`` checkpoint folders."""
    override = os.environ.get(WEIGHTS_ENV)
    if override:
        return Path(override)
    return Path(str(resources.files("equiperceiver") / "weights"))


def pretrained_folder(reference: str) -> Path:
    """The checkpoint folder of ``pretrained:NAME``.

    Raises ``FileNotFoundError`` for an unknown name (listing the known ones) and for a known name
    whose folder is not in this install.
    """
    name = str(reference)[len(PREFIX) :] if is_pretrained(reference) else str(reference)
    if name not in SHIPPED:
        raise FileNotFoundError(
            f"{PREFIX}{name}: unknown shipped model; known names: "
            + ", ".join(f"{PREFIX}{n}" for n in sorted(SHIPPED))
        )
    folder = weights_root() / SHIPPED[name][0]
    if not ((folder / "model.safetensors").is_file() and (folder / "config.yaml").is_file()):
        raise FileNotFoundError(
            f"{PREFIX}{name}: not shipped in this install (expected model.safetensors and "
            f"config.yaml in {folder}); pass a run folder instead"
        )
    return folder

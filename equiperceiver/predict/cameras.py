"""The ``predict`` command's ``cameras.json``: per image its pinhole intrinsics and its pose.

::

    {"views": [
      {"image": "a.jpg", "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
       "world_from_cam": [[r11, r12, r13, tx], [r21, r22, r23, ty], [r31, r32, r33, tz], [0, 0, 0, 1]]},
      {"image": "b.jpg", "K": [[...]], "cam_from_world": [[...]]}
    ]}

``image``: the file, relative to the folder of cameras.json (or absolute). ``K`` (``intrinsics`` is accepted
too, as in the synthetic scene layout): the 3x3 pinhole matrix of the image file at its full size, pixel
centres at ``+0.5`` (COLMAP's convention). Exactly one of ``world_from_cam`` (camera -> world) and
``cam_from_world`` (world -> camera), OpenCV axes (x right, y down, z forward). Translations in metres unless
``--scale`` says otherwise. Other keys are ignored. A synthetic scene folder's ``cameras.json`` is such a
file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from equiperceiver.data.checks import check_intrinsics_matrix, check_pose
from equiperceiver.errors import DataError
from equiperceiver.files import read_json

POSE_KEYS = ("world_from_cam", "cam_from_world")
K_KEYS = ("K", "intrinsics")


@dataclass(kw_only=True)
class CameraEntry:
    """One image: ``path``, ``intrinsics (3, 3)`` and ``cam_from_world (4, 4)`` (float64)."""

    path: Path
    intrinsics: np.ndarray
    cam_from_world: np.ndarray


def _one_of(entry: dict, keys: tuple[str, ...], file: Path, where: str):
    present = [k for k in keys if k in entry]
    if len(present) != 1:
        raise DataError(
            file,
            f"{where}: expected exactly one of {' / '.join(keys)}, got "
            f"{', '.join(present) if present else 'none'}",
        )
    return present[0], entry[present[0]]


def read_cameras_json(path: str | Path) -> list[CameraEntry]:
    """Every view of ``cameras.json`` (see the module docstring), checked; DataError naming the file and
    view."""
    file = Path(path)
    meta = read_json(file)
    views = meta.get("views") if isinstance(meta, dict) else None
    if not isinstance(views, list) or not views:
        raise DataError(
            file, "expected an object with a non-empty list 'views' (see equiperceiver predict --help)"
        )
    out = []
    for n, entry in enumerate(views):
        where = f"views[{n}]"
        if not isinstance(entry, dict):
            raise DataError(file, f"{where}: expected an object, got {type(entry).__name__}")
        if not isinstance(entry.get("image"), str):
            raise DataError(file, f"{where}.image: expected the image file name (a string)")
        where = f"{where} ({entry['image']})"
        k_key, k = _one_of(entry, K_KEYS, file, where)
        pose_key, pose = _one_of(entry, POSE_KEYS, file, where)
        try:
            k, pose = np.array(k, dtype=np.float64), np.array(pose, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(file, f"{where}: {k_key} and {pose_key} must be numeric matrices") from None
        k = check_intrinsics_matrix(k, source=f"{file} {where}")
        pose = check_pose(pose, source=f"{file} {where}", what=pose_key)
        cam_from_world = pose if pose_key == "cam_from_world" else np.linalg.inv(pose)
        image = Path(entry["image"])
        out.append(
            CameraEntry(
                path=image if image.is_absolute() else file.parent / image,
                intrinsics=k,
                cam_from_world=cam_from_world,
            )
        )
    return out


def select_images(
    entries: list[CameraEntry], images: list[str | Path] | None, cameras_file: Path
) -> list[CameraEntry]:
    """The entries of the ``--image`` files (matched by resolved path, else by unique file name), in their
    order; all entries when ``images`` is None."""
    if not images:
        return entries
    by_path = {e.path.resolve(): e for e in entries}
    by_name: dict[str, list[CameraEntry]] = {}
    for e in entries:
        by_name.setdefault(e.path.name, []).append(e)
    chosen = []
    for image in images:
        image = Path(image)
        entry = by_path.get(image.resolve())
        if entry is None:
            matches = by_name.get(image.name, [])
            if len(matches) > 1:
                raise DataError(
                    cameras_file,
                    f"{len(matches)} views are named {image.name}; give --image as the path "
                    "cameras.json lists (relative to its folder)",
                )
            if not matches:
                raise DataError(
                    cameras_file,
                    f"no view for --image {image} (its 'image' entries: "
                    f"{', '.join(e.path.name for e in entries[:6])})",
                )
            entry = matches[0]
        chosen.append(
            CameraEntry(path=image, intrinsics=entry.intrinsics, cam_from_world=entry.cam_from_world)
        )
    return chosen

"""RGB-D recordings in the ScanNet exported-frame layout and the TUM RGB-D layout.

ScanNet (``reader.py`` / SensReader export)::

    SCENE/color/<i>.jpg            colour (e.g. 1296x968)
    SCENE/depth/<i>.png            16-bit depth in millimetres, 0 = unknown (e.g. 640x480)
    SCENE/pose/<i>.txt             4x4 world_from_cam (camera-to-world); tracking failures are -inf
    SCENE/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4x4 (or 3x3) pinhole matrices

TUM RGB-D (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)::

    SEQ/rgb.txt, SEQ/depth.txt     "timestamp path" per line, '#' comments
    SEQ/groundtruth.txt            "timestamp tx ty tz qx qy qz qw": world_from_cam of the colour camera
    depth PNGs: 16-bit, 5000 units per metre, 0 = unknown

Both give an :class:`RGBDSequence`: frames checked on opening (files present and readable, sizes
consistent, poses finite rotations, focal lengths positive), images read on demand at the DEPTH
resolution (ScanNet colour is resized, its intrinsics scaled). Intrinsics of both datasets follow
OpenCV's convention (pixel centres at integer coordinates) and are shifted by +0.5 px to the
project's. TUM Freiburg 1/2 colour images carry lens distortion that is NOT removed here (Freiburg 3
is undistorted): published distortion is small, but know it when you need sub-pixel geometry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.checks import (
    check_intrinsics_matrix,
    check_pose,
    check_same_size,
)
from equiperceiver.data.errors import OnBadFrame, SkippedFrame, check_on_bad_frame, report_skipped
from equiperceiver.data.transforms import (
    opencv_to_pixel_corner,
    resize_rgb,
    scale_intrinsics,
)
from equiperceiver.errors import DataError
from equiperceiver.files import (
    image_size,
    read_depth_png,
    read_matrix_txt,
    read_rgb,
    read_text_lines,
    require_dir,
    require_file,
)

SCANNET_DEPTH_UNITS = 1000.0
TUM_DEPTH_UNITS = 5000.0
# TUM's published colour calibrations (fx, fy, cx, cy), OpenCV convention.
TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}


@dataclass(frozen=True, kw_only=True)
class RGBDFrame:
    """One frame: its name, files, ``cam_from_world (4, 4)`` and (TUM) colour timestamp in seconds."""

    name: str
    image_path: Path
    depth_path: Path
    cam_from_world: np.ndarray
    timestamp: float | None = None


class RGBDSequence:
    """The checked frames of one recording; :meth:`load_views` reads them.

    Attributes:
        layout: ``"scannet"`` or ``"tum"``; root: the folder.
        frames: kept frames in temporal order. names: their names.
        intrinsics: ``(3, 3)`` float64 pinhole K at ``image_size`` (the project's pixel convention).
        image_size: ``(H, W)`` of loaded views (the depth resolution); color_size: of the colour files.
        depth_units_per_metre: depth PNG scale.
        skipped: frames left out and why (see :mod:`equiperceiver.data.errors`).
    """

    def __init__(
        self,
        *,
        layout: str,
        root: Path,
        frames: list[RGBDFrame],
        intrinsics: np.ndarray,
        image_size: tuple[int, int],
        color_size: tuple[int, int],
        depth_units_per_metre: float,
        skipped: list[SkippedFrame],
    ):
        self.layout, self.root, self.frames = layout, root, frames
        self.intrinsics, self.image_size, self.color_size = intrinsics, image_size, color_size
        self.depth_units_per_metre, self.skipped = depth_units_per_metre, skipped
        self._index = {f.name: i for i, f in enumerate(frames)}

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.frames]

    @property
    def cam_from_world(self) -> np.ndarray:
        """``(N, 4, 4)`` float64 poses of the kept frames."""
        return np.stack([f.cam_from_world for f in self.frames]) if self.frames else np.zeros((0, 4, 4))

    def index(self, name: str) -> int:
        """Position of the frame called ``name``; ``KeyError`` naming the sequence if there is none."""
        if name not in self._index:
            raise KeyError(f"{self.root}: no frame named {name!r} (or it was skipped)")
        return self._index[name]

    def load_views(self, indices) -> Views:
        """Frames ``indices`` as float32 :class:`Views`: images, depth in metres, mask = depth > 0, names."""
        frames = [self.frames[i] for i in indices]
        images, depths = [], []
        for f in frames:
            rgb = read_rgb(f.image_path)
            depth = read_depth_png(f.depth_path, units_per_metre=self.depth_units_per_metre)
            if rgb.shape[:2] != self.color_size:
                raise DataError(
                    f.image_path,
                    f"image is {rgb.shape[1]}x{rgb.shape[0]}, the sequence's colour size is "
                    f"{self.color_size[1]}x{self.color_size[0]}",
                )
            check_same_size(
                self.image_size, depth.shape, image_path=f"{f.image_path} (resized)", depth_path=f.depth_path
            )
            images.append(resize_rgb(rgb, self.image_size))
            depths.append(depth)
        depth_t = torch.from_numpy(np.stack(depths))
        count = len(frames)
        return Views(
            images=torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0,
            intrinsics=torch.from_numpy(np.repeat(self.intrinsics[None], count, axis=0)).float(),
            cam_from_world=torch.from_numpy(np.stack([f.cam_from_world for f in frames])).float(),
            depth=depth_t,
            mask=depth_t > 0,
            names=[f.name for f in frames],
        )


# --- ScanNet ------------------------------------------------------------------------------------
def load_scannet(scene_dir: str | Path, *, on_bad_frame: OnBadFrame = "raise") -> RGBDSequence:
    """Open a ScanNet exported scene. Real exports contain ``-inf`` poses: pass ``on_bad_frame="skip"`` to
    drop them."""
    check_on_bad_frame(on_bad_frame)
    root = require_dir(scene_dir, "ScanNet scene folder")
    color_dir, depth_dir, pose_dir = (
        require_dir(root / d, f"ScanNet {d} folder") for d in ("color", "depth", "pose")
    )
    color_files = {p.stem: p for p in color_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png")}
    if not color_files:
        raise DataError(color_dir, "no colour images (*.jpg, *.png)")
    names = sorted(color_files, key=_frame_key)

    intrinsic_dir = require_dir(root / "intrinsic", "ScanNet intrinsic folder")
    color_k_path, depth_k_path = intrinsic_dir / "intrinsic_color.txt", intrinsic_dir / "intrinsic_depth.txt"
    first = _reference_frame(names, color_files, depth_dir)
    color_size = image_size(color_files[first])
    depth_size = image_size(depth_dir / f"{first}.png")
    if (
        abs(color_size[1] / color_size[0] - depth_size[1] / depth_size[0])
        > 0.01 * depth_size[1] / depth_size[0]
    ):
        raise DataError(
            depth_dir / f"{first}.png",
            f"image/depth size mismatch: depth {depth_size[1]}x{depth_size[0]} and colour "
            f"{color_files[first].name} {color_size[1]}x{color_size[0]} (WxH) differ in aspect ratio",
        )
    # The colour image is resized onto the depth grid, so its own (scaled) intrinsics describe the views.
    if color_k_path.exists():
        k = _read_k(color_k_path)
        k = scale_intrinsics(
            opencv_to_pixel_corner(k), depth_size[1] / color_size[1], depth_size[0] / color_size[0]
        )
    else:
        k = opencv_to_pixel_corner(
            _read_k(
                require_file(depth_k_path, "ScanNet intrinsics (intrinsic_color.txt or intrinsic_depth.txt)")
            )
        )

    frames, skipped = [], []
    for name in names:
        try:
            image_path = color_files[name]
            depth_path = depth_dir / f"{name}.png"
            pose_path = pose_dir / f"{name}.txt"
            if image_size(image_path) != color_size:
                hw = image_size(image_path)
                raise DataError(
                    image_path,
                    f"colour image is {hw[1]}x{hw[0]}, the first frame's is {color_size[1]}x{color_size[0]}",
                )
            check_same_size(
                depth_size,
                image_size(depth_path),
                image_path=f"depth of frame {first}",
                depth_path=depth_path,
            )
            world_from_cam = check_pose(read_matrix_txt(pose_path, (4, 4)), source=pose_path)
            frames.append(
                RGBDFrame(
                    name=name,
                    image_path=image_path,
                    depth_path=depth_path,
                    cam_from_world=_invert(world_from_cam),
                )
            )
        except DataError as exc:
            if on_bad_frame == "raise":
                raise
            skipped.append(SkippedFrame(name=name, reason=str(exc)))
    report_skipped(root, skipped, len(names))
    return RGBDSequence(
        layout="scannet",
        root=root,
        frames=frames,
        intrinsics=k,
        image_size=depth_size,
        color_size=color_size,
        depth_units_per_metre=SCANNET_DEPTH_UNITS,
        skipped=skipped,
    )


def _reference_frame(names: list[str], color_files: dict[str, Path], depth_dir: Path) -> str:
    """The first frame whose colour and depth files both read: it sets the sequence's sizes."""
    for name in names:
        try:
            image_size(color_files[name])
            image_size(depth_dir / f"{name}.png")
            return name
        except DataError:
            continue
    raise DataError(
        depth_dir,
        f"no frame has both a readable colour image and a readable depth/<name>.png ({len(names)} frames)",
    )


def _read_k(path: Path) -> np.ndarray:
    try:
        matrix = read_matrix_txt(path, (4, 4))[:3, :3]
    except DataError:
        matrix = read_matrix_txt(path, (3, 3))
    return check_intrinsics_matrix(matrix, source=path)


def _frame_key(name: str):
    return (0, int(name), name) if name.isdigit() else (1, 0, name)


# --- TUM RGB-D ----------------------------------------------------------------------------------
def load_tum(
    sequence_dir: str | Path,
    *,
    intrinsics: np.ndarray | None = None,
    max_time_difference: float = 0.02,
    on_bad_frame: OnBadFrame = "raise",
) -> RGBDSequence:
    """Open a TUM RGB-D sequence.

    Each colour frame is paired with the nearest depth frame and given the ground-truth pose
    interpolated between the two samples around it (slerp/lerp), if all lie within
    ``max_time_difference`` seconds; frames without such depth or pose are skipped and reported.

    Args:
        intrinsics: ``(3, 3)`` K in OpenCV convention; None = TUM's calibration of the camera named in
            the folder (``freiburg1``/``2``/``3``), else a :class:`DataError`.
    """
    from scipy.spatial.transform import Rotation, Slerp

    check_on_bad_frame(on_bad_frame)
    root = require_dir(sequence_dir, "TUM sequence folder")
    rgb_list = _read_timestamped(root / "rgb.txt", columns=1)
    depth_list = _read_timestamped(root / "depth.txt", columns=1)
    gt_path = root / "groundtruth.txt"
    ground_truth = _read_timestamped(gt_path, columns=7)
    if not rgb_list:
        raise DataError(root / "rgb.txt", "lists no frames")
    if intrinsics is None:
        match = re.search(r"freiburg([123])", root.name) or re.search(r"freiburg([123])", str(root))
        if match is None:
            raise DataError(
                root,
                "cannot tell which TUM camera recorded this (no freiburg1/2/3 in the path); pass intrinsics=",
            )
        fx, fy, cx, cy = TUM_INTRINSICS[f"freiburg{match.group(1)}"]
        intrinsics = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    k = opencv_to_pixel_corner(check_intrinsics_matrix(intrinsics, source=root / "intrinsics"))

    depth_times = np.array([t for t, _, _ in depth_list])
    gt_times = np.array([t for t, _, _ in ground_truth])
    frames, skipped = [], []
    color_size = depth_size = None
    for timestamp, (rel,), _ in rgb_list:
        name = f"{timestamp:.6f}"
        try:
            if not len(depth_times):
                raise DataError(root / "depth.txt", "lists no depth frames")
            j = int(np.argmin(np.abs(depth_times - timestamp)))
            if abs(depth_times[j] - timestamp) > max_time_difference:
                skipped.append(
                    SkippedFrame(
                        name=name,
                        reason=f"{root / 'depth.txt'}: no depth frame within {max_time_difference} s",
                    )
                )
                continue
            pose = _interpolate_pose(
                timestamp, gt_times, ground_truth, max_time_difference, gt_path, Rotation, Slerp
            )
            if pose is None:
                skipped.append(
                    SkippedFrame(
                        name=name, reason=f"{gt_path}: no ground-truth pose within {max_time_difference} s"
                    )
                )
                continue
            image_path, depth_path = root / rel, root / depth_list[j][1][0]
            hw_image, hw_depth = image_size(image_path), image_size(depth_path)
            check_same_size(hw_image, hw_depth, image_path=image_path, depth_path=depth_path)
            if color_size is None:
                color_size = depth_size = hw_image
            elif hw_image != color_size:
                raise DataError(
                    image_path,
                    f"image is {hw_image[1]}x{hw_image[0]}, earlier frames are "
                    f"{color_size[1]}x{color_size[0]}",
                )
            frames.append(
                RGBDFrame(
                    name=name,
                    image_path=image_path,
                    depth_path=depth_path,
                    cam_from_world=_invert(pose),
                    timestamp=timestamp,
                )
            )
        except DataError as exc:
            if on_bad_frame == "raise":
                raise
            skipped.append(SkippedFrame(name=name, reason=str(exc)))
    report_skipped(root, skipped, len(rgb_list))
    if not frames:
        raise DataError(
            root, f"no usable frame among {len(rgb_list)} ({skipped[0].reason if skipped else ''})"
        )
    return RGBDSequence(
        layout="tum",
        root=root,
        frames=frames,
        intrinsics=k,
        image_size=depth_size,
        color_size=color_size,
        depth_units_per_metre=TUM_DEPTH_UNITS,
        skipped=skipped,
    )


def _read_timestamped(path: Path, *, columns: int) -> list[tuple[float, tuple, int]]:
    """Lines ``timestamp v1 .. v_columns`` (``#`` comments) -> ``(t, values, line_number)`` sorted by t."""
    lines = read_text_lines(path, "TUM list file")
    out = []
    for number, line in enumerate(lines, start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != columns + 1:
            raise DataError(path, f"line {number}: expected {columns + 1} fields, got {len(parts)}: {line!r}")
        try:
            t = float(parts[0])
            values = tuple(parts[1:]) if columns == 1 else tuple(float(x) for x in parts[1:])
        except ValueError:
            raise DataError(path, f"line {number}: not numbers: {line!r}") from None
        out.append((t, values, number))
    return sorted(out, key=lambda item: item[0])


def _interpolate_pose(t, gt_times, ground_truth, max_dt, gt_path, Rotation, Slerp) -> np.ndarray | None:
    """world_from_cam at time t from the samples around it, or None if they are farther than max_dt."""
    if not len(gt_times):
        return None
    hi = int(np.searchsorted(gt_times, t))
    lo = max(hi - 1, 0)
    hi = min(hi, len(gt_times) - 1)
    candidates = [i for i in {lo, hi} if abs(gt_times[i] - t) <= max_dt]
    if not candidates:
        return None
    poses = {}
    for i in candidates:
        tx, ty, tz, qx, qy, qz, qw = ground_truth[i][1]
        q = np.array([qx, qy, qz, qw])
        source = f"{gt_path} line {ground_truth[i][2]}"
        if not np.isfinite(q).all() or not np.isfinite([tx, ty, tz]).all():
            raise DataError(source, "pose is not finite (contains inf or nan)")
        if abs(np.linalg.norm(q) - 1.0) > 1e-2:
            raise DataError(
                source, f"pose is not a rotation: quaternion norm {np.linalg.norm(q):.4g} is not 1"
            )
        poses[i] = (Rotation.from_quat(q), np.array([tx, ty, tz]))
    if len(candidates) == 1 or gt_times[hi] == gt_times[lo]:
        rotation, translation = poses[candidates[0]]
    else:
        w = (t - gt_times[lo]) / (gt_times[hi] - gt_times[lo])
        rotation = Slerp([0.0, 1.0], Rotation.concatenate([poses[lo][0], poses[hi][0]]))([w])[0]
        translation = (1 - w) * poses[lo][1] + w * poses[hi][1]
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = rotation.as_matrix()
    world_from_cam[:3, 3] = translation
    return world_from_cam


def _invert(transform: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = transform[:3, :3].T
    out[:3, 3] = -transform[:3, :3].T @ transform[:3, 3]
    return out

"""The on-disk layout of a synthetic dataset: writing a scene folder and reading it back (see docs/data.md).

::

    DIR/dataset.json                  format, version, seed, size, depth format, scene list, config
    DIR/scene_0000/cameras.json       per view: name, set, role, file paths, intrinsics, cam_from_world
    DIR/scene_0000/images/0000.png    RGB, 8 bit
    DIR/scene_0000/depth/0000.png     z-depth, 16-bit millimetres (0 = no surface)   [depth_format png16]
    DIR/scene_0000/depth/0000.npy     z-depth, float32 metres (0 = no surface)       [depth_format npy]
    DIR/scene_0000/normals/0000.png   camera-frame normals, RGB = round((n + 1) / 2 * 255), black = none
    DIR/scene_0000/mesh.ply           GT mesh, world frame, metres, per-vertex albedo
    DIR/scene_0000/preview.png        image | colour-mapped depth, one row per view

Every file is written atomically; ``cameras.json`` is written after the files it lists and
``dataset.json`` after every scene, so a folder without them is an unfinished write.
"""

from __future__ import annotations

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
from equiperceiver.data.depth_preview import preview_grid
from equiperceiver.data.errors import OnBadFrame, SkippedFrame, check_on_bad_frame, report_skipped
from equiperceiver.errors import DataError
from equiperceiver.files import (
    image_size,
    read_depth_npy,
    read_depth_png,
    read_json,
    read_rgb,
    require_dir,
    write_bytes_atomic,
    write_json_atomic,
    write_npy_atomic,
    write_png_atomic,
)

FORMAT = "equiperceiver-synthetic"
VERSION = 1
DEPTH_FORMATS = ("png16", "npy")
MILLIMETRES = 1000.0


# --- writing ------------------------------------------------------------------------------------
def write_scene_folder(
    scene_dir: str | Path,
    *,
    views: Views,
    sets: list[list[int]],
    roles: list[str],
    depth_format: str = "png16",
    mesh_ply: bytes | None = None,
    intrinsics: np.ndarray | None = None,
    cam_from_world: np.ndarray | None = None,
) -> Path:
    """Write ``views`` (``V`` views with depth, mask, normals) of one scene in the layout above.

    ``intrinsics (V, 3, 3)`` / ``cam_from_world (V, 4, 4)``: float64 cameras to store instead of the
    views' (float32) ones, when the caller has them.
    """
    if depth_format not in DEPTH_FORMATS:
        raise ValueError(f"depth_format: expected one of {DEPTH_FORMATS}, got {depth_format!r}")
    scene_dir = Path(scene_dir)
    height, width = views.image_size
    images = (views.images.permute(0, 2, 3, 1).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
    depth = (
        views.depth.numpy()
        if views.depth is not None
        else np.zeros((views.num_views, height, width), np.float32)
    )
    mask = views.mask.numpy() if views.mask is not None else depth > 0
    depth = np.where(mask, depth, 0.0).astype(np.float32)
    entries = []
    for i in range(views.num_views):
        name = f"{i:04d}"
        entry = {"name": name, "set": _set_of(i, sets), "role": roles[i], "image": f"images/{name}.png"}
        write_png_atomic(scene_dir / entry["image"], images[i])
        if depth_format == "png16":
            entry["depth"] = f"depth/{name}.png"
            write_png_atomic(scene_dir / entry["depth"], _depth_to_mm(depth[i]))
        else:
            entry["depth"] = f"depth/{name}.npy"
            write_npy_atomic(scene_dir / entry["depth"], depth[i])
        if views.normals is not None:
            entry["normals"] = f"normals/{name}.png"
            normals = views.normals[i].permute(1, 2, 0).numpy()
            encoded = ((normals + 1.0) * 0.5 * 255).round().clip(0, 255).astype(np.uint8)
            encoded[~mask[i]] = 0
            write_png_atomic(scene_dir / entry["normals"], encoded)
        entry["intrinsics"] = (
            views.intrinsics[i].double().numpy() if intrinsics is None else intrinsics[i]
        ).tolist()
        entry["cam_from_world"] = (
            views.cam_from_world[i].double().numpy() if cam_from_world is None else cam_from_world[i]
        ).tolist()
        entries.append(entry)
    if mesh_ply is not None:
        write_bytes_atomic(scene_dir / "mesh.ply", mesh_ply)
    write_png_atomic(scene_dir / "preview.png", preview_grid(images, depth, valid=mask))
    meta = {"height": height, "width": width, "depth_format": depth_format, "views": entries, "sets": sets}
    if depth_format == "png16":
        meta["depth_units_per_metre"] = MILLIMETRES
    write_json_atomic(scene_dir / "cameras.json", meta)
    return scene_dir


def _set_of(view: int, sets: list[list[int]]) -> int:
    for k, members in enumerate(sets):
        if view in members:
            return k
    raise ValueError(f"view {view} belongs to no set")


def _depth_to_mm(depth: np.ndarray) -> np.ndarray:
    mm = np.round(depth.astype(np.float64) * MILLIMETRES)
    if mm.max(initial=0) > 65535:
        raise ValueError(
            f"depth up to {depth.max():.1f} m does not fit 16-bit millimetres (65.535 m); use "
            "depth_format='npy'"
        )
    return mm.astype(np.uint16)


# --- reading ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _ViewRecord:
    name: str
    set: int
    role: str
    image: Path
    depth: Path
    normals: Path | None
    intrinsics: np.ndarray
    cam_from_world: np.ndarray


class SyntheticSceneFolder:
    """One scene folder, checked on opening; views are read from disk on demand.

    Attributes:
        names: view names (``V``); sets: camera sets as lists of indices into the kept views;
        intrinsics ``(V, 3, 3)`` and cam_from_world ``(V, 4, 4)`` (float64 numpy);
        skipped: views left out under ``on_bad_frame="skip"`` (and sets that lost a view).
    """

    def __init__(self, scene_dir: str | Path, *, on_bad_frame: OnBadFrame = "raise"):
        check_on_bad_frame(on_bad_frame)
        self.root = require_dir(scene_dir, "synthetic scene folder")
        cameras_path = self.root / "cameras.json"
        meta = read_json(cameras_path)
        try:
            self.height, self.width = int(meta["height"]), int(meta["width"])
            self.depth_format = meta["depth_format"]
            entries, sets = meta["views"], meta["sets"]
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(cameras_path, f"missing or malformed field {exc}") from exc
        if self.depth_format not in DEPTH_FORMATS:
            raise DataError(
                cameras_path, f"depth_format must be one of {DEPTH_FORMATS}, got {self.depth_format!r}"
            )
        self.depth_units_per_metre = float(meta.get("depth_units_per_metre", MILLIMETRES))
        self.skipped: list[SkippedFrame] = []
        records: dict[int, _ViewRecord] = {}
        for index, entry in enumerate(entries):
            try:
                records[index] = self._check_entry(cameras_path, index, entry)
            except DataError as exc:
                if on_bad_frame == "raise":
                    raise
                self.skipped.append(
                    SkippedFrame(
                        name=str(entry.get("name", index)) if isinstance(entry, dict) else str(index),
                        reason=str(exc),
                    )
                )
        kept = sorted(records)
        position = {old: new for new, old in enumerate(kept)}
        self._records = [records[i] for i in kept]
        self.sets: list[list[int]] = []
        for k, members in enumerate(sets):
            if all(m in position for m in members):
                self.sets.append([position[m] for m in members])
            elif any(m in position for m in members):
                self.skipped.append(
                    SkippedFrame(name=f"set {k}", reason=f"{cameras_path}: set {k} lost a skipped view")
                )
        report_skipped(self.root, self.skipped, len(entries))
        self.names = [r.name for r in self._records]
        self.roles = [r.role for r in self._records]
        self.intrinsics = (
            np.stack([r.intrinsics for r in self._records]) if self._records else np.zeros((0, 3, 3))
        )
        self.cam_from_world = (
            np.stack([r.cam_from_world for r in self._records]) if self._records else np.zeros((0, 4, 4))
        )

    def _check_entry(self, cameras_path: Path, index: int, entry) -> _ViewRecord:
        where = f"{cameras_path} view {index}"
        if not isinstance(entry, dict):
            raise DataError(cameras_path, f"view {index}: expected an object, got {type(entry).__name__}")
        try:
            name, image_rel, depth_rel = str(entry["name"]), entry["image"], entry["depth"]
            k = np.array(entry["intrinsics"], dtype=np.float64)
            pose = np.array(entry["cam_from_world"], dtype=np.float64)
            set_index, role = int(entry.get("set", -1)), str(entry.get("role", ""))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(cameras_path, f"view {index}: missing or malformed field {exc}") from exc
        k = check_intrinsics_matrix(k, source=f"{where} ({name})")
        pose = check_pose(pose, source=f"{where} ({name})", what="cam_from_world")
        image_path, depth_path = self.root / image_rel, self.root / depth_rel
        hw = image_size(image_path)
        if hw != (self.height, self.width):
            raise DataError(
                image_path, f"image is {hw[1]}x{hw[0]} (WxH) but cameras.json says {self.width}x{self.height}"
            )
        if self.depth_format == "png16":
            check_same_size(hw, image_size(depth_path), image_path=image_path, depth_path=depth_path)
        elif not depth_path.is_file():
            raise DataError(depth_path, "depth file not found")
        normals_path = self.root / entry["normals"] if entry.get("normals") else None
        if normals_path is not None:
            check_same_size(hw, image_size(normals_path), image_path=image_path, depth_path=normals_path)
        return _ViewRecord(name, set_index, role, image_path, depth_path, normals_path, k, pose)

    def __len__(self) -> int:
        return len(self._records)

    def load_views(self, indices, *, normals: bool = True) -> Views:
        """Read views ``indices`` into float32 :class:`Views` with depth (metres), mask (depth > 0) and
        normals."""
        records = [self._records[i] for i in indices]
        images, depths, normal_maps = [], [], []
        for r in records:
            images.append(read_rgb(r.image))
            if self.depth_format == "png16":
                depth = read_depth_png(r.depth, units_per_metre=self.depth_units_per_metre)
            else:
                depth = read_depth_npy(r.depth)
            check_same_size(images[-1].shape[:2], depth.shape, image_path=r.image, depth_path=r.depth)
            depths.append(depth)
            if normals and r.normals is not None:
                encoded = read_rgb(r.normals).astype(np.float32)
                n = encoded / 255.0 * 2.0 - 1.0
                n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-6)
                n[depth <= 0] = 0.0
                normal_maps.append(n)
        depth_t = torch.from_numpy(np.stack(depths))
        use_normals = bool(normals and records and len(normal_maps) == len(records))
        return Views(
            images=torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0,
            intrinsics=torch.from_numpy(np.stack([r.intrinsics for r in records])).float(),
            cam_from_world=torch.from_numpy(np.stack([r.cam_from_world for r in records])).float(),
            depth=depth_t,
            mask=depth_t > 0,
            normals=torch.from_numpy(np.stack(normal_maps)).permute(0, 3, 1, 2).contiguous()
            if use_normals
            else None,
            names=[f"{self.root.name}/{r.name}" for r in records],
        )

    def mesh_path(self) -> Path:
        return self.root / "mesh.ply"


def read_dataset_meta(root: str | Path) -> dict:
    """``dataset.json`` of a synthetic dataset folder, checked for format and version."""
    root = require_dir(root, "synthetic dataset folder")
    path = root / "dataset.json"
    if not path.exists():
        raise DataError(path, "not found: not a synthetic dataset folder, or its generation did not finish")
    meta = read_json(path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataError(
            path,
            f"not an {FORMAT} dataset (format field is "
            f"{meta.get('format') if isinstance(meta, dict) else meta!r})",
        )
    if meta.get("version") != VERSION:
        raise DataError(
            path, f"unsupported layout version {meta.get('version')!r}; this reader knows version {VERSION}"
        )
    if not isinstance(meta.get("scenes"), list):
        raise DataError(path, "missing the scenes list")
    return meta

"""COLMAP through pycolmap (with :mod:`~equiperceiver.data.undistort`): reading sparse models, and running
SfM.

Reading (:func:`read_colmap_model`, :func:`load_colmap`): binary or text models (``cameras``,
``images``, ``points3D``; pycolmap 4.x also writes ``rigs``/``frames``). Poses are COLMAP's
``cam_from_world`` (OpenCV axes); COLMAP's pixel convention (centre of pixel ``(u, v)`` at
``(u + 0.5, v + 0.5)``) is the project's, so intrinsics are used as they are.

Camera models: ``SIMPLE_PINHOLE`` and ``PINHOLE`` (and any model that projects like its calibration
matrix, e.g. zero distortion parameters) are used directly. Every other model pycolmap can undistort
(``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``, ``FULL_OPENCV``, ``OPENCV_FISHEYE``, ``SIMPLE_RADIAL_FISHEYE``,
``RADIAL_FISHEYE``, ``FOV``, ``THIN_PRISM_FISHEYE``, ``FISHEYE``, ...) is undistorted to ``PINHOLE``
(:mod:`~equiperceiver.data.undistort`; ``distortion="undistort"``, the default, prints one line naming
the cameras) or refused (``distortion="refuse"``); what pycolmap cannot undistort (non-perspective models
such as ``EQUIRECTANGULAR``) is refused. Depth maps aligned with the original images follow the images
through :meth:`ColmapScene.fit_depth`.

SfM (:func:`run_sfm`): feature extraction, exhaustive or sequential matching and incremental mapping
on the CPU, with a progress bar per stage.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from equiperceiver.containers import Views
from equiperceiver.data.checks import check_intrinsics_matrix, check_pose
from equiperceiver.data.errors import OnBadFrame, SkippedFrame, check_on_bad_frame, report_skipped
from equiperceiver.data.transforms import fit_size, resize_depth, resize_rgb, scale_intrinsics
from equiperceiver.data.undistort import Undistortion, acts_as_pinhole
from equiperceiver.errors import DataError
from equiperceiver.files import image_size, read_rgb, require_dir
from equiperceiver.geometry.camera_arrays import project, transform_points

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


def _pycolmap():
    import pycolmap

    return pycolmap


# --- the model, without images ------------------------------------------------------------------
@dataclass(kw_only=True)
class ColmapImage:
    """One registered image of a model.

    Fields:
        name: the image's path relative to the image folder; camera_id; model: camera model name;
        width, height: the camera's image size; params: the model's parameters (COLMAP order);
        cam_from_world: ``(4, 4)``; point_index: ``(M,)`` indices into the model's points of the
        image's observations; xy: ``(M, 2)`` their (distorted) pixel coordinates.
    """

    name: str
    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray
    cam_from_world: np.ndarray
    point_index: np.ndarray
    xy: np.ndarray


@dataclass(kw_only=True)
class ColmapModel:
    """A sparse model read from ``path``: registered images (sorted by name) and 3D points.

    Fields:
        points_xyz ``(N, 3)`` float64, points_rgb ``(N, 3)`` uint8, points_error ``(N,)`` (COLMAP's
        mean reprojection error per point, px), point_ids ``(N,)`` COLMAP's point ids.
        skipped: images left out under ``on_bad_frame="skip"``.
    """

    path: Path
    images: list[ColmapImage]
    points_xyz: np.ndarray
    points_rgb: np.ndarray
    points_error: np.ndarray
    point_ids: np.ndarray
    skipped: list[SkippedFrame] = field(default_factory=list)
    _cameras: dict = field(default_factory=dict, repr=False)  # camera_id -> pycolmap.Camera


def _model_file(model_dir: Path, stem: str) -> Path:
    for suffix in (".bin", ".txt"):
        if (model_dir / f"{stem}{suffix}").exists():
            return model_dir / f"{stem}{suffix}"
    return model_dir / f"{stem}.bin"


def read_colmap_model(model_dir: str | Path, *, on_bad_frame: OnBadFrame = "raise") -> ColmapModel:
    """Read a binary or text COLMAP model; raise :class:`DataError` on a missing, unreadable or empty one.

    Checks per camera: finite parameters, positive focal length(s). Per image: a finite rotation pose.
    Unregistered images, and bad ones under ``on_bad_frame="skip"``, are listed in ``skipped`` (and warned
    about).
    """
    model = _read_model(model_dir, on_bad_frame=on_bad_frame)
    report_skipped(model.path, model.skipped, len(model.images) + len(model.skipped), what="images")
    return model


def images_file(model_dir: str | Path) -> Path:
    """The model's ``images.bin`` or ``images.txt`` (the file that names the images)."""
    return _model_file(Path(model_dir), "images")


def model_image_names(model_dir: str | Path) -> list[str]:
    """The names of the registered images of a COLMAP model, sorted, without reading its points or checking
    its cameras and poses (:func:`read_colmap_model` does); DataError for a missing, unreadable or empty
    model, or one that lists an image twice."""
    rec, _ = _reconstruction(model_dir)
    return sorted(image.name for image in rec.images.values() if _is_registered(image))


def _check_names_once(rec, names_file: Path) -> None:
    """DataError naming ``names_file`` when two entries name the same image: views, partners, scale and
    fusion look poses up by name, so one entry's depth would be fused with the other's pose."""
    ids: dict[str, list[int]] = {}
    for image_id, image in rec.images.items():
        ids.setdefault(image.name, []).append(int(image_id))
    repeated = sorted((sorted(v), name) for name, v in ids.items() if len(v) > 1)
    if repeated:
        listed, name = repeated[0]
        times = "twice" if len(listed) == 2 else f"{len(listed)} times"
        shown = ", ".join(map(str, listed[:-1])) + f" and {listed[-1]}"
        raise DataError(
            names_file,
            f"the image {name} is listed {times} (image ids {shown}); each image must be listed once",
        )


def _reconstruction(model_dir: str | Path):
    """``(pycolmap.Reconstruction, model_dir)`` of a model that exists, parses, has images and names each
    once."""
    pycolmap = _pycolmap()
    model_dir = require_dir(model_dir, "COLMAP model folder")
    present = [
        p.name
        for p in model_dir.iterdir()
        if p.stem in ("cameras", "images", "points3D") and p.suffix in (".bin", ".txt")
    ]
    if not any(name.startswith("cameras") for name in present) or not any(
        name.startswith("images") for name in present
    ):
        raise DataError(
            model_dir,
            "no COLMAP model here: expected cameras.bin/.txt, images.bin/.txt and points3D.bin/.txt",
        )
    try:
        rec = pycolmap.Reconstruction(model_dir)
    except Exception as exc:  # pycolmap raises ValueError/RuntimeError with its parser's message
        raise DataError(model_dir, f"unreadable COLMAP model ({str(exc).strip()})") from exc
    if rec.num_images() == 0:
        raise DataError(
            images_file(model_dir),
            f"the COLMAP model is empty: no registered images ({rec.num_cameras()} cameras, "
            f"{rec.num_points3D()} points)",
        )
    _check_names_once(rec, images_file(model_dir))
    return rec, model_dir


def _read_model(model_dir: str | Path, *, on_bad_frame: OnBadFrame) -> ColmapModel:
    check_on_bad_frame(on_bad_frame)
    rec, model_dir = _reconstruction(model_dir)
    cameras_file, names_file = _model_file(model_dir, "cameras"), images_file(model_dir)
    # pycolmap >= 3.12 stores poses per frame (frames.bin/.txt); older models keep them in images.
    frames_file = _model_file(model_dir, "frames")
    poses_file = frames_file if frames_file.exists() else names_file

    point_ids = np.array(sorted(rec.points3D.keys()), dtype=np.int64)
    index_of = {int(pid): i for i, pid in enumerate(point_ids)}
    points = [rec.points3D[int(pid)] for pid in point_ids]
    xyz = np.array([p.xyz for p in points], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3)
    err = np.array([p.error for p in points], dtype=np.float64)

    camera_problems: dict[int, str] = {}
    for camera_id, camera in rec.cameras.items():
        params = np.asarray(camera.params, dtype=np.float64)
        is_perspective = getattr(camera, "is_perspective", None)
        if (
            is_perspective is not None and not is_perspective()
        ):  # no focal length to read (pycolmap would crash)
            camera_problems[camera_id] = (
                f"camera {camera_id} uses the camera model {camera.model.name}, which "
                "pycolmap cannot undistort to PINHOLE (not a perspective camera)"
            )
        elif not np.isfinite(params).all():
            camera_problems[camera_id] = (
                f"camera {camera_id} ({camera.model.name}) has non-finite parameters {params.tolist()}"
            )
        elif min(camera.focal_length_x, camera.focal_length_y) <= 0:
            camera_problems[camera_id] = (
                f"camera {camera_id} ({camera.model.name}) has a non-positive focal length "
                f"(fx={camera.focal_length_x:g}, fy={camera.focal_length_y:g})"
            )
        elif camera.width <= 0 or camera.height <= 0:
            camera_problems[camera_id] = f"camera {camera_id} has image size {camera.width}x{camera.height}"

    images, skipped, unregistered = [], [], 0
    for image in sorted(rec.images.values(), key=lambda im: im.name):
        if not _is_registered(image):
            unregistered += 1
            skipped.append(
                SkippedFrame(name=image.name, reason=f"{names_file}: {image.name}: not registered (no pose)")
            )
            continue
        try:
            if image.camera_id in camera_problems:
                raise DataError(cameras_file, f"{camera_problems[image.camera_id]} (used by {image.name})")
            pose = _cam_from_world(image)
            quat = np.asarray(pose.rotation.quat, dtype=np.float64)  # as stored (x, y, z, w), not normalised
            if np.isfinite(quat).all() and np.linalg.norm(quat) < 1e-12:
                raise DataError(
                    poses_file, f"pose of {image.name}: quaternion is 0 0 0 0 (no rotation can be read)"
                )
            cam_from_world = np.eye(4)
            cam_from_world[:3, :] = pose.matrix()
            cam_from_world = check_pose(cam_from_world, source=poses_file, what=f"pose of {image.name}")
        except DataError as exc:
            if on_bad_frame == "raise":
                raise
            skipped.append(SkippedFrame(name=image.name, reason=str(exc)))
            continue
        camera = rec.cameras[image.camera_id]
        observed = [(index_of[p.point3D_id], p.xy) for p in image.points2D if p.has_point3D()]
        images.append(
            ColmapImage(
                name=image.name,
                camera_id=image.camera_id,
                model=camera.model.name,
                width=camera.width,
                height=camera.height,
                params=np.asarray(camera.params, dtype=np.float64),
                cam_from_world=cam_from_world,
                point_index=np.array([i for i, _ in observed], dtype=np.int64),
                xy=np.array([xy for _, xy in observed], dtype=np.float64).reshape(-1, 2),
            )
        )
    if not images:
        what = "registered" if unregistered == rec.num_images() else "usable"
        raise DataError(
            names_file,
            f"the COLMAP model has no {what} images ({rec.num_images()} images, {unregistered} unregistered)",
        )
    return ColmapModel(
        path=model_dir,
        images=images,
        points_xyz=xyz,
        points_rgb=rgb,
        points_error=err,
        point_ids=point_ids,
        skipped=skipped,
        _cameras={cid: rec.cameras[cid] for cid in rec.cameras},
    )


def _is_registered(image) -> bool:
    has_pose = getattr(image, "has_pose", None)  # pycolmap >= 3.12; older: `registered`
    if has_pose is None:
        return bool(getattr(image, "registered", True))
    return bool(has_pose() if callable(has_pose) else has_pose)


def _cam_from_world(image):
    pose = image.cam_from_world  # a method in pycolmap 4.x, a property before
    return pose() if callable(pose) else pose


# --- the model with its images, as Views --------------------------------------------------------
@dataclass(kw_only=True)
class ColmapScene:
    """A COLMAP model loaded with its images.

    Fields:
        views: :class:`Views` of the kept images (float32, pinhole intrinsics of the images as
            loaded, i.e. after undistortion and resizing); names are the COLMAP image names.
        points_xyz ``(N, 3)`` float64, points_rgb ``(N, 3)`` uint8, points_error ``(N,)``: the sparse points.
        observations: per view, ``(point_index (M,), xy (M, 2))``: which points it sees and where,
            in the loaded image's pixel coordinates.
        camera_models: per view, the model's original camera model name.
        camera_sizes: per view, ``(H, W)`` of the original (distorted) image, as the model's camera says.
        undistortions: per view, the :class:`~equiperceiver.data.undistort.Undistortion` its image went
            through (None for a pinhole camera).
        skipped: images left out (unregistered in the model, bad data under ``on_bad_frame="skip"``,
            or image files in the folder that the model does not register).
    """

    views: Views
    points_xyz: np.ndarray
    points_rgb: np.ndarray
    points_error: np.ndarray
    observations: list[tuple[np.ndarray, np.ndarray]]
    camera_models: list[str]
    skipped: list[SkippedFrame]
    model_dir: Path
    image_dir: Path
    camera_sizes: list[tuple[int, int]] = field(default_factory=list)
    undistortions: list[Undistortion | None] = field(default_factory=list)

    def fit_depth(self, view: int, depth: np.ndarray, source: str | Path) -> np.ndarray:
        """A depth map aligned with view ``view``'s original image -> ``(H, W)`` aligned with its loaded
        image.

        ``depth (h, w)`` may have any size of the original image's aspect ratio (else a DataError naming
        ``source``); it is resized to the camera's size, undistorted like the image and resized to the
        loaded size, all nearest neighbour (no depth is blended across an edge)."""
        height, width = self.camera_sizes[view]
        h, w = depth.shape
        if abs(h / w - height / width) > 0.01 * height / width:
            raise DataError(
                source,
                f"depth map is {w}x{h} (WxH) but its image is {width}x{height}: the aspect ratios differ",
            )
        depth = resize_depth(depth, (height, width))
        undistortion = self.undistortions[view]
        if undistortion is not None:
            depth = undistortion.depth(depth)
        return resize_depth(depth, tuple(self.views.image_size))

    def visibility(self) -> torch.Tensor:
        """``(V, N)`` bool: which view observes which point."""
        out = torch.zeros(self.views.num_views, len(self.points_xyz), dtype=torch.bool)
        for v, (index, _) in enumerate(self.observations):
            out[v, torch.from_numpy(index)] = True
        return out

    def reprojection_errors(self) -> list[np.ndarray]:
        """Per view, ``(M,)`` pixel distances between each observation and its point projected with the view's
        camera."""
        out = []
        k_all = self.views.intrinsics.double().numpy()
        pose_all = self.views.cam_from_world.double().numpy()
        for v, (index, xy) in enumerate(self.observations):
            points_cam = transform_points(self.points_xyz[index], pose_all[v])
            proj = project(points_cam, k_all[v])
            out.append(np.linalg.norm(proj[:, :2] / proj[:, 2:3] - xy, axis=1))
        return out

    def source(self):
        """This scene as a view source for :class:`equiperceiver.data.pairs.PairDataset`."""
        from equiperceiver.data.pairs import ViewsSource

        return ViewsSource(self.views)


def load_colmap(
    model_dir: str | Path,
    image_dir: str | Path,
    *,
    distortion: Literal["undistort", "refuse"] = "undistort",
    max_image_side: int | None = None,
    on_bad_frame: OnBadFrame = "raise",
) -> ColmapScene:
    """Read a COLMAP model and its images into :class:`ColmapScene` (views + sparse points + visibility).

    Args:
        model_dir: the model folder (e.g. ``sparse/0``), binary or text.
        image_dir: the folder the model's image names are relative to.
        distortion: what to do with distorted camera models (see the module docstring).
        max_image_side: shrink images (and intrinsics and observations) so the longer side is at most this.
        on_bad_frame: ``"raise"`` a :class:`DataError` on a bad image (missing or unreadable file,
            size not the camera's, bad pose or camera), or ``"skip"`` it and report it in ``skipped``.
    """
    check_on_bad_frame(on_bad_frame)
    if distortion not in ("undistort", "refuse"):
        raise ValueError(f"distortion: expected 'undistort' or 'refuse', got {distortion!r}")
    model = _read_model(model_dir, on_bad_frame=on_bad_frame)
    image_dir = require_dir(image_dir, "image folder")
    cameras_file = _model_file(model.path, "cameras")
    skipped = list(model.skipped)
    undistortions: dict[int, Undistortion | None] = {}  # camera_id -> its undistortion (None: pinhole)
    refusals: dict[int, str] = {}  # camera_id -> why it cannot be used

    def undistortion_of(camera_id: int):
        if camera_id not in undistortions and camera_id not in refusals:
            camera = model._cameras[camera_id]
            if camera.model.name in PINHOLE_MODELS or acts_as_pinhole(camera):
                undistortions[camera_id] = None
            elif distortion == "refuse":
                refusals[camera_id] = (
                    f"uses the distorted model {camera.model.name}: refused (distortion='refuse'); "
                    "use distortion='undistort'"
                )
            else:
                try:
                    undistortions[camera_id] = Undistortion(camera)
                except ValueError as exc:
                    refusals[camera_id] = (
                        f"uses the camera model {camera.model.name}, which pycolmap cannot "
                        f"undistort to PINHOLE ({exc})"
                    )
        if camera_id in refusals:
            return refusals[camera_id]
        return undistortions[camera_id]

    images, intrinsics, poses, observations, models, names, camera_sizes, used = (
        [],
        [],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    for image in model.images:
        path = image_dir / image.name
        try:
            undistortion = undistortion_of(image.camera_id)
            if isinstance(undistortion, str):
                raise DataError(cameras_file, f"camera {image.camera_id} of {image.name} {undistortion}")
            hw = image_size(path)
            if hw != (image.height, image.width):
                raise DataError(
                    path,
                    f"image is {hw[1]}x{hw[0]} (WxH) but its camera {image.camera_id} in "
                    f"{cameras_file.name} is {image.width}x{image.height}",
                )
            rgb = read_rgb(path)
            xy = image.xy
            if undistortion is not None:
                rgb = undistortion.image(rgb)
                k = undistortion.intrinsics
                xy = undistortion.points(xy)
            else:
                k = np.asarray(model._cameras[image.camera_id].calibration_matrix(), dtype=np.float64)
            k = check_intrinsics_matrix(k, source=cameras_file)
            h, w = rgb.shape[:2]
            size = fit_size(h, w, max_image_side)
            if size != (h, w):
                sx, sy = size[1] / w, size[0] / h
                rgb, k, xy = resize_rgb(rgb, size), scale_intrinsics(k, sx, sy), xy * [sx, sy]
        except DataError as exc:
            if on_bad_frame == "raise":
                raise
            skipped.append(SkippedFrame(name=image.name, reason=str(exc)))
            continue
        images.append(rgb)
        intrinsics.append(k)
        poses.append(image.cam_from_world)
        observations.append((image.point_index, xy))
        models.append(image.model)
        names.append(image.name)
        camera_sizes.append((image.height, image.width))
        used.append(undistortion)
    if not images:
        raise DataError(
            model.path,
            f"no usable image: all {len(model.images)} registered images were skipped "
            f"({skipped[0].reason if skipped else ''})",
        )

    registered = {im.name for im in model.images} | {s.name for s in model.skipped}
    for path in sorted(p for p in image_dir.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
        name = path.relative_to(image_dir).as_posix()
        if name not in registered:
            skipped.append(SkippedFrame(name=name, reason=f"{path}: not registered in the COLMAP model"))
    report_skipped(model.path, skipped, len(images) + len(skipped), what="images")
    undistorted = list({id(u): u for u in used if u is not None}.values())
    if undistorted:
        print(
            f"{cameras_file}: undistorting {', '.join(u.describe() for u in undistorted)} with pycolmap",
            file=sys.stderr,
        )

    sizes = {im.shape[:2] for im in images}
    if len(sizes) > 1:
        raise DataError(
            model.path,
            f"images of different sizes {sorted(sizes)} cannot share one Views; "
            "pass max_image_side or load a single-camera model",
        )
    views = Views(
        images=torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0,
        intrinsics=torch.from_numpy(np.stack(intrinsics)).float(),
        cam_from_world=torch.from_numpy(np.stack(poses)).float(),
        names=names,
    )
    return ColmapScene(
        views=views,
        points_xyz=model.points_xyz,
        points_rgb=model.points_rgb,
        points_error=model.points_error,
        observations=observations,
        camera_models=models,
        skipped=skipped,
        model_dir=model.path,
        image_dir=image_dir,
        camera_sizes=camera_sizes,
        undistortions=used,
    )


# --- structure from motion ----------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class SfmOptions:
    """Settings of :func:`run_sfm`.

    Fields:
        matcher: ``"exhaustive"`` (every pair; up to a few hundred images) or ``"sequential"``
            (each image with its ``sequential_overlap`` successors in name order; videos).
        camera_model: COLMAP model to estimate (e.g. ``SIMPLE_RADIAL``, ``PINHOLE``).
        camera_params: known parameters in COLMAP order (then kept fixed); None = estimate them.
        single_camera: one camera shared by all images.
        max_num_features: SIFT features per image.
        num_threads: -1 = all cores.
        seed: pycolmap's random seed (results still vary slightly between runs).
        write_text: also write the text format beside the binary one.
    """

    matcher: Literal["exhaustive", "sequential"] = "exhaustive"
    camera_model: str = "SIMPLE_RADIAL"
    camera_params: tuple[float, ...] | None = None
    single_camera: bool = True
    max_num_features: int = 8192
    sequential_overlap: int = 10
    num_threads: int = -1
    seed: int = 0
    write_text: bool = False


@dataclass(kw_only=True)
class SfmResult:
    """What :func:`run_sfm` made: ``model_dirs`` largest model first (``sparse/0``), the image names of the
    largest."""

    database: Path
    model_dirs: list[Path]
    num_images: int
    registered: list[str]
    num_points: int


def run_sfm(
    image_dir: str | Path,
    out_dir: str | Path,
    *,
    options: SfmOptions = SfmOptions(),
    progress: bool = True,
    verbose: bool = False,
    overwrite: bool = False,
) -> SfmResult:
    """COLMAP SfM on the CPU: writes ``out_dir/database.db`` and ``out_dir/sparse/<k>/`` (``0`` = largest
    model).

    Raises :class:`DataError` when the image folder is missing or empty, or when no model could be
    reconstructed.
    """
    from tqdm import tqdm

    pycolmap = _pycolmap()
    image_dir = require_dir(image_dir, "image folder")
    names = sorted(
        p.relative_to(image_dir).as_posix()
        for p in image_dir.rglob("*")
        if p.suffix.lower() in IMAGE_SUFFIXES
    )
    if len(names) < 2:
        raise DataError(
            image_dir, f"SfM needs at least 2 images ({', '.join(IMAGE_SUFFIXES)}), found {len(names)}"
        )
    if options.matcher not in ("exhaustive", "sequential"):
        raise ValueError(f"matcher: expected 'exhaustive' or 'sequential', got {options.matcher!r}")
    unreadable = []
    for name in names:  # COLMAP skips unreadable files silently and then blames the matches
        try:
            read_rgb(image_dir / name)
        except DataError as exc:
            unreadable.append(f"{name} ({exc.problem})")
    if unreadable:
        raise DataError(
            image_dir,
            f"{len(unreadable)} of {len(names)} images are unreadable: "
            + "; ".join(unreadable[:5])
            + ("; ..." if len(unreadable) > 5 else ""),
        )
    out_dir = Path(out_dir)
    database = out_dir / "database.db"
    sparse = out_dir / "sparse"
    if (database.exists() or sparse.exists()) and not overwrite:
        raise DataError(
            out_dir, "already holds database.db or sparse/; pass overwrite=True (--overwrite) to replace them"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    database.unlink(missing_ok=True)
    shutil.rmtree(sparse, ignore_errors=True)

    log_level = pycolmap.logging.minloglevel
    if not verbose:
        pycolmap.logging.minloglevel = 2  # errors only: our progress bars report the stages
    pycolmap.set_random_seed(options.seed)
    try:
        reader = pycolmap.ImageReaderOptions(camera_model=options.camera_model)
        if options.camera_params is not None:
            reader.camera_params = ",".join(f"{p:.10g}" for p in options.camera_params)
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = options.max_num_features
        extraction.num_threads = options.num_threads
        stages = tqdm(total=3, desc="sfm", unit="stage", disable=not progress)
        stages.set_postfix_str(f"extracting SIFT from {len(names)} images")
        pycolmap.extract_features(
            database,
            image_dir,
            image_names=names,
            camera_mode=pycolmap.CameraMode.SINGLE if options.single_camera else pycolmap.CameraMode.AUTO,
            reader_options=reader,
            extraction_options=extraction,
            device=pycolmap.Device.cpu,
        )
        stages.update()
        stages.set_postfix_str(f"{options.matcher} matching")
        if options.matcher == "exhaustive":
            pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
        else:
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = options.sequential_overlap
            pycolmap.match_sequential(database, pairing_options=pairing, device=pycolmap.Device.cpu)
        stages.update()
        stages.set_postfix_str("incremental mapping")
        mapping = pycolmap.IncrementalPipelineOptions()
        mapping.num_threads = options.num_threads
        mapping.random_seed = options.seed
        if options.camera_params is not None:
            mapping.ba_refine_focal_length = False
            mapping.ba_refine_extra_params = False
            mapping.ba_refine_principal_point = False
        registered_bar = tqdm(
            total=len(names), desc="registered", unit="image", leave=False, disable=not progress
        )
        with tempfile.TemporaryDirectory(dir=out_dir, prefix=".mapping-") as scratch:
            reconstructions = pycolmap.incremental_mapping(
                database,
                image_dir,
                scratch,
                options=mapping,
                initial_image_pair_callback=lambda: registered_bar.update(2),
                next_image_callback=lambda: registered_bar.update(),
            )
        registered_bar.close()
        stages.update()
        stages.close()
    finally:
        pycolmap.logging.minloglevel = log_level
    models = sorted(reconstructions.values(), key=lambda r: r.num_reg_images(), reverse=True)
    if not models or models[0].num_reg_images() == 0:
        raise DataError(
            image_dir,
            f"SfM reconstructed no model from {len(names)} images (too few matches: "
            "textureless images, too little overlap, or too wide baselines)",
        )
    model_dirs = []
    for rank, rec in enumerate(models):
        model_dir = sparse / str(rank)
        model_dir.mkdir(parents=True)
        rec.write(model_dir)
        if options.write_text:
            rec.write_text(model_dir)
        model_dirs.append(model_dir)
    largest = models[0]
    registered = sorted(im.name for im in largest.images.values() if _is_registered(im))
    return SfmResult(
        database=database,
        model_dirs=model_dirs,
        num_images=len(names),
        registered=registered,
        num_points=largest.num_points3D(),
    )

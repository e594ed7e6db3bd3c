"""Camera sets for synthetic scenes: a wide-baseline stereo pair looking at a common target, plus extra views.

A set is drawn around a *target*, a random surface point (on an object three times out of four):
view 0 stands ``target_distance`` away and looks at it, view 1 stands ``baseline`` away from view 0
and looks at the same point, both with a small look-at jitter and roll. A draw is kept only if the
pair's relative rotation is in ``rotation_range_deg`` and at least ``min_overlap`` of view 0's pixels
are seen, unoccluded, by view 1 (:func:`covisibility`, measured on a low-resolution render) and every view
sees at least ``min_visible_parts`` distinct surfaces (no close-ups of a bare wall). Extra views (for
novel-view tasks) are drawn the same way, farther from view 0, with their own overlap floor. Cameras keep
``min_clearance`` from every surface and always see the target.

Handheld-photo variety (off unless configured): one camera per set (both views share ``K``) with a field
of view drawn from ``hfov_range_deg`` along the sensor's long side (horizontal in landscape), a sensor
aspect from ``sensor_aspects`` (sometimes portrait) squeezed into the ``H x W`` image as a resized photo
is (``fx / fy = (W / H) / aspect``), a jittered principal point; a pitch range for the optical axis;
close-up sets (``close_fraction``) looking at an object from ``close_distance_range``; per-view
exposure and per-set vignetting for the renderer.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from equiperceiver.data.synthetic.render import Renderer
from equiperceiver.geometry.camera_arrays import backproject, invert_pose, transform_points


@dataclass(frozen=True, kw_only=True)
class CameraSamplingConfig:
    """Constraints of a camera set (lengths in metres, angles in degrees)."""

    baseline_range: tuple[float, float] = (0.2, 0.7)
    rotation_range_deg: tuple[float, float] = (4.0, 30.0)
    min_overlap: float = 0.5
    target_distance_range: tuple[float, float] = (1.2, 3.5)
    height_range: tuple[float, float] = (0.5, 2.2)
    min_clearance: float = 0.25
    look_jitter: float = 0.2
    max_roll_deg: float = 8.0
    extra_baseline_range: tuple[float, float] = (0.4, 1.5)
    extra_min_overlap: float = 0.3
    min_visible_parts: int = 2
    max_tries: int = 2000
    hfov_range_deg: tuple[float, float] | None = None
    sensor_aspects: tuple[float, ...] = ()
    portrait_probability: float = 0.0
    principal_point_jitter: float = 0.0
    pitch_range_deg: tuple[float, float] | None = None
    close_fraction: float = 0.0
    close_distance_range: tuple[float, float] = (0.5, 1.5)
    exposure_jitter: float = 0.0
    vignetting_range: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.hfov_range_deg is not None and not 0 < self.hfov_range_deg[0] <= self.hfov_range_deg[1] < 180:
            raise ValueError(
                f"CameraSamplingConfig.hfov_range_deg: expected 0 < lo <= hi < 180, got {self.hfov_range_deg}"
            )
        if any(a <= 0 for a in self.sensor_aspects):
            raise ValueError(
                "CameraSamplingConfig.sensor_aspects: expected positive width/height ratios, got "
                f"{self.sensor_aspects}"
            )
        if (
            self.pitch_range_deg is not None
            and not -90 <= self.pitch_range_deg[0] <= self.pitch_range_deg[1] <= 90
        ):
            raise ValueError(
                "CameraSamplingConfig.pitch_range_deg: expected -90 <= lo <= hi <= 90, got "
                f"{self.pitch_range_deg}"
            )
        for name in ("portrait_probability", "close_fraction", "exposure_jitter", "principal_point_jitter"):
            if not 0 <= getattr(self, name) < 1 or (
                name == "principal_point_jitter" and getattr(self, name) > 0.25
            ):
                raise ValueError(
                    f"CameraSamplingConfig.{name}: expected a share in [0, 1), got {getattr(self, name)}"
                )
        if not 0 <= self.vignetting_range[0] <= self.vignetting_range[1] < 1:
            raise ValueError(
                "CameraSamplingConfig.vignetting_range: expected 0 <= lo <= hi < 1, got "
                f"{self.vignetting_range}"
            )
        if not 0 < self.close_distance_range[0] <= self.close_distance_range[1]:
            raise ValueError(
                "CameraSamplingConfig.close_distance_range: expected 0 < lo <= hi, got "
                f"{self.close_distance_range}"
            )
        for name in (
            "baseline_range",
            "rotation_range_deg",
            "target_distance_range",
            "height_range",
            "extra_baseline_range",
        ):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"CameraSamplingConfig.{name}: expected 0 <= lo <= hi, got {(lo, hi)}")
        if not 0 <= self.min_overlap <= 1 or not 0 <= self.extra_min_overlap <= 1:
            raise ValueError("CameraSamplingConfig: overlaps must lie in [0, 1]")


@dataclass(kw_only=True)
class CameraSet:
    """Cameras of one sample: view 0 and 1 are the stereo pair, views 2.. the extra views.

    Fields:
        intrinsics: ``(V, 3, 3)``; cam_from_world: ``(V, 4, 4)``; target: ``(3,)`` the common look-at point;
        overlap: ``(V,)`` :func:`covisibility` of view 0 in each view (1 for view 0 itself).
        exposure: ``(V,)`` light multiplier per view (None: 1); vignetting: corner darkening of the camera.
        hfov_deg, sensor_aspect: the camera's field of view (long side) and sensor width/height, when drawn.
    """

    intrinsics: np.ndarray
    cam_from_world: np.ndarray
    target: np.ndarray
    overlap: np.ndarray
    exposure: np.ndarray | None = None
    vignetting: float = 0.0
    hfov_deg: float | None = None
    sensor_aspect: float | None = None


class SamplingError(RuntimeError):
    """No camera set met the constraints within ``max_tries`` draws (the message counts the failures)."""


def pinhole_intrinsics(*, height: int, width: int, hfov_deg: float) -> np.ndarray:
    """``K (3, 3)`` with square pixels, the given horizontal field of view and the principal point at the
    image centre."""
    if not 0 < hfov_deg < 180:
        raise ValueError(f"hfov_deg: expected 0 < hfov < 180, got {hfov_deg}")
    focal = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])


def photo_intrinsics(
    *,
    height: int,
    width: int,
    fov_deg: float,
    sensor_aspect: float,
    principal_offset: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """``K (3, 3)`` of a photo with square pixels, sensor ``width / height = sensor_aspect`` and field of view
    ``fov_deg`` along its long side, resized to ``height x width`` (so
    ``fx / fy = (width / height) / sensor_aspect``).

    ``principal_offset`` shifts the principal point from the centre by that share of ``(width, height)``.
    """
    if not 0 < fov_deg < 180 or sensor_aspect <= 0:
        raise ValueError(
            f"fov_deg: expected 0 < fov < 180 and a positive aspect, got {fov_deg}, {sensor_aspect}"
        )
    half = np.tan(np.radians(fov_deg) / 2)
    if sensor_aspect >= 1:  # landscape: the long side is horizontal
        fx = 0.5 * width / half
        fy = fx * sensor_aspect * height / width
    else:
        fy = 0.5 * height / half
        fx = fy * (width / height) / sensor_aspect
    cx, cy = width * (0.5 + principal_offset[0]), height * (0.5 + principal_offset[1])
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sample_intrinsics(
    *, height: int, width: int, config: CameraSamplingConfig, rng: np.random.Generator
) -> tuple[np.ndarray, float, float]:
    """Draw one handheld camera: ``(K (3, 3), fov_deg along the long side, sensor aspect width / height)``."""
    fov = float(rng.uniform(*config.hfov_range_deg))
    aspect = (
        float(config.sensor_aspects[rng.integers(len(config.sensor_aspects))])
        if config.sensor_aspects
        else width / height
    )
    if config.portrait_probability > 0 and rng.uniform() < config.portrait_probability:
        aspect = 1.0 / aspect
    j = config.principal_point_jitter
    offset = tuple(rng.uniform(-j, j, size=2)) if j > 0 else (0.0, 0.0)
    return (
        photo_intrinsics(
            height=height, width=width, fov_deg=fov, sensor_aspect=aspect, principal_offset=offset
        ),
        fov,
        aspect,
    )


def pitch_deg(cam_from_world: np.ndarray) -> float:
    """Elevation (degrees) of a camera's optical axis above the horizontal (world z up)."""
    return float(np.degrees(np.arcsin(np.clip(cam_from_world[2, 2], -1.0, 1.0))))


def look_at(eye: np.ndarray, target: np.ndarray, *, up=(0.0, 0.0, 1.0), roll_deg: float = 0.0) -> np.ndarray:
    """``cam_from_world (4, 4)`` of a camera at ``eye`` whose optical axis (+z) points at ``target``.

    The image's down axis (+y) follows ``-up`` as closely as possible, then the camera rolls by
    ``roll_deg`` about its optical axis.
    """
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(-np.asarray(up, float), forward)
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down: any right vector will do
        right = np.cross([0.0, 1.0, 0.0], forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    roll = np.radians(roll_deg)
    right, down = np.cos(roll) * right + np.sin(roll) * down, -np.sin(roll) * right + np.cos(roll) * down
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.stack([right, down, forward], axis=1)
    world_from_cam[:3, 3] = eye
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = world_from_cam[:3, :3].T
    cam_from_world[:3, 3] = -world_from_cam[:3, :3].T @ np.asarray(eye, float)
    return cam_from_world


def relative_rotation_deg(cam_from_world_a: np.ndarray, cam_from_world_b: np.ndarray) -> float:
    """Angle (degrees) of the rotation between two cameras' orientations."""
    relative = cam_from_world_b[:3, :3] @ cam_from_world_a[:3, :3].T
    return float(np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0))))


def covisibility(
    renderer: Renderer,
    *,
    intrinsics: np.ndarray,
    cam_from_world_a: np.ndarray,
    cam_from_world_b: np.ndarray,
    height: int,
    width: int,
    size: tuple[int, int] = (24, 32),
    depth_tolerance: float = 0.03,
) -> float:
    """Share of view a's pixels whose surface point is inside view b's image and not occluded there.

    Both views are rendered (geometry only) at ``size = (h, w)``; a point counts as seen by b when it
    projects inside b's image in front of b and its z in b agrees with b's depth to
    ``depth_tolerance`` (relative).
    """
    h, w = size
    k_small = np.diag([w / width, h / height, 1.0]) @ intrinsics
    a = renderer.render(intrinsics=k_small, cam_from_world=cam_from_world_a, height=h, width=w, shade=False)
    b = renderer.render(intrinsics=k_small, cam_from_world=cam_from_world_b, height=h, width=w, shade=False)
    return _covisibility(a, b, k_small, cam_from_world_a, cam_from_world_b, depth_tolerance)


def _covisibility(a, b, k_small, cam_from_world_a, cam_from_world_b, depth_tolerance: float = 0.03) -> float:
    h, w = a.depth.shape
    if not a.mask.any():
        return 0.0
    v, u = np.nonzero(a.mask)
    z = a.depth[v, u]
    pix = np.stack([u + 0.5, v + 0.5, np.ones_like(z)], axis=1)
    points_a = backproject(pix, k_small, z)
    points_b = transform_points(points_a, cam_from_world_b @ invert_pose(cam_from_world_a))
    zb = points_b[:, 2]
    in_front = zb > 1e-6
    proj = points_b[in_front] @ k_small.T
    ub, vb = proj[:, 0] / proj[:, 2], proj[:, 1] / proj[:, 2]
    inside = (ub >= 0) & (ub < w) & (vb >= 0) & (vb < h)
    seen = np.zeros(len(z), dtype=bool)
    idx = np.flatnonzero(in_front)[inside]
    depth_b = b.depth[vb[inside].astype(int), ub[inside].astype(int)]
    seen[idx] = np.abs(depth_b - zb[idx]) <= depth_tolerance * zb[idx]
    return float(seen.sum() / a.mask.size)


def sample_camera_set(
    renderer: Renderer,
    *,
    intrinsics: np.ndarray,
    height: int,
    width: int,
    num_extra: int = 0,
    config: CameraSamplingConfig = CameraSamplingConfig(),
    rng: np.random.Generator,
) -> CameraSet:
    """Draw a stereo pair plus ``num_extra`` extra views meeting ``config``; deterministic given ``rng``'s
    state.

    With ``config.hfov_range_deg`` set, the camera (``K``) is drawn from ``rng`` and ``intrinsics`` is unused.
    Raises :class:`SamplingError` when ``config.max_tries`` draws all fail.
    """
    fov = aspect = None
    if config.hfov_range_deg is not None:
        intrinsics, fov, aspect = sample_intrinsics(height=height, width=width, config=config, rng=rng)
    sampler = _Sampler(renderer, intrinsics, height, width, config, rng)
    failures: Counter[str] = Counter()
    for _ in range(config.max_tries):
        close = config.close_fraction > 0 and rng.uniform() < config.close_fraction
        sampler.distance_range = config.close_distance_range if close else config.target_distance_range
        target = sampler.target(on_object=close)
        eye0 = sampler.eye_around(target, failures)
        if eye0 is None:
            continue
        view0 = sampler.orient(eye0, target)
        if not sampler.pitch_ok(view0):
            failures["pitch out of range"] += 1
            continue
        if sampler.low_res(view0) is None:
            failures["view sees too few surfaces"] += 1
            continue
        poses, overlaps = [view0], [1.0]
        spec = [(config.baseline_range, config.min_overlap, True)] + [
            (config.extra_baseline_range, config.extra_min_overlap, False)
        ] * num_extra
        for baseline_range, min_overlap, is_pair in spec:
            found = None
            for _ in range(20):
                pose, overlap = sampler.neighbour(
                    eye0, view0, target, baseline_range, min_overlap, is_pair, failures
                )
                if pose is not None:
                    found = (pose, overlap)
                    break
            if found is None:
                break
            poses.append(found[0])
            overlaps.append(found[1])
        if len(poses) == 2 + num_extra:
            j = config.exposure_jitter
            return CameraSet(
                intrinsics=np.repeat(intrinsics[None], len(poses), axis=0),
                cam_from_world=np.stack(poses),
                target=target,
                overlap=np.array(overlaps),
                exposure=rng.uniform(1 - j, 1 + j, size=len(poses)) if j > 0 else None,
                vignetting=float(rng.uniform(*config.vignetting_range))
                if config.vignetting_range[1] > 0
                else 0.0,
                hfov_deg=fov,
                sensor_aspect=aspect,
            )
    summary = ", ".join(f"{n} x {why}" for why, n in failures.most_common())
    raise SamplingError(
        f"no camera set met the constraints in {config.max_tries} draws ({summary}); relax {config}"
    )


class _Sampler:
    def __init__(self, renderer, intrinsics, height, width, config, rng):
        self.renderer, self.intrinsics, self.height, self.width = renderer, intrinsics, height, width
        self.config, self.rng = config, rng
        scene = renderer.scene
        self.scene = scene
        areas = scene.mesh.area_faces
        is_object = scene.face_part >= 6
        self.object_weights = np.where(is_object, areas, 0.0)
        self.room_weights = np.where(~is_object & (scene.face_part != 1), areas, 0.0)  # not the ceiling
        if getattr(scene, "outdoor", False):  # only the yard's ground tile and the facades facing it
            centroids = scene.mesh.triangles_center[:, :2]
            near = ((centroids >= scene.room_min[:2] - 2.0) & (centroids <= scene.room_max[:2] + 2.0)).all(-1)
            self.room_weights = np.where(near, self.room_weights, 0.0)
        self.distance_range = config.target_distance_range
        self.size = (24, 32)
        self.k_small = np.diag([self.size[1] / width, self.size[0] / height, 1.0]) @ intrinsics
        self._renders: dict[bytes, object] = {}

    def low_res(self, pose: np.ndarray):
        """Geometry-only render at 24x32 (a few are cached), or None if it sees too few surfaces."""
        key = pose.tobytes()
        if key not in self._renders:
            if len(self._renders) > 8:
                self._renders.clear()
            self._renders[key] = self.renderer.render(
                intrinsics=self.k_small,
                cam_from_world=pose,
                height=self.size[0],
                width=self.size[1],
                shade=False,
            )
        r = self._renders[key]
        return r if len(np.unique(r.part_ids[r.mask])) >= self.config.min_visible_parts else None

    def pitch_ok(self, pose: np.ndarray) -> bool:
        lo_hi = self.config.pitch_range_deg
        return lo_hi is None or lo_hi[0] <= pitch_deg(pose) <= lo_hi[1]

    def target(self, on_object: bool = False) -> np.ndarray:
        has_objects = self.object_weights.sum() > 0
        weights = (
            self.object_weights
            if has_objects and (on_object or self.rng.uniform() < 0.75)
            else self.room_weights
        )
        face = self.rng.choice(len(weights), p=weights / weights.sum())
        a, b = self.rng.uniform(size=2)
        if a + b > 1:
            a, b = 1 - a, 1 - b
        tri = self.scene.mesh.triangles[face]
        return tri[0] + a * (tri[1] - tri[0]) + b * (tri[2] - tri[0])

    def valid_eye(self, eye: np.ndarray, target: np.ndarray, failures: Counter) -> bool:
        c, scene = self.config, self.scene
        lo, hi = scene.room_min + c.min_clearance, scene.room_max - c.min_clearance
        if (eye < lo).any() or (eye > hi).any() or not c.height_range[0] <= eye[2] <= c.height_range[1]:
            failures["camera outside the room or height range"] += 1
            return False
        if self.renderer.distance_to_surface(eye[None])[0] < c.min_clearance:
            failures["camera too close to a surface"] += 1
            return False
        direction = target - eye
        distance = np.linalg.norm(direction)
        t_hit, _ = self.renderer.cast(eye[None], (direction / distance)[None])
        if t_hit[0] < distance - 0.02:
            failures["target occluded"] += 1
            return False
        return True

    def eye_around(self, target: np.ndarray, failures: Counter) -> np.ndarray | None:
        direction = self.rng.normal(size=3)
        direction[2] *= 0.5  # mostly horizontal views, like hand-held indoor capture
        eye = target + self.rng.uniform(*self.distance_range) * direction / np.linalg.norm(direction)
        return eye if self.valid_eye(eye, target, failures) else None

    def orient(self, eye: np.ndarray, target: np.ndarray) -> np.ndarray:
        jitter = self.rng.normal(size=3) * self.config.look_jitter / np.sqrt(3)
        roll = self.rng.uniform(-self.config.max_roll_deg, self.config.max_roll_deg)
        return look_at(eye, target + jitter, roll_deg=roll)

    def neighbour(self, eye0, view0, target, baseline_range, min_overlap, is_pair, failures):
        direction = self.rng.normal(size=3)
        direction[2] *= 0.5
        eye = eye0 + self.rng.uniform(*baseline_range) * direction / np.linalg.norm(direction)
        if np.linalg.norm(target - eye) < 0.5 * self.distance_range[0]:
            failures["camera too close to the target"] += 1
            return None, None
        if not self.valid_eye(eye, target, failures):
            return None, None
        pose = self.orient(eye, target)
        if not self.pitch_ok(pose):
            failures["pitch out of range"] += 1
            return None, None
        if is_pair:
            angle = relative_rotation_deg(view0, pose)
            lo, hi = self.config.rotation_range_deg
            if not lo <= angle <= hi:
                failures["relative rotation out of range"] += 1
                return None, None
        low_b = self.low_res(pose)
        if low_b is None:
            failures["view sees too few surfaces"] += 1
            return None, None
        overlap = _covisibility(self.low_res(view0), low_b, self.k_small, view0, pose)
        if overlap < min_overlap:
            failures["overlap too small"] += 1
            return None, None
        return pose, overlap

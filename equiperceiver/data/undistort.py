"""Undistorting a COLMAP camera to PINHOLE through pycolmap: images, depth maps and pixel coordinates.

pycolmap's ``undistort_camera`` picks the PINHOLE camera (the distorted camera's focal lengths; image
size and principal point so the undistorted image holds the valid pixels), for every perspective model
COLMAP has (radial, OpenCV, fisheye, FOV, thin-prism, division, ...); it refuses non-perspective ones
(e.g. ``EQUIRECTANGULAR``). ``undistort_image`` samples the image bilinearly where the distorted camera
sees the ray of each pinhole pixel centre. :meth:`Undistortion.depth` samples a depth map at the same
points, nearest neighbour, so no depth is blended across an edge; z-depth values stay as they are (both
cameras share centre and axes). Pixel centres are at ``(u + 0.5, v + 0.5)`` in both.
"""

from __future__ import annotations

import numpy as np

PINHOLE_TOLERANCE_PX = 1e-6  # a camera whose projection differs less than this from its K is used as it is


def _pycolmap():
    import pycolmap

    return pycolmap


def acts_as_pinhole(camera) -> bool:
    """True when the pycolmap ``camera`` projects like its calibration matrix (e.g. ``PINHOLE``, or a radial
    model with zero distortion; not ``FISHEYE``, whose equidistant projection has no extra parameters)."""
    k = np.asarray(camera.calibration_matrix(), dtype=np.float64)
    u, v = np.meshgrid(np.linspace(0, camera.width, 9), np.linspace(0, camera.height, 9))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    normalised = np.asarray(camera.cam_from_img(pixels), dtype=np.float64)
    pinhole = (pixels - k[:2, 2]) / np.diag(k)[:2]
    if not np.isfinite(normalised).all():
        return False
    return bool(np.abs((normalised - pinhole) * np.diag(k)[:2]).max() < PINHOLE_TOLERANCE_PX)


class Undistortion:
    """How images of one distorted pycolmap ``camera`` map onto its undistorted PINHOLE camera.

    Raises ``ValueError`` (pycolmap's reason) when pycolmap cannot undistort the model.
    Attributes: ``camera`` (distorted), ``pinhole`` (pycolmap PINHOLE camera), ``model`` (the distorted
    model's name), ``intrinsics`` ``(3, 3)`` of the pinhole camera, ``size`` ``(H, W)`` of the distorted
    images and ``pinhole_size`` ``(H', W')`` of the undistorted ones.
    """

    def __init__(self, camera):
        pycolmap = _pycolmap()
        self.camera = camera
        self.model = camera.model.name
        self._options = pycolmap.UndistortCameraOptions()
        try:
            self.pinhole = pycolmap.undistort_camera(self._options, camera)
        except Exception as exc:  # pycolmap raises ValueError with its check's message
            raise ValueError(str(exc).strip().splitlines()[0]) from None
        self.intrinsics = np.asarray(self.pinhole.calibration_matrix(), dtype=np.float64)
        self.size = (int(camera.height), int(camera.width))
        self.pinhole_size = (int(self.pinhole.height), int(self.pinhole.width))
        self._source = None

    def describe(self) -> str:
        h, w = self.size
        hp, wp = self.pinhole_size
        return f"camera {self.camera.camera_id} ({self.model} {w}x{h} -> PINHOLE {wp}x{hp})"

    def source_pixels(self) -> np.ndarray:
        """``(H', W', 2)`` float64: where each pinhole pixel centre's ray lands in the distorted image (pixel
        coordinates, centres at ``+0.5``); NaN where the distorted camera cannot see it."""
        if self._source is None:
            hp, wp = self.pinhole_size
            v, u = np.mgrid[0:hp, 0:wp]
            centres = np.stack([u.ravel() + 0.5, v.ravel() + 0.5], axis=1).astype(np.float64)
            rays = np.asarray(self.pinhole.cam_from_img(centres), dtype=np.float64)
            rays = np.concatenate([rays, np.ones((len(rays), 1))], axis=1)
            self._source = np.asarray(self.camera.img_from_cam(rays), dtype=np.float64).reshape(hp, wp, 2)
        return self._source

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 distorted image -> ``(H', W', 3)`` uint8 (pycolmap's bilinear undistorter; 0
        outside)."""
        pycolmap = _pycolmap()
        bitmap, _ = pycolmap.undistort_image(
            self._options, pycolmap.Bitmap.from_array(np.ascontiguousarray(rgb)), self.camera
        )
        hp, wp = self.pinhole_size
        return np.asarray(bitmap.to_array()).reshape(hp, wp, -1)[..., :3]

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """``(H, W)`` z-depth aligned with the distorted image -> ``(H', W')``, nearest neighbour; 0 where
        unknown."""
        h, w = self.size
        if depth.shape != (h, w):
            raise ValueError(f"depth map is {depth.shape[1]}x{depth.shape[0]} (WxH), the camera {w}x{h}")
        source = self.source_pixels()
        finite = np.isfinite(source).all(axis=-1)
        col = np.floor(np.where(finite, source[..., 0], -1.0)).astype(np.int64)
        row = np.floor(np.where(finite, source[..., 1], -1.0)).astype(np.int64)
        inside = finite & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        out = np.zeros(self.pinhole_size, dtype=depth.dtype)
        out[inside] = depth[row[inside], col[inside]]
        return out

    def points(self, xy: np.ndarray) -> np.ndarray:
        """``(M, 2)`` distorted pixel coordinates -> ``(M, 2)`` in the pinhole image."""
        if not len(xy):
            return np.zeros((0, 2))
        normalised = np.asarray(self.camera.cam_from_img(np.asarray(xy, dtype=np.float64)), dtype=np.float64)
        return normalised.reshape(-1, 2) @ self.intrinsics[:2, :2].T + self.intrinsics[:2, 2]

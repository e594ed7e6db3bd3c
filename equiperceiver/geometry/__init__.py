"""Camera geometry: per-pixel rays, SE(3) helpers and input validation.

Convention (used everywhere in the project, stated once here):

* Camera axes are OpenCV/COLMAP: x right, y down, z forward.
* Poses are 4x4 matrices acting on column vectors and are named by what they map:
  ``cam_from_world`` maps world points into the camera frame (``X_cam = R X_world + t``,
  COLMAP's stored pose); ``world_from_cam`` is its inverse. The camera centre is the translation
  column of ``world_from_cam``.
* Pixel ``(u, v)`` (column, row) covers ``[u, u+1) x [v, v+1)``; its centre is ``(u + 0.5, v + 0.5)``
  in the coordinates the intrinsics ``K`` act on (COLMAP's convention).
"""

from equiperceiver.geometry.cameras import (
    camera_centers,
    check_intrinsics,
    pixel_grid,
    pixel_rays,
    rays_from_pixels,
)
from equiperceiver.geometry.se3 import (
    apply_world_change,
    cam_from_world_in_new_world,
    check_rotation,
    invert_se3,
    make_se3,
    random_rotation,
    random_se3,
)

__all__ = [
    "apply_world_change",
    "cam_from_world_in_new_world",
    "camera_centers",
    "check_intrinsics",
    "check_rotation",
    "invert_se3",
    "make_se3",
    "pixel_grid",
    "pixel_rays",
    "random_rotation",
    "random_se3",
    "rays_from_pixels",
]

"""The plain tensor containers the data layer produces, the model consumes and tasks pass between them:
model inputs (:class:`Views`, posed images; :class:`PointCloud`) and queries (:class:`RayQueries`,
:class:`PointQueries`, :class:`FeatureQueries`, :class:`ImageQueries`). They sit below ``model/`` and
``data/`` and import only ``geometry/``.

Every query type has ``batch_size``, ``num_queries``, ``chunk(start, stop)``, ``with_world_change(g)``
and (except images) ``canonical(centre, frame)``: the query in EPIO's canonical frame (``R^T (x - t̄)``
for positions, ``R^T r`` for directions, unchanged for invariant features).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

from equiperceiver.geometry.cameras import camera_centers, check_intrinsics, pixel_grid, rays_from_pixels
from equiperceiver.geometry.se3 import cam_from_world_in_new_world, check_rotation, invert_se3


@dataclass
class Views:
    """A set of posed views; the leading dims ``(*batch, V)`` are shared by every field.

    Fields:
        images: ``(*batch, V, 3, H, W)`` float RGB in [0, 1].
        intrinsics: ``(*batch, V, 3, 3)`` pinhole ``K`` of the images at their stored resolution.
        cam_from_world: ``(*batch, V, 4, 4)`` world-to-camera rigid transforms (OpenCV axes).
        depth: optional ``(*batch, V, H, W)`` metric z-depth; 0 (or non-finite) where unknown.
        mask: optional ``(*batch, V, H, W)`` bool, True where ``depth`` is valid.
        names: optional list of per-view identifiers (file names), for messages and exports; for
            batched views (``images (B, V, 3, H, W)``) a list of ``B`` such lists.
        normals: optional ``(*batch, V, 3, H, W)`` unit surface normals in each view's CAMERA frame
            (OpenCV axes), 0 where unknown. Like z-depth they do not change under a world change.
    """

    images: torch.Tensor
    intrinsics: torch.Tensor
    cam_from_world: torch.Tensor
    depth: torch.Tensor | None = None
    mask: torch.Tensor | None = None
    names: list[str] | list[list[str]] | None = None
    normals: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.validate()

    # --- properties -------------------------------------------------------------------------
    @property
    def num_views(self) -> int:
        return self.images.shape[-4]

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return tuple(self.images.shape[-2:])

    @property
    def world_from_cam(self) -> torch.Tensor:
        """``(*batch, V, 4, 4)``."""
        return invert_se3(self.cam_from_world)

    # --- checks -------------------------------------------------------------------------------
    def validate(self, source: str = "Views") -> None:
        """Raise ``ValueError`` naming the field and what was expected when the views are inconsistent."""
        im = self.images
        if im.dim() < 4 or im.shape[-3] != 3:
            raise ValueError(f"{source}.images: expected (..., V, 3, H, W), got {tuple(im.shape)}")
        lead = im.shape[:-3]
        if self.intrinsics.shape != lead + (3, 3):
            raise ValueError(
                f"{source}.intrinsics: expected {tuple(lead) + (3, 3)}, got {tuple(self.intrinsics.shape)}"
            )
        if self.cam_from_world.shape != lead + (4, 4):
            raise ValueError(
                f"{source}.cam_from_world: expected {tuple(lead) + (4, 4)}, got "
                f"{tuple(self.cam_from_world.shape)}"
            )
        check_intrinsics(self.intrinsics, name=f"{source}.intrinsics")
        if not torch.isfinite(self.cam_from_world).all():
            raise ValueError(f"{source}.cam_from_world: expected finite poses, got non-finite entries")
        check_rotation(self.cam_from_world[..., :3, :3], name=f"{source}.cam_from_world rotation")
        for name in ("depth", "mask"):
            value = getattr(self, name)
            if value is not None and value.shape != lead + im.shape[-2:]:
                raise ValueError(
                    f"{source}.{name}: expected {tuple(lead) + tuple(im.shape[-2:])}, got "
                    f"{tuple(value.shape)}"
                )
        if self.normals is not None and self.normals.shape != im.shape:
            raise ValueError(f"{source}.normals: expected {tuple(im.shape)}, got {tuple(self.normals.shape)}")
        if self.names is not None:
            if im.dim() == 4 and len(self.names) != im.shape[-4]:
                raise ValueError(f"{source}.names: expected {im.shape[-4]} names, got {len(self.names)}")
            if im.dim() == 5 and (
                len(self.names) != im.shape[0] or any(len(row) != im.shape[1] for row in self.names)
            ):
                raise ValueError(f"{source}.names: expected {im.shape[0]} lists of {im.shape[1]} names")

    # --- transforms ---------------------------------------------------------------------------
    def to(self, *args, **kwargs) -> "Views":
        """Move/cast tensor fields (dtype casts apply to floating fields only)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, torch.Tensor):
                if value.is_floating_point():
                    value = value.to(*args, **kwargs)
                else:
                    value = value.to(device=kwargs.get("device", value.device))
            out[f.name] = value
        return Views(**out)

    def with_world_change(self, new_from_old: torch.Tensor) -> "Views":
        """The same views expressed in another world frame ``g = new_from_old`` (``(*batch, 4, 4)`` or
        ``(4, 4)``).

        Images, intrinsics and z-depth do not change; ``cam_from_world -> cam_from_world @ g^-1``.
        """
        return replace(
            self,
            cam_from_world=cam_from_world_in_new_world(
                self.cam_from_world, new_from_old.to(self.cam_from_world)
            ),
        )

    def select(self, index) -> "Views":
        """Views along the view axis: ``index`` is a list/tensor of view indices."""
        idx = torch.as_tensor(index, dtype=torch.long)
        names = self.names
        if names is not None:
            pick = idx.tolist()
            names = (
                [[row[i] for i in pick] for row in names]
                if self.images.dim() == 5
                else [names[i] for i in pick]
            )
        return Views(
            images=self.images.index_select(self.images.dim() - 4, idx),
            intrinsics=self.intrinsics.index_select(self.intrinsics.dim() - 3, idx),
            cam_from_world=self.cam_from_world.index_select(self.cam_from_world.dim() - 3, idx),
            depth=None if self.depth is None else self.depth.index_select(self.depth.dim() - 3, idx),
            mask=None if self.mask is None else self.mask.index_select(self.mask.dim() - 3, idx),
            names=names,
            normals=None if self.normals is None else self.normals.index_select(self.normals.dim() - 4, idx),
        )


@dataclass
class PointCloud:
    """Oriented (or plain) point clouds in the world frame; leading dims ``(*batch, N)``.

    Fields:
        points: ``(*batch, N, 3)`` positions (metres).
        normals: optional ``(*batch, N, 3)`` unit surface normals (rotate with the world, do not translate).
    """

    points: torch.Tensor
    normals: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.points.dim() < 2 or self.points.shape[-1] != 3:
            raise ValueError(f"PointCloud.points: expected (..., N, 3), got {tuple(self.points.shape)}")
        if not torch.isfinite(self.points).all():
            raise ValueError("PointCloud.points: expected finite values, got non-finite entries")
        if self.normals is not None and self.normals.shape != self.points.shape:
            raise ValueError(
                f"PointCloud.normals: expected {tuple(self.points.shape)} like the points, got "
                f"{tuple(self.normals.shape)}"
            )

    @property
    def num_points(self) -> int:
        return self.points.shape[-2]

    def to(self, *args, **kwargs) -> "PointCloud":
        return PointCloud(
            self.points.to(*args, **kwargs),
            None if self.normals is None else self.normals.to(*args, **kwargs),
        )

    def with_world_change(self, new_from_old: torch.Tensor) -> "PointCloud":
        """The same cloud in another world frame ``g`` (``(*batch, 4, 4)`` or ``(4, 4)``):
        ``p -> R_g p + t_g``, ``n -> R_g n``."""
        g = new_from_old.to(self.points)
        rot, trans = g[..., :3, :3], g[..., :3, 3]
        rot_t = rot.transpose(-1, -2)
        points = self.points @ rot_t + trans.unsqueeze(-2)
        normals = None if self.normals is None else self.normals @ rot_t
        return PointCloud(points, normals)

    def subset(self, index: torch.Tensor) -> "PointCloud":
        """Points ``index`` (a 1-D index over ``N``) of every cloud of the batch."""
        return PointCloud(
            self.points[..., index, :], None if self.normals is None else self.normals[..., index, :]
        )


@dataclass
class RayQueries:
    """Rays to decode, in the world frame.

    Fields:
        origins: ``(B, Q, 3)`` the centre of the camera each ray leaves from.
        directions: ``(B, Q, 3)`` unit directions.
    """

    origins: torch.Tensor
    directions: torch.Tensor

    def __post_init__(self) -> None:
        if (
            self.origins.shape != self.directions.shape
            or self.origins.dim() != 3
            or self.origins.shape[-1] != 3
        ):
            raise ValueError(
                f"RayQueries: expected origins and directions of one shape (B, Q, 3), got "
                f"{tuple(self.origins.shape)} and {tuple(self.directions.shape)}"
            )
        if not (torch.isfinite(self.origins).all() and torch.isfinite(self.directions).all()):
            raise ValueError("RayQueries: expected finite origins and directions, got non-finite values")

    @property
    def batch_size(self) -> int:
        return self.origins.shape[0]

    @property
    def num_queries(self) -> int:
        return self.origins.shape[1]

    def chunk(self, start: int, stop: int) -> "RayQueries":
        return RayQueries(self.origins[:, start:stop], self.directions[:, start:stop])

    def with_world_change(self, new_from_old: torch.Tensor) -> "RayQueries":
        """``new_from_old (B, 4, 4)`` or ``(4, 4)``: rotate directions, move origins."""
        g = new_from_old.to(self.origins)
        if g.dim() == 2:
            g = g.expand(self.origins.shape[0], 4, 4)
        rot, trans = g[:, :3, :3], g[:, :3, 3]
        return RayQueries(
            self.origins @ rot.transpose(1, 2) + trans[:, None], self.directions @ rot.transpose(1, 2)
        )

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "RayQueries":
        """``centre (B, 3)``, ``frame R (B, 3, 3)`` -> origins ``R^T (o - t̄)``, directions ``R^T r``."""
        return RayQueries(
            (self.origins - centre[:, None, :]) @ frame, self.directions @ frame
        )  # rows: x^T R = (R^T x)^T


def _as_batch_transform(new_from_old: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    g = new_from_old.to(like)
    return g.expand(like.shape[0], 4, 4) if g.dim() == 2 else g


@dataclass
class PointQueries:
    """3D points to decode (occupancy, signed distance), in the world frame: ``points (B, Q, 3)``."""

    points: torch.Tensor

    def __post_init__(self) -> None:
        if self.points.dim() != 3 or self.points.shape[-1] != 3:
            raise ValueError(f"PointQueries: expected points (B, Q, 3), got {tuple(self.points.shape)}")
        if not torch.isfinite(self.points).all():
            raise ValueError("PointQueries: expected finite points, got non-finite values")

    @property
    def batch_size(self) -> int:
        return self.points.shape[0]

    @property
    def num_queries(self) -> int:
        return self.points.shape[1]

    def chunk(self, start: int, stop: int) -> "PointQueries":
        return PointQueries(self.points[:, start:stop])

    def with_world_change(self, new_from_old: torch.Tensor) -> "PointQueries":
        """``new_from_old (B, 4, 4)`` or ``(4, 4)``: ``x -> R_g x + t_g``."""
        g = _as_batch_transform(new_from_old, self.points)
        return PointQueries(self.points @ g[:, :3, :3].transpose(1, 2) + g[:, None, :3, 3])

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "PointQueries":
        """``R^T (x - t̄)`` (the difference in float64: far from the origin it loses only the inputs'
        rounding)."""
        offsets = (self.points.double() - centre.double()[:, None, :]).to(self.points.dtype)
        return PointQueries(offsets @ frame)


@dataclass
class FeatureQueries:
    """Invariant queries: ``features (B, Q, C)`` that a world-frame change leaves as they are (e.g. the
    pooled backbone features of an image whose pose is unknown). ``canonical`` returns them unchanged.
    ``maps (B, Q, C, h, w)``: optional unit matching features of the query images (for correspondences)."""

    features: torch.Tensor
    maps: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.features.dim() != 3:
            raise ValueError(f"FeatureQueries: expected features (B, Q, C), got {tuple(self.features.shape)}")

    @property
    def batch_size(self) -> int:
        return self.features.shape[0]

    @property
    def num_queries(self) -> int:
        return self.features.shape[1]

    def chunk(self, start: int, stop: int) -> "FeatureQueries":
        maps = None if self.maps is None else self.maps[:, start:stop]
        return FeatureQueries(self.features[:, start:stop], maps)

    def with_world_change(self, new_from_old: torch.Tensor) -> "FeatureQueries":
        return self

    def canonical(self, centre: torch.Tensor, frame: torch.Tensor) -> "FeatureQueries":
        return self


@dataclass
class ImageQueries:
    """Images as queries: ``images (B, Q, 3, H, W)``, one query per image. :class:`PerceiverIO` turns them
    into :class:`FeatureQueries` with the encoder's own backbone (average-pooled to a small grid), so
    they carry image content only: no ray or pose. Needs a task whose ``queries`` are ImageQueries."""

    images: torch.Tensor

    def __post_init__(self) -> None:
        if self.images.dim() != 5 or self.images.shape[2] != 3:
            raise ValueError(f"ImageQueries: expected images (B, Q, 3, H, W), got {tuple(self.images.shape)}")

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    @property
    def num_queries(self) -> int:
        return self.images.shape[1]

    def with_world_change(self, new_from_old: torch.Tensor) -> "ImageQueries":
        return self


Queries = RayQueries | PointQueries | FeatureQueries | ImageQueries


def queries_for_cameras(
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    height: int,
    width: int,
    *,
    stride: int = 1,
    pixels: torch.Tensor | None = None,
) -> tuple[RayQueries, torch.Tensor]:
    """Rays of cameras ``(B, V, 3, 3)``, ``(B, V, 4, 4)`` for all (strided) pixels or given
    ``pixels (B, V, P, 2)``.

    Returns ``RayQueries`` with ``Q = V * P`` (view-major) and the pixel coordinates ``(B, V, P, 2)`` used.
    """
    b, v = intrinsics.shape[:2]
    if pixels is None:
        grid = pixel_grid(height, width, stride=stride, dtype=intrinsics.dtype, device=intrinsics.device)
        pixels = grid.reshape(1, 1, -1, 2).expand(b, v, -1, 2)
    directions = rays_from_pixels(pixels, intrinsics, cam_from_world)  # (B, V, P, 3)
    origins = camera_centers(cam_from_world)[:, :, None, :].expand_as(directions)
    return RayQueries(origins.reshape(b, -1, 3), directions.reshape(b, -1, 3)), pixels

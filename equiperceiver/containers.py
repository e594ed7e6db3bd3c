"""The one view/camera structure every data source produces and every task consumes."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

from equiperceiver.geometry.cameras import check_intrinsics
from equiperceiver.geometry.se3 import apply_world_change, check_rotation, invert_se3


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
            raise ValueError(f"{source}.intrinsics: expected {tuple(lead) + (3, 3)}, got {tuple(self.intrinsics.shape)}")
        if self.cam_from_world.shape != lead + (4, 4):
            raise ValueError(
                f"{source}.cam_from_world: expected {tuple(lead) + (4, 4)}, got {tuple(self.cam_from_world.shape)}"
            )
        check_intrinsics(self.intrinsics, name=f"{source}.intrinsics")
        if not torch.isfinite(self.cam_from_world).all():
            raise ValueError(f"{source}.cam_from_world: expected finite poses, got non-finite entries")
        check_rotation(self.cam_from_world[..., :3, :3], name=f"{source}.cam_from_world rotation")
        for name in ("depth", "mask"):
            value = getattr(self, name)
            if value is not None and value.shape != lead + im.shape[-2:]:
                raise ValueError(f"{source}.{name}: expected {tuple(lead) + tuple(im.shape[-2:])}, got {tuple(value.shape)}")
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
        """The same views expressed in another world frame ``g = new_from_old`` (``(*batch, 4, 4)`` or ``(4, 4)``).

        Images, intrinsics and z-depth do not change; ``cam_from_world -> cam_from_world @ g^-1``.
        """
        world_from_cam = apply_world_change(self.world_from_cam, new_from_old.to(self.cam_from_world))
        return replace(self, cam_from_world=invert_se3(world_from_cam))

    def select(self, index) -> "Views":
        """Views along the view axis: ``index`` is a list/tensor of view indices."""
        idx = torch.as_tensor(index, dtype=torch.long)
        names = self.names
        if names is not None:
            pick = idx.tolist()
            names = [[row[i] for i in pick] for row in names] if self.images.dim() == 5 else [names[i] for i in pick]
        return Views(
            images=self.images.index_select(self.images.dim() - 4, idx),
            intrinsics=self.intrinsics.index_select(self.intrinsics.dim() - 3, idx),
            cam_from_world=self.cam_from_world.index_select(self.cam_from_world.dim() - 3, idx),
            depth=None if self.depth is None else self.depth.index_select(self.depth.dim() - 3, idx),
            mask=None if self.mask is None else self.mask.index_select(self.mask.dim() - 3, idx),
            names=names,
            normals=None if self.normals is None else self.normals.index_select(self.normals.dim() - 4, idx),
        )

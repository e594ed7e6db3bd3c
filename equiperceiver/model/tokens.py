"""Per-pixel encoder tokens: backbone features plus the rays and camera centres they were seen from."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange

from equiperceiver.geometry.cameras import pixel_rays
from equiperceiver.model.backbone import EfficientNetLiteFeatures, ProjectedFeatures


@dataclass
class PixelTokens:
    """Flattened over views and pixels (view-major, ``M = V * h * w``).

    Fields: ``features (B, M, C)`` invariant image features; ``rays (B, M, 3)`` world unit rays;
    ``origins (B, M, 3)`` camera centre of each token; ``centres (B, V, 3)`` per view; ``views (M,)`` the view
    of each token (``origins[:, i] == centres[:, views[i]]``).
    """

    features: torch.Tensor
    rays: torch.Tensor
    origins: torch.Tensor
    centres: torch.Tensor
    views: torch.Tensor

    def subset(self, index: torch.Tensor) -> "PixelTokens":
        return PixelTokens(
            self.features[:, index],
            self.rays[:, index],
            self.origins[:, index],
            self.centres,
            self.views[index],
        )


def check_inputs(images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor) -> None:
    if images.dim() != 5 or images.shape[2] != 3:
        raise ValueError(f"images: expected (B, V, 3, H, W), got {tuple(images.shape)}")
    b, v = images.shape[:2]
    if intrinsics.shape != (b, v, 3, 3):
        raise ValueError(
            f"intrinsics: expected (B, V, 3, 3) = {(b, v, 3, 3)} to match {v} images, got "
            f"{tuple(intrinsics.shape)}"
        )
    if cam_from_world.shape != (b, v, 4, 4):
        raise ValueError(
            f"cam_from_world: expected (B, V, 4, 4) = {(b, v, 4, 4)} to match {v} images, got "
            f"{tuple(cam_from_world.shape)}"
        )


def backbone_maps(backbone, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``images (B, V, 3, H, W)`` -> token maps ``(B*V, C, h, w)`` and the backbone's own maps before any
    learned projection ``(B*V, C_raw, h, w)`` (the same tensor without one)."""
    flat = images.flatten(0, 1)
    if isinstance(backbone, ProjectedFeatures):
        raw = backbone.inner(flat)
        return backbone.proj(raw), raw
    maps = backbone(flat)
    return maps, maps


def pixel_tokens(
    maps: torch.Tensor,
    images: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_from_world: torch.Tensor,
    *,
    stride: int,
) -> PixelTokens:
    """Backbone ``maps (B*V, C, H/stride, W/stride)`` of ``images (B, V, 3, H, W)`` (checked by the caller
    with :func:`check_inputs`), ``intrinsics (B, V, 3, 3)``, ``cam_from_world (B, V, 4, 4)`` -> tokens."""
    b, v, _, h, w = images.shape
    feats = rearrange(maps, "(b v) c y x -> b (v y x) c", b=b, v=v)
    rays, centres = pixel_rays(intrinsics, cam_from_world, h, w, stride=stride)  # (B, V, h', w', 3)
    origins = centres[:, :, None, None, :].expand_as(rays)
    return PixelTokens(
        features=feats,
        rays=rays.reshape(b, -1, 3),
        origins=origins.reshape(b, -1, 3),
        centres=centres,
        views=torch.arange(v, device=rays.device).repeat_interleave(rays.shape[2] * rays.shape[3]),
    )


def image_query_dim(cfg) -> int:
    """Width of one image query: ``C0 * query_pool^2`` (``cfg``: a ModelConfig)."""
    return backbone_channels(cfg.backbone) * cfg.decoder.query_pool**2


def backbone_channels(cfg) -> int:
    """Channels of the token maps of a :class:`~equiperceiver.model.config.BackboneConfig`."""
    if cfg.project:
        return cfg.project
    return sum(EfficientNetLiteFeatures.channels) if cfg.kind == "efficientnet_lite0" else sum(cfg.widths)


def image_query_features(backbone, images: torch.Tensor, *, pool: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``images (B, Q, 3, H, W)`` -> invariant ``(B, Q, C0 * pool^2)``: backbone features average-pooled to a
    ``pool x pool`` grid (keeping coarse layout), flattened; no ray or pose enters. Also the backbone's raw
    maps ``(B*Q, C_raw, h, w)`` (:func:`backbone_maps`), which image correspondences read: one backbone
    pass."""
    if images.dim() != 5 or images.shape[2] != 3:
        raise ValueError(f"query images: expected (B, Q, 3, H, W), got {tuple(images.shape)}")
    b, q = images.shape[:2]
    maps, raw = backbone_maps(backbone, images)
    feats = F.adaptive_avg_pool2d(maps, pool)  # (B*Q, C, pool, pool)
    return feats.reshape(b, q, -1), raw

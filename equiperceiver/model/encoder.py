"""Encoders: EPIO's equivariant Perceiver IO encoder and DeFiNe's conventional one."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from e3nn import o3
from torch import nn

from equiperceiver.encodings import FourierEncoding, RayCameraEmbedding
from equiperceiver.model.backbone import ResNetFeatures, load_backbone_weights
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.latents import EquivariantLatents
from equiperceiver.model.tokens import PixelTokens, pixel_tokens
from equiperceiver.nn import AttentionBlock, EquivariantAttentionBlock
from equiperceiver.geometry.se3 import invert_se3


@dataclass
class Encoded:
    """Encoder output: ``latents (B, N_R, dim)``; ``centre (B, 3)`` mean input camera centre."""

    latents: torch.Tensor
    centre: torch.Tensor


def build_backbone(cfg: ModelConfig) -> ResNetFeatures:
    backbone = ResNetFeatures(widths=tuple(cfg.backbone.widths), blocks_per_stage=cfg.backbone.blocks_per_stage, norm=cfg.backbone.norm)
    if cfg.backbone.weights:
        load_backbone_weights(backbone, cfg.backbone.weights)
    return backbone


def absolute_fourier(cfg: ModelConfig) -> tuple[FourierEncoding, FourierEncoding]:
    """DeFiNe-style encoders for camera origins and ray directions (also used by the decoders' queries)."""
    enc = cfg.encoding
    return (
        FourierEncoding(num_bands=enc.origin_bands, max_frequency=enc.origin_max_frequency),
        FourierEncoding(num_bands=enc.ray_bands, max_frequency=enc.ray_max_frequency),
    )


class TokenSampler(nn.Module):
    """Random subset of ``max_tokens`` tokens per training step (all tokens in eval mode)."""

    def __init__(self, max_tokens: int):
        super().__init__()
        self.max_tokens = max_tokens

    def forward(self, tokens: PixelTokens) -> PixelTokens:
        m = tokens.features.shape[1]
        if not self.training or self.max_tokens <= 0 or m <= self.max_tokens:
            return tokens
        index = torch.randperm(m, device=tokens.features.device)[: self.max_tokens]
        return tokens.subset(index)


class EPIOEncoder(nn.Module):
    """Equivariant Perceiver IO encoder.

    Tokens ``f ⊕ PE(r, t - t̄)`` with irreps ``C0x0e + ⊕_l 2x l`` (``sh``); latents ``R'_0``; one
    cross-attention block (``cross_heads``) then ``num_self_attention`` self-attention blocks.
    Output latents ``(B, N_R, hidden_irreps.dim)`` rotate with the world frame; ``t̄`` is returned.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.irreps = cfg.irreps
        self.backbone = build_backbone(cfg)
        self.sampler = TokenSampler(cfg.max_tokens)
        c0 = self.backbone.out_channels
        enc = cfg.encoding
        if enc.kind == "sh":
            self.embedding = RayCameraEmbedding(orders=enc.sh_orders, radial=enc.radial, num_radial=enc.num_radial, radial_max=enc.radial_max)
            self.irreps_tokens = o3.Irreps(f"{c0}x0e") + self.embedding.irreps_out
        elif enc.kind == "fourier":
            self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
            extra = self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
            self.irreps_tokens = o3.Irreps(f"{c0 + extra}x0e")
        else:
            self.irreps_tokens = o3.Irreps(f"{c0}x0e")
        self.latents = EquivariantLatents(num_latents=cfg.num_latents, irreps=self.irreps, orders=enc.sh_orders)
        if cfg.attention == "equivariant":
            kw = dict(mlp_ratio=cfg.mlp_ratio, nonlinearity=cfg.nonlinearity, activation=cfg.activation, norm_mode=cfg.norm_mode)
            self.cross = EquivariantAttentionBlock(self.irreps, num_heads=cfg.cross_heads, irreps_context=self.irreps_tokens, **kw)
            self.blocks = nn.ModuleList(EquivariantAttentionBlock(self.irreps, num_heads=cfg.self_heads, **kw) for _ in range(cfg.num_self_attention))
        else:  # ablation: conventional attention on the flattened irrep features
            dim = self.irreps.dim
            self.cross = AttentionBlock(dim, num_heads=cfg.cross_heads, context_dim=self.irreps_tokens.dim, mlp_ratio=cfg.mlp_ratio)
            self.blocks = nn.ModuleList(AttentionBlock(dim, num_heads=cfg.self_heads, mlp_ratio=cfg.mlp_ratio) for _ in range(cfg.num_self_attention))

    def token_features(self, tokens: PixelTokens, centre: torch.Tensor) -> torch.Tensor:
        """``(B, M, irreps_tokens.dim)``."""
        offsets = tokens.origins - centre[:, None, :]
        kind = self.cfg.encoding.kind
        if kind == "sh":
            geometry = [self.embedding(tokens.rays, offsets)]
        elif kind == "fourier":
            geometry = [self.fourier_origin(offsets), self.fourier_ray(tokens.rays)]
        else:
            geometry = []
        return torch.cat([tokens.features, *geometry], dim=-1)

    def forward(self, images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor) -> Encoded:
        tokens = pixel_tokens(self.backbone, images, intrinsics, cam_from_world)
        centre = tokens.centres.mean(dim=1)  # t̄ (B, 3)
        tokens = self.sampler(tokens)
        context = self.token_features(tokens, centre)
        world_from_cam_rotation = invert_se3(cam_from_world)[..., :3, :3]
        x = self.latents(world_from_cam_rotation)
        x = self.cross(x, context)
        for block in self.blocks:
            x = block(x)
        return Encoded(latents=x, centre=centre)


class DefineEncoder(nn.Module):
    """DeFiNe: tokens ``f ⊕ Fourier(t_i) ⊕ Fourier(r)`` in absolute world coordinates, conventional
    pre-norm Perceiver IO encoder with learned latents ``(N_R, width)``, ``width = hidden_irreps.dim``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.backbone = build_backbone(cfg)
        self.sampler = TokenSampler(cfg.max_tokens)
        self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
        token_dim = self.backbone.out_channels + self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
        width = cfg.irreps.dim
        self.latent_array = nn.Parameter(torch.randn(cfg.num_latents, width) * 0.02)
        self.cross = AttentionBlock(width, num_heads=cfg.cross_heads, context_dim=token_dim, mlp_ratio=cfg.mlp_ratio)
        self.blocks = nn.ModuleList(AttentionBlock(width, num_heads=cfg.self_heads, mlp_ratio=cfg.mlp_ratio) for _ in range(cfg.num_self_attention))

    def forward(self, images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor) -> Encoded:
        tokens = self.sampler(pixel_tokens(self.backbone, images, intrinsics, cam_from_world))
        context = torch.cat([tokens.features, self.fourier_origin(tokens.origins), self.fourier_ray(tokens.rays)], dim=-1)
        x = self.latent_array.unsqueeze(0).expand(images.shape[0], -1, -1)
        x = self.cross(x, context)
        for block in self.blocks:
            x = block(x)
        return Encoded(latents=x, centre=tokens.centres.mean(dim=1))

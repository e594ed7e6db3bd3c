"""Encoders: EPIO's equivariant Perceiver IO encoder and DeFiNe's conventional one."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from e3nn import o3
from torch import nn

from equiperceiver.containers import PointCloud
from equiperceiver.encodings import FourierEncoding, PointEmbedding, PointMomentEmbedding, RayCameraEmbedding
from equiperceiver.geometry.se3 import invert_se3, mean_rotation
from equiperceiver.model.backbone import ProjectedFeatures, build_backbone
from equiperceiver.model.config import ModelConfig
from equiperceiver.model.latents import EquivariantLatents
from equiperceiver.model.matching import MatchingContext, MatchingFeatures
from equiperceiver.model.tokens import PixelTokens, backbone_maps, check_inputs, pixel_tokens
from equiperceiver.nn import AttentionBlock, EquivariantAttentionBlock
from equiperceiver.nn.irreps_layout import ComponentMajor
from equiperceiver.nn.sphere_attention import SphereAttentionBlock


@dataclass
class Encoded:
    """Encoder output: ``latents (B, N_R, dim)``; ``centre (B, 3)`` mean input camera centre;
    ``matching`` what the decoder's plane-sweep costs or correspondences read (None without either);
    ``cloud`` the whole input cloud for point-query neighbour features (point encoders only);
    ``camera_rotation (B, 3, 3)`` the chordal mean of the input cameras' ``world_from_cam`` rotations
    (EPIO on posed views with ``decoder.frame: cameras``; None otherwise)."""

    latents: torch.Tensor
    centre: torch.Tensor
    matching: MatchingContext | None = None
    cloud: PointCloud | None = None
    camera_rotation: torch.Tensor | None = None


class ImageTokenizer(nn.Module):
    """Backbone (+ matching features): posed images -> :class:`PixelTokens` and a :class:`MatchingContext`."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.backbone = build_backbone(cfg.backbone)
        self.sampler = TokenSampler(cfg.max_tokens)
        raw = (
            self.backbone.raw_channels
            if isinstance(self.backbone, ProjectedFeatures)
            else self.backbone.out_channels
        )
        m = cfg.matching
        self.matching = MatchingFeatures(raw, m.channels) if m.hypotheses or m.correspondence_cells else None
        # the cost aggregation's appearance input: a learned projection of the backbone's own maps
        self.appearance = nn.Conv2d(raw, m.channels, 1) if m.aggregation else None

    def forward(self, images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor):
        """-> ``(tokens, matching)``; ``tokens`` is a random subset in training when ``max_tokens`` is set."""
        check_inputs(images, intrinsics, cam_from_world)
        maps, raw = backbone_maps(self.backbone, images)
        tokens = pixel_tokens(maps, images, intrinsics, cam_from_world, stride=self.backbone.stride)
        matching = None
        if self.matching is not None:
            b, v = images.shape[:2]
            feats = self.matching(raw)
            look = None if self.appearance is None else self.appearance(raw)
            matching = MatchingContext(
                features=feats.view(b, v, *feats.shape[1:]),
                intrinsics=intrinsics,
                cam_from_world=cam_from_world,
                image_size=tuple(images.shape[-2:]),
                appearance=None if look is None else look.view(b, v, *look.shape[1:]),
            )
        return tokens, matching


def absolute_fourier(cfg: ModelConfig) -> tuple[FourierEncoding, FourierEncoding]:
    """DeFiNe-style encoders for camera origins and ray directions (also used by the decoders' queries)."""
    enc = cfg.encoding
    return (
        FourierEncoding(num_bands=enc.origin_bands, max_frequency=enc.origin_max_frequency),
        FourierEncoding(num_bands=enc.ray_bands, max_frequency=enc.ray_max_frequency),
    )


def equivariant_stack(cfg: ModelConfig, irreps_tokens: o3.Irreps) -> tuple[nn.Module, nn.ModuleList]:
    """EPIO's cross-attention block (latents <- tokens) and self-attention blocks (or their conventional
    ablation, or the spherical-grid alternative). The equivariant blocks run on component-major latents
    (:func:`stack_layout`), where their per-type products need no transposes."""
    irreps = cfg.irreps
    if cfg.attention == "spherical_grid":
        return sphere_stack(cfg, irreps_tokens)
    if cfg.attention == "equivariant":
        kw = dict(
            mlp_ratio=cfg.mlp_ratio,
            nonlinearity=cfg.nonlinearity,
            activation=cfg.activation,
            norm_mode=cfg.norm_mode,
            component_major=True,
        )
        return attention_stack(EquivariantAttentionBlock, cfg, irreps_tokens, **kw)
    # ablation: conventional attention on the flattened irrep features
    return conventional_stack(cfg, irreps.dim, irreps_tokens.dim)


def conventional_stack(cfg: ModelConfig, width: int, token_dim: int) -> tuple[nn.Module, nn.ModuleList]:
    cross = AttentionBlock(width, num_heads=cfg.cross_heads, context_dim=token_dim, mlp_ratio=cfg.mlp_ratio)
    return cross, nn.ModuleList(
        AttentionBlock(width, num_heads=cfg.self_heads, mlp_ratio=cfg.mlp_ratio)
        for _ in range(cfg.num_self_attention)
    )


def sphere_stack(cfg: ModelConfig, irreps_tokens: o3.Irreps) -> tuple[nn.Module, nn.ModuleList]:
    """The appendix's spherical-grid attention: conventional blocks on the latents' sphere samples, on a grid
    resolving the latents' and the tokens' largest ``l`` (e3nn layout throughout)."""
    irreps = cfg.irreps
    band_limit = max(ir.l for _, ir in irreps + o3.Irreps(irreps_tokens))
    kw = dict(resolution=cfg.sphere_grid.grid_resolution(band_limit), mlp_ratio=cfg.mlp_ratio)
    return attention_stack(SphereAttentionBlock, cfg, irreps_tokens, **kw)


def attention_stack(
    block, cfg: ModelConfig, irreps_tokens: o3.Irreps, **kw
) -> tuple[nn.Module, nn.ModuleList]:
    """A cross-attention ``block`` (latents <- tokens, the tokens normalised by ``cfg.token_norm``) and
    ``cfg.num_self_attention`` self-attention ``block``s on ``cfg.irreps``; ``kw`` go to every block."""
    cross = block(
        cfg.irreps,
        num_heads=cfg.cross_heads,
        irreps_context=irreps_tokens,
        context_norm_mode=cfg.token_norm,
        **kw,
    )
    return cross, nn.ModuleList(
        block(cfg.irreps, num_heads=cfg.self_heads, **kw) for _ in range(cfg.num_self_attention)
    )


def stack_layout(cfg: ModelConfig) -> ComponentMajor | None:
    """The conversion of the latents around :func:`equivariant_stack`'s blocks (None for the conventional
    ablation, which reads e3nn's layout as plain features, and for the spherical-grid blocks)."""
    return ComponentMajor(cfg.irreps) if cfg.attention == "equivariant" else None


def run_stack(
    cross: nn.Module,
    blocks: nn.ModuleList,
    latents: torch.Tensor,
    context: torch.Tensor,
    layout: ComponentMajor | None = None,
) -> torch.Tensor:
    """``latents (B, N, dim)`` -> the cross-attention block, then the self-attention blocks -> ``(B, N, dim)``
    in e3nn's layout. With ``layout`` (:func:`stack_layout`) the latents come in, and the blocks run, in the
    component-major layout (:class:`EquivariantLatents` builds them so)."""
    x = cross(latents, context)
    for block in blocks:
        x = block(x)
    return x if layout is None else layout.to_e3nn(x)


def token_subset(count: int, max_tokens: int, training: bool, device) -> torch.Tensor | None:
    """Indices of a random subset of ``max_tokens`` of ``count`` tokens in training, None (all) otherwise."""
    if not training or max_tokens <= 0 or count <= max_tokens:
        return None
    return torch.randperm(count, device=device)[:max_tokens]


class TokenSampler(nn.Module):
    """Random subset of ``max_tokens`` tokens per training step (all tokens in eval mode)."""

    def __init__(self, max_tokens: int):
        super().__init__()
        self.max_tokens = max_tokens

    def forward(self, tokens: PixelTokens) -> PixelTokens:
        index = token_subset(tokens.features.shape[1], self.max_tokens, self.training, tokens.features.device)
        return tokens if index is None else tokens.subset(index)


class ImageEncoder(nn.Module):
    """What the image encoders share: the :class:`ImageTokenizer` (``self.tokenizer``, built from ``cfg``)
    and the first step of their forward."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.tokenizer = ImageTokenizer(cfg)

    @property
    def backbone(self) -> nn.Module:
        return self.tokenizer.backbone

    def image_tokens(self, images, intrinsics, cam_from_world):
        """``(every token, the tokens the encoder attends to (sampled in training), the matching output)``."""
        every, matching = self.tokenizer(images, intrinsics, cam_from_world)
        return every, self.tokenizer.sampler(every), matching


class EPIOEncoder(ImageEncoder):
    """Equivariant Perceiver IO encoder.

    Tokens ``f ⊕ PE(r, t - t̄)`` with irreps ``C0x0e + ⊕_l 2x l`` (``sh``); latents ``R'_0``; one
    cross-attention block (``cross_heads``) then ``num_self_attention`` self-attention blocks.
    Output latents ``(B, N_R, hidden_irreps.dim)`` rotate with the world frame; ``t̄`` is returned.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.irreps = cfg.irreps
        c0 = self.backbone.out_channels
        enc = cfg.encoding
        if enc.kind == "sh":
            self.embedding = RayCameraEmbedding(
                orders=enc.sh_orders, radial=enc.radial, num_radial=enc.num_radial, radial_max=enc.radial_max
            )
            self.irreps_tokens = o3.Irreps(f"{c0}x0e") + self.embedding.irreps_out
        elif enc.kind == "fourier":
            self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
            extra = self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
            self.irreps_tokens = o3.Irreps(f"{c0 + extra}x0e")
        else:
            self.irreps_tokens = o3.Irreps(f"{c0}x0e")
        self.latents = EquivariantLatents(
            num_latents=cfg.num_latents,
            irreps=self.irreps,
            orders=enc.sh_orders,
            geometric=cfg.geometric_latent,
            component_major=cfg.attention == "equivariant",
        )
        self.cross, self.blocks = equivariant_stack(cfg, self.irreps_tokens)
        self.stack_layout = stack_layout(cfg)

    def token_features(self, tokens: PixelTokens, centre: torch.Tensor) -> torch.Tensor:
        """``(B, M, irreps_tokens.dim)``."""
        kind = self.cfg.encoding.kind
        if kind == "sh":  # the camera harmonics once per view
            geometry = [self.embedding(tokens.rays, tokens.centres - centre[:, None, :], tokens.views)]
        elif kind == "fourier":
            offsets = tokens.origins - centre[:, None, :]
            geometry = [self.fourier_origin(offsets), self.fourier_ray(tokens.rays)]
        else:
            geometry = []
        return torch.cat([tokens.features, *geometry], dim=-1)

    def forward(
        self, images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor
    ) -> Encoded:
        every, tokens, matching = self.image_tokens(images, intrinsics, cam_from_world)
        centre = every.centres.mean(dim=1)  # t̄ (B, 3)
        context = self.token_features(tokens, centre)
        world_from_cam_rotation = invert_se3(cam_from_world)[..., :3, :3]
        latents = run_stack(
            self.cross, self.blocks, self.latents(world_from_cam_rotation), context, self.stack_layout
        )
        return Encoded(
            latents=latents,
            centre=centre,
            matching=matching,
            camera_rotation=mean_rotation(world_from_cam_rotation)  # read by decoder.frame: cameras only
            if self.cfg.decoder.frame == "cameras"
            else None,
        )


class DefineEncoder(ImageEncoder):
    """DeFiNe: tokens ``f ⊕ Fourier(t_i) ⊕ Fourier(r)`` in absolute world coordinates, conventional
    pre-norm Perceiver IO encoder with learned latents ``(N_R, width)``, ``width = hidden_irreps.dim``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        self.fourier_origin, self.fourier_ray = absolute_fourier(cfg)
        token_dim = (
            self.backbone.out_channels + self.fourier_origin.output_dim(3) + self.fourier_ray.output_dim(3)
        )
        self.latent_array = nn.Parameter(torch.randn(cfg.num_latents, cfg.irreps.dim) * 0.02)
        self.cross, self.blocks = conventional_stack(cfg, cfg.irreps.dim, token_dim)

    def forward(
        self, images: torch.Tensor, intrinsics: torch.Tensor, cam_from_world: torch.Tensor
    ) -> Encoded:
        _, tokens, matching = self.image_tokens(images, intrinsics, cam_from_world)
        context = torch.cat(
            [tokens.features, self.fourier_origin(tokens.origins), self.fourier_ray(tokens.rays)], dim=-1
        )
        x = self.latent_array.unsqueeze(0).expand(images.shape[0], -1, -1)
        return Encoded(
            latents=run_stack(self.cross, self.blocks, x, context),
            centre=tokens.centres.mean(dim=1),
            matching=matching,
        )


def _check_cloud(points: torch.Tensor, normals: torch.Tensor | None, expect_normals: bool) -> None:
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points: expected (B, N, 3), got {tuple(points.shape)}")
    if expect_normals and normals is None:
        raise ValueError(
            "normals: the task declares point clouds with normals (point_normals); got a cloud without "
            "normals"
        )


class EPIOPointEncoder(nn.Module):
    """EPIO on point clouds: tokens ``s ⊕ Y^l(p - p̄) ⊕ Y^1(n)`` where the invariant scalars ``s`` are
    Gaussian bases of ``|p - p̄|`` (and ``n . (p - p̄)/|p - p̄|``); latents ``R'_0`` from the cloud's
    :class:`PointMomentEmbedding`; the same attention stack as :class:`EPIOEncoder`. ``t̄`` is ``p̄``.
    """

    def __init__(self, cfg: ModelConfig, *, normals: bool):
        super().__init__()
        self.cfg = cfg
        self.normals = normals
        self.irreps = cfg.irreps
        enc, pts = cfg.encoding, cfg.points
        self.embedding = PointEmbedding(
            orders=enc.sh_orders,
            radial=enc.radial,
            num_radial=enc.num_radial,
            radial_max=enc.radial_max,
            normals=normals,
        )
        self.register_buffer(
            "radial_centres", torch.linspace(0.0, pts.radial_max, pts.radial_scalars), persistent=False
        )
        self.radial_width = pts.radial_max / max(pts.radial_scalars - 1, 1)
        scalars = pts.radial_scalars + int(normals)
        self.irreps_tokens = o3.Irreps(f"{scalars}x0e") + self.embedding.irreps_out
        moments = PointMomentEmbedding(orders=enc.sh_orders, normals=normals)
        self.latents = EquivariantLatents(
            num_latents=cfg.num_latents,
            irreps=self.irreps,
            orders=enc.sh_orders,
            embedding=moments,
            geometric=cfg.geometric_latent,
            component_major=cfg.attention == "equivariant",
        )
        self.cross, self.blocks = equivariant_stack(cfg, self.irreps_tokens)
        self.stack_layout = stack_layout(cfg)

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None = None) -> Encoded:
        _check_cloud(points, normals, self.normals)
        normals = normals if self.normals else None
        # p̄ over the whole cloud (B, 3); centred in float64 so a far-away cloud loses no more precision than
        # its input rounding
        centre64 = points.double().mean(dim=1)
        cloud = PointCloud(points, normals)
        index = token_subset(points.shape[1], self.cfg.max_tokens, self.training, points.device)
        if index is not None:
            points, normals = points[:, index], None if normals is None else normals[:, index]
        offsets = (points.double() - centre64[:, None, :]).to(points.dtype)
        centre = centre64.to(points.dtype)
        dist = offsets.norm(dim=-1, keepdim=True)
        scalars = [torch.exp(-(((dist - self.radial_centres.to(dist)) / self.radial_width) ** 2))]
        if normals is not None:
            scalars.append((normals * offsets).sum(-1, keepdim=True) / torch.sqrt(dist * dist + 1e-12))
        context = torch.cat([*scalars, self.embedding(offsets, normals)], dim=-1)
        return Encoded(
            latents=run_stack(
                self.cross, self.blocks, self.latents(offsets, normals), context, self.stack_layout
            ),
            centre=centre,
            cloud=cloud,
        )


class DefinePointEncoder(nn.Module):
    """DeFiNe-style baseline on point clouds: tokens ``Fourier(p) ⊕ n`` in absolute world coordinates,
    learned latents, conventional attention stack (not equivariant: the negative control)."""

    def __init__(self, cfg: ModelConfig, *, normals: bool):
        super().__init__()
        self.cfg = cfg
        self.normals = normals
        self.fourier_point, _ = absolute_fourier(cfg)
        token_dim = self.fourier_point.output_dim(3) + 3 * int(normals)
        self.latent_array = nn.Parameter(torch.randn(cfg.num_latents, cfg.irreps.dim) * 0.02)
        self.cross, self.blocks = conventional_stack(cfg, cfg.irreps.dim, token_dim)

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None = None) -> Encoded:
        _check_cloud(points, normals, self.normals)
        centre, cloud = points.mean(dim=1), PointCloud(points, normals if self.normals else None)
        index = token_subset(points.shape[1], self.cfg.max_tokens, self.training, points.device)
        if index is not None:
            points, normals = points[:, index], None if normals is None else normals[:, index]
        context = torch.cat([self.fourier_point(points)] + ([normals] if self.normals else []), dim=-1)
        x = self.latent_array.unsqueeze(0).expand(points.shape[0], -1, -1)
        return Encoded(latents=run_stack(self.cross, self.blocks, x, context), centre=centre, cloud=cloud)

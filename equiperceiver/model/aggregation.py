"""Learned aggregation of each input view's plane-sweep cost volume, read by the rays that leave that view.

Per input view, the plane-sweep costs of the rays through its feature pixels (``(2K, h, w)``, at the
backbone's 1/4 resolution) and the encoder's learned projection of its backbone features go through a small 2D
network of dilated 3x3 convolutions: spatial context for the matching (a textureless patch borrows the
evidence of its surroundings, as cost regularisation in MVS networks does) and local appearance for
the rays the costs leave ambiguous. A query ray that leaves an input camera's centre reads that view's
map bilinearly at its own pixel; other rays (virtual cameras) read zeros and a flag.

The costs enter without a gradient (the matching features learn through the queries' own costs, and the
fused op computes them). The inputs are costs (relative poses only) and image features, and a ray's pixel
comes from the relative pose of the ray and its camera, so the output is invariant to the world frame.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from equiperceiver.geometry.cameras import camera_centers, pixel_rays
from equiperceiver.model.matching import MatchingContext, PlaneSweepCost

# a ray leaves a camera when its origin is within this fraction of the cameras' mean distance from their
# mean centre (plus an absolute floor for coincident cameras): the origins are computed from the same
# poses, so they agree to rounding, and other origins (virtual cameras) lie far beyond
SOURCE_TOLERANCE = 1e-4
SOURCE_FLOOR = 1e-6


class CostAggregation(nn.Module):
    """``maps``: ``MatchingContext`` (with ``appearance (B, V, appearance, h, w)``) and the decoder's
    :class:`PlaneSweepCost` -> per-view maps ``(B, V, out_channels, h, w)``; ``read``: the maps at
    ``(B, Q, 3)`` world-frame rays -> ``(B, Q, out_channels + 1)`` (the source view's features and 1 for
    rays that leave an input camera, zeros for the others).

    ``width`` the network's channels; the convolutions have dilations ``dilations`` (receptive field
    ``1 + 2 sum(dilations)`` feature pixels).
    """

    def __init__(
        self,
        *,
        appearance: int,
        cost_dim: int,
        width: int,
        out_channels: int = 32,
        dilations: tuple[int, ...] = (1, 2, 4, 1),
    ):
        super().__init__()
        layers: list[nn.Module] = []
        channels = appearance + cost_dim
        for d in dilations:
            conv = nn.Conv2d(channels, width, 3, padding=d, dilation=d, padding_mode="replicate")
            layers += [conv, nn.GELU()]
            channels = width
        layers.append(nn.Conv2d(width, out_channels, 1))
        self.net = nn.Sequential(*layers)
        self.out_channels = out_channels
        self.out_dim = out_channels + 1

    def maps(self, context: MatchingContext, cost: PlaneSweepCost) -> torch.Tensor:
        if context.appearance is None:
            raise ValueError("matching.aggregation: the encoder gave no appearance maps")
        b, v, _, h, w = context.features.shape
        height, width = context.image_size
        rays, centres = pixel_rays(
            context.intrinsics.to(context.features),
            context.cam_from_world.to(context.features),
            height,
            width,
            stride=height // h,
        )  # (B, V, h, w, 3)
        origins = centres[:, :, None, None, :].expand_as(rays)
        with torch.no_grad():  # the features learn through the queries' costs; here the fused op runs
            costs = cost(context, origins.reshape(b, -1, 3), rays.reshape(b, -1, 3))  # (B, V h w, 2K)
        costs = costs.view(b, v, h, w, -1).permute(0, 1, 4, 2, 3).flatten(0, 1)
        look = context.appearance.flatten(0, 1).to(costs)
        return self.net(torch.cat([look, costs], dim=1)).view(b, v, self.out_channels, h, w)

    def read(
        self, maps: torch.Tensor, context: MatchingContext, origins: torch.Tensor, directions: torch.Tensor
    ) -> torch.Tensor:
        dtype = origins.dtype
        cam_from_world = context.cam_from_world.to(dtype)
        centres = camera_centers(cam_from_world)  # (B, V, 3)
        spread = (centres - centres.mean(1, keepdim=True)).norm(dim=-1).mean(1)  # (B,)
        tol = SOURCE_TOLERANCE * spread + SOURCE_FLOOR
        distance = (origins[:, :, None, :] - centres[:, None, :, :]).norm(dim=-1)  # (B, Q, V)
        nearest, source = distance.min(dim=-1)
        own = nearest <= tol[:, None]  # (B, Q)
        height, width = context.image_size
        scale = torch.tensor([2.0 / width, 2.0 / height], dtype=dtype, device=origins.device)
        points = origins + directions  # on the ray: it projects to the ray's pixel in its own camera
        out = torch.zeros(*origins.shape[:2], self.out_channels, dtype=maps.dtype, device=maps.device)
        for view in range(maps.shape[1]):
            mine = own & (source == view)
            rot, trans = cam_from_world[:, view, :3, :3], cam_from_world[:, view, :3, 3]
            cam = points @ rot.transpose(-1, -2) + trans[:, None, :]  # (B, Q, 3)
            pix = cam @ context.intrinsics[:, view].to(dtype).transpose(-1, -2)
            z = torch.where(mine, cam[..., 2], torch.ones_like(cam[..., 2]))
            grid = pix[..., :2] / z[..., None] * scale - 1.0
            grid = torch.where(mine[..., None], grid, torch.zeros_like(grid))  # others: a finite dummy
            sampled = F.grid_sample(
                maps[:, view],
                grid[:, :, None, :].to(maps),
                mode="bilinear",
                padding_mode="border",
                align_corners=False,
            )[..., 0]  # (B, C, Q)
            out = out + sampled.transpose(1, 2) * mine[..., None].to(maps)
        return torch.cat([out, own[..., None].to(maps)], dim=-1)

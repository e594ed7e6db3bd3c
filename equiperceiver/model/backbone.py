"""Image backbone: ResNet-18 whose four stage outputs are resized to 1/4 resolution and concatenated.

With the standard widths (64, 128, 256, 512) this gives the paper's 960 invariant (type-0) channels
per pixel. Widths are configurable for CPU presets. Module names follow torchvision's ``resnet18`` so
its weights, converted to safetensors, load with :func:`load_backbone_weights`.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn


def make_norm(kind: str, channels: int) -> nn.Module:
    """``batch``: BatchNorm (torchvision-compatible; statistics over the batch, per process under DDP).
    ``group``: GroupNorm with 4 groups (per image: independent of batch size and of the process split)."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        if channels % 4:
            raise ValueError(f"backbone group norm: {channels} channels are not divisible into 4 groups")
        return nn.GroupNorm(4, channels)
    raise ValueError(f"backbone norm: expected 'batch' or 'group', got {kind!r}")


class BasicBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, stride: int, norm: str = "batch"):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = make_norm(norm, out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = make_norm(norm, out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), make_norm(norm, out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + identity)


class ResNetFeatures(nn.Module):
    """``(N, 3, H, W)`` images in [0, 1] -> ``(N, sum(widths), H/4, W/4)`` multi-scale features.

    ``H`` and ``W`` must be multiples of 32 for the deepest stage to line up (smaller ones still work,
    the stage maps are bilinearly resized to 1/4 either way).
    """

    stride = 4

    def __init__(self, *, widths: tuple[int, ...] = (64, 128, 256, 512), blocks_per_stage: int = 2, norm: str = "batch"):
        super().__init__()
        if len(widths) != 4:
            raise ValueError(f"backbone widths: expected 4 stage widths, got {list(widths)}")
        self.widths = tuple(widths)
        self.out_channels = sum(widths)
        self.conv1 = nn.Conv2d(3, widths[0], 7, 2, 3, bias=False)
        self.bn1 = make_norm(norm, widths[0])
        stages, in_ch = [], widths[0]
        for i, w in enumerate(widths):
            stride = 1 if i == 0 else 2
            stages.append(nn.Sequential(*[BasicBlock(in_ch if b == 0 else w, w, stride if b == 0 else 1, norm) for b in range(blocks_per_stage)]))
            in_ch = w
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"backbone input: expected (N, 3, H, W) images, got {tuple(images.shape)}")
        x = (images - self.mean.to(images)) / self.std.to(images)
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        size = (images.shape[-2] // self.stride, images.shape[-1] // self.stride)
        feats = []
        for stage in (self.layer1, self.layer2, self.layer3, self.layer4):
            x = stage(x)
            feats.append(x if x.shape[-2:] == size else F.interpolate(x, size=size, mode="bilinear", align_corners=False))
        return torch.cat(feats, dim=1)


def load_backbone_weights(backbone: nn.Module, path: str | Path) -> None:
    """Initialise from a safetensors file on disk (e.g. torchvision resnet18 weights, converted).

    Keys that are not part of the feature extractor (``fc.*``) are ignored; every backbone key must be
    present with the right shape, otherwise a ``ValueError`` names the file and the keys.
    """
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"backbone weights {path}: file not found")
    state = {k: v for k, v in load_file(str(path)).items() if not k.startswith("fc.")}
    own = backbone.state_dict()
    missing = sorted(set(own) - set(state))
    wrong = sorted(k for k in own if k in state and state[k].shape != own[k].shape)
    if missing or wrong:
        raise ValueError(f"backbone weights {path}: missing keys {missing[:5]}{'...' if len(missing) > 5 else ''}, wrong shapes {wrong[:5]}")
    backbone.load_state_dict({k: state[k] for k in own})

"""Task heads shared by several tasks. A task may bring its own head: any module ``(B, Q, width) -> (B, Q, out)``."""

from __future__ import annotations

import torch
from torch import nn


class DepthHead(nn.Module):
    """DeFiNe's depth head, used by EPIO and DeFiNe alike: MLP -> sigmoid over inverse depth in
    ``[1/max_depth, 1/min_depth]`` -> depth ``(B, Q, 1)`` in ``[min_depth, max_depth]`` metres."""

    def __init__(self, width: int, *, min_depth: float = 0.1, max_depth: float = 10.0):
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(f"depth range: expected 0 < min_depth < max_depth, got [{min_depth}, {max_depth}]")
        self.min_depth, self.max_depth = min_depth, max_depth
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        s = torch.sigmoid(self.mlp(features))
        inv_min, inv_max = 1.0 / self.max_depth, 1.0 / self.min_depth
        return 1.0 / (inv_min + (inv_max - inv_min) * s)

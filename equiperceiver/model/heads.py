"""Task heads shared by several tasks. A task may bring its own head: any module
``(B, Q, width) -> (B, Q, out)``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from equiperceiver.geometry.se3 import make_se3
from equiperceiver.model.frame import gram_schmidt


class DepthHead(nn.Module):
    """DeFiNe's depth head, used by EPIO and DeFiNe alike: MLP -> sigmoid over inverse depth in
    ``[1/max_depth, 1/min_depth]`` -> depth ``(B, Q, 1)`` in ``[min_depth, max_depth]`` metres.

    With ``confidence`` a second channel is the predicted Laplacian scale ``s > 0`` of the log-depth
    error (``(B, Q, 2)``: depth, ``s``), trained with ``|log d - log d̂| / s + log s``; it is invariant like
    depth. :func:`confidence_from_scale` turns it into a confidence in (0, 1]."""

    min_scale = 0.01

    def __init__(
        self, width: int, *, min_depth: float = 0.1, max_depth: float = 10.0, confidence: bool = False
    ):
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(
                f"depth range: expected 0 < min_depth < max_depth, got [{min_depth}, {max_depth}]"
            )
        self.min_depth, self.max_depth = min_depth, max_depth
        self.confidence = confidence
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 2 if confidence else 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        raw = self.mlp(features)
        s = torch.sigmoid(raw[..., :1])
        inv_min, inv_max = 1.0 / self.max_depth, 1.0 / self.min_depth
        depth = 1.0 / (inv_min + (inv_max - inv_min) * s)
        if not self.confidence:
            return depth
        return torch.cat([depth, F.softplus(raw[..., 1:]) + self.min_scale], dim=-1)


def confidence_from_scale(scale: torch.Tensor) -> torch.Tensor:
    """Predicted Laplacian scale ``s`` of the log-depth error -> confidence ``exp(-s)`` in (0, 1]
    (``s = 0.1``, about 10% expected error, gives 0.90; ``s = 0.5`` gives 0.61)."""
    return torch.exp(-scale)


class PoseHead(nn.Module):
    """A camera pose in the decoder's frame: MLP -> ``(B, Q, 9)`` = two vectors ``v1, v2`` (Gram-Schmidt gives
    the rotation) and a camera centre ``t̃``. Read it with :func:`pose_from_output`. Initialised at the
    identity rotation and zero offset."""

    def __init__(self, width: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, 9))
        with torch.no_grad():
            self.mlp[-1].weight.mul_(0.1)
            self.mlp[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 1.0, 0, 0, 0, 0]))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(features)


def pose_from_output(
    prediction: torch.Tensor, frame: torch.Tensor | None, centre: torch.Tensor
) -> torch.Tensor:
    """:class:`PoseHead` output ``(B, Q, 9)`` -> ``world_from_cam (B, Q, 4, 4)``.

    The head's ``(R̃, t̃)`` live in the canonical frame ``R (B, 3, 3)`` centred at ``t̄ (B, 3)``:
    ``world_from_cam = (R R̃, R t̃ + t̄)``, so a world-frame change ``g`` moves the pose by exactly ``g``.
    Without a frame (DeFiNe) ``R = I``: the pose is read in absolute coordinates, offset by ``t̄``.
    """
    rot = gram_schmidt(prediction[..., 0:3], prediction[..., 3:6])  # (B, Q, 3, 3)
    trans = prediction[..., 6:9]
    if frame is not None:
        rot = frame[:, None] @ rot
        trans = (frame[:, None] @ trans.unsqueeze(-1)).squeeze(-1)
    return make_se3(rot, trans + centre[:, None, :])

"""Camera pose errors, as relocalisation and pose-regression papers report them.

For a predicted and a GT ``world_from_cam`` pose: rotation error = the angle of ``R_pred^T R_gt``
(degrees); translation error = the distance between the camera centres (metres). Both are
independent of the world frame the two poses are expressed in (the same frame for both).
"""

from __future__ import annotations

import math

import torch

POSE_METRICS = ("rotation_error_deg", "translation_error")


def rotation_error_deg(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between rotations ``(..., 3, 3)`` in degrees, ``(...)``; stable near 0 and 180
    degrees."""
    rel = rot_a.transpose(-1, -2) @ rot_b
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    skew = torch.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]],
        dim=-1,
    )
    sin = skew.norm(dim=-1) / 2.0
    return torch.atan2(sin, cos) * (180.0 / math.pi)


def pose_errors(pred_world_from_cam: torch.Tensor, gt_world_from_cam: torch.Tensor) -> list[dict[str, float]]:
    """Per pose ``(N, 4, 4)`` pair: ``{"rotation_error_deg", "translation_error"}``."""
    pred, gt = pred_world_from_cam.detach().double(), gt_world_from_cam.detach().double()
    rot = rotation_error_deg(pred[:, :3, :3], gt[:, :3, :3])
    trans = (pred[:, :3, 3] - gt[:, :3, 3]).norm(dim=-1)
    return [{"rotation_error_deg": float(r), "translation_error": float(t)} for r, t in zip(rot, trans)]


def summarize_pose_errors(rows: list[dict[str, float]]) -> dict[str, float]:
    """Mean and median of each pose error over poses, plus the fraction within 5 deg / 0.25 m and 10 deg /
    0.5 m."""
    out: dict[str, float] = {}
    if not rows:
        return out
    for key in POSE_METRICS:
        values = torch.tensor([r[key] for r in rows], dtype=torch.float64)
        out[key] = float(values.mean())
        out[f"{key}_median"] = float(values.quantile(0.5))  # the midpoint for an even count
    rot = torch.tensor([r["rotation_error_deg"] for r in rows], dtype=torch.float64)
    trans = torch.tensor([r["translation_error"] for r in rows], dtype=torch.float64)
    out["within_5deg_25cm"] = float(((rot < 5) & (trans < 0.25)).double().mean())
    out["within_10deg_50cm"] = float(((rot < 10) & (trans < 0.5)).double().mean())
    return out

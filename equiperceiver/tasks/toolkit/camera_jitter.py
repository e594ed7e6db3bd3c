"""DeFiNe's canonical camera jittering (CCJ), for training non-equivariant baselines of image tasks."""

from __future__ import annotations

import torch

from equiperceiver.containers import Views
from equiperceiver.geometry.depth_maps import perturb_pose


def camera_jitter(
    views: Views, generators: list[torch.Generator], *, rotation_deg: float, translation: float
) -> torch.Tensor:
    """Per sample, the frame of a random input camera, perturbed by up to ``rotation_deg`` and ``translation``
    metres: ``new_from_old (B, 4, 4)`` (apply with ``views.with_world_change``; the new world is that camera's
    frame)."""
    frames = []
    for b, gen in enumerate(generators):
        i = int(torch.randint(0, views.num_views, (), generator=gen))
        frames.append(
            perturb_pose(
                views.cam_from_world[b, i].double(),
                rotation_deg=rotation_deg,
                translation=translation,
                generator=gen,
            )
        )
    return torch.stack(frames).to(views.cam_from_world)

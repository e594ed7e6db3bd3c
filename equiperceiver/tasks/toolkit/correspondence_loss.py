"""Supervision of an unposed image's soft correspondences from its depth: where each of its cells' content
really lies in the posed input views.

A query cell ``n`` (the region ``adaptive_avg_pool2d`` gives it on the ``(h, w)`` feature map) has GT
depth at its centre pixel, so a GT 3D point ``X_n``. Projected into input view ``v`` it falls at a
feature-map position; where it lies inside the image, in front of the camera and not occluded (its
depth agrees with that view's depth map within ``occlusion_tolerance``), the cross-entropy of the
correspondence softmax against the bilinear weights of that position is the loss. Where two or more
views see ``X_n``, the triangulated point is also pulled to it (L1 in metres, decoder frame about ``t̄``).
Only relative geometry enters, so the loss is invariant under a change of world frame.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.camera import project_points, unproject_points

from equiperceiver.containers import Views
from equiperceiver.geometry.depth_maps import lookup
from equiperceiver.geometry.se3 import invert_se3


def cell_centres(height: int, width: int, h: int, w: int, cells: int, like: torch.Tensor) -> torch.Tensor:
    """``(cells², 2)`` pixel ``(u, v)`` of the centres of ``adaptive_avg_pool2d``'s regions on an
    ``(h, w)`` map of a ``height x width`` image (row-major, like the pooled cells)."""

    def centres(size: int, full: int) -> torch.Tensor:
        i = torch.arange(cells, dtype=like.dtype, device=like.device)
        start, end = torch.floor(i * size / cells), torch.ceil((i + 1) * size / cells)
        return (start + end) / 2 * (full / size)

    v, u = torch.meshgrid(centres(h, height), centres(w, width), indexing="ij")
    return torch.stack([u, v], dim=-1).reshape(-1, 2)


def correspondence_targets(
    query: Views,
    inputs: Views,
    cells: int,
    feature_size: tuple[int, int],
    *,
    occlusion_tolerance: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where the query's ``cells x cells`` cells really are in the input views' ``feature_size (h, w)`` maps.

    Returns ``target (B, V, P², h*w)`` bilinear weights (sum 1 where visible), ``visible (B, V, P²)`` and
    the cells' GT points ``(B, P², 3)`` in the world frame.
    """
    for views, name in ((query, "query"), (inputs, "inputs")):
        if views.depth is None:
            raise ValueError(
                f"correspondence loss: the {name} views carry no depth (task.correspondence_weight > 0 "
                "needs camera sets with depth maps)"
            )
    height, width = inputs.images.shape[-2:]
    if tuple(query.images.shape[-2:]) != (height, width):
        raise ValueError(
            f"correspondence loss: the query image is {tuple(query.images.shape[-2:])}, the inputs "
            f"{(height, width)}; expected equal sizes"
        )
    h, w = feature_size
    stride = height / h
    b, v, n = inputs.images.shape[0], inputs.images.shape[1], cells * cells
    like = inputs.intrinsics.float()

    # GT points of the query cells, world frame
    pixels = cell_centres(height, width, h, w, cells, like).expand(b, n, 2)
    depth = query.depth[:, 0].float()
    valid = query.mask[:, 0] if query.mask is not None else depth > 0
    d = lookup(depth, pixels)
    ok = lookup(valid, pixels) & (d > 0)
    cam = unproject_points(pixels, d[..., None], query.intrinsics[:, 0, None].float().expand(b, n, 3, 3))
    world_from_query = invert_se3(query.cam_from_world[:, 0].float())
    rot, trans = world_from_query[:, :3, :3], world_from_query[:, None, :3, 3]
    world = cam @ rot.transpose(-1, -2) + trans  # (B, P², 3)

    # into every input view
    cam_from_world = inputs.cam_from_world.float()  # (B, V, 4, 4)
    xv = torch.einsum("bvij,bnj->bvni", cam_from_world[..., :3, :3], world)
    xv = xv + cam_from_world[:, :, None, :3, 3]
    z = xv[..., 2]
    front = z > 1e-3
    k = inputs.intrinsics.float()[:, :, None].expand(b, v, n, 3, 3)
    uv = project_points(torch.where(front[..., None], xv, torch.ones_like(xv)), k)  # (B, V, P², 2)
    fx, fy = uv[..., 0] / stride - 0.5, uv[..., 1] / stride - 0.5
    inside = front & (fx >= 0) & (fx <= w - 1) & (fy >= 0) & (fy <= h - 1)
    seen_depth = lookup(inputs.depth.float(), uv)  # (B, V, P²)
    agree = (seen_depth - z).abs() <= occlusion_tolerance * z.clamp_min(1e-3)
    visible = inside & agree & ok[:, None]  # (B, V, P²)

    # bilinear weights over the h*w feature pixels
    x0, y0 = fx.floor().clamp(0, w - 1), fy.floor().clamp(0, h - 1)
    ax, ay = (fx - x0).clamp(0, 1), (fy - y0).clamp(0, 1)
    target = torch.zeros(b, v, n, h * w, dtype=like.dtype, device=like.device)
    corners = ((0, 0, (1 - ax) * (1 - ay)), (1, 0, ax * (1 - ay)), (0, 1, (1 - ax) * ay), (1, 1, ax * ay))
    for dx, dy, weight in corners:
        col, row = (x0 + dx).clamp(max=w - 1), (y0 + dy).clamp(max=h - 1)
        target.scatter_add_(-1, (row * w + col).long()[..., None], weight[..., None])
    return target * visible[..., None], visible, world


def correspondence_loss(
    extras: dict,
    query: Views,
    inputs: Views,
    frame: torch.Tensor | None,
    centre: torch.Tensor,
    *,
    occlusion_tolerance: float = 0.1,
) -> tuple[torch.Tensor, dict]:
    """The loss of :class:`~equiperceiver.model.matching.ImageCorrespondence`'s ``extras`` for one query
    image per sample.

    Args:
        extras: ``correspondence_logits (B, 1, P², V, h*w)`` and ``correspondence_points (B, 1, P², 3)``.
        query: the unposed image with its GT pose, intrinsics and ``depth`` ``(B, 1, H, W)``.
        inputs: the ``V`` posed input views with ``depth`` (for occlusion).
        frame: ``(B, 3, 3)`` decoder frame (None: identity); ``centre (B, 3)``: ``t̄``.

    Returns:
        ``(loss, logs)``: mean cross-entropy over the visible (cell, view) pairs plus the mean point error
        (m) over the cells seen by >= 2 views; logs hold both and the visible fraction.
    """
    logits = extras["correspondence_logits"][:, 0].float()  # (B, P², V, h*w)
    points = extras["correspondence_points"][:, 0].float()  # (B, P², 3)
    b, n = logits.shape[:2]
    h, w = extras["correspondence_grid"]
    target, visible, world = correspondence_targets(
        query, inputs, int(round(n**0.5)), (h, w), occlusion_tolerance=occlusion_tolerance
    )
    log_p = F.log_softmax(logits.permute(0, 2, 1, 3), dim=-1)  # (B, V, P², h*w)
    ce = -(target * log_p).sum(-1)
    mask = visible.to(ce)
    ce = (ce * mask).sum() / mask.sum().clamp_min(1.0)

    # triangulated points, where >= 2 views see the cell
    eye = torch.eye(3, dtype=world.dtype, device=world.device)
    rot = eye.expand(b, 3, 3) if frame is None else frame.float()
    gt_points = (world - centre.float()[:, None]) @ rot  # rows: x^T R = (R^T x)^T
    two = (visible.sum(1) >= 2).to(ce)  # (B, P²)
    err = (points - gt_points).norm(dim=-1)
    point = (err * two).sum() / two.sum().clamp_min(1.0)
    logs = {
        "loss_correspondence": float(ce.detach()),
        "correspondence_point_error": float(point.detach()),
        "correspondence_visible": float(mask.mean()),
    }
    return ce + point, logs

"""The paper's reference-frame figure: for one input pair, the world frame placed at each input camera in
turn (``new_from_old = cam_from_world`` of that camera), the predicted canonical frame ``R`` drawn as axes at
``t̄`` together with the fused point cloud of the predicted depth of every input view. For EPIO frame and
cloud move together with the scene: expressed back in the scene's original frame they coincide (to float
rounding); a DeFiNe model has no frame and its cloud changes with the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from equiperceiver.geometry.depth_maps import unproject_depth
from equiperceiver.geometry.se3 import invert_se3, make_se3, mean_rotation


@dataclass
class FrameView:
    """The prediction with the world frame at input camera ``reference``; ``new_from_old (4, 4)`` maps the
    original world to this one (that camera's ``cam_from_world``, its rotation made exactly orthonormal).
    In this frame: ``points (N, 3)``, one per pixel of every input view (``V H W``, view-major),
    ``valid (N,)`` where the depth is finite and positive, ``colours (N, 3)`` RGB in [0, 1]; the canonical
    ``frame (3, 3)`` (columns ``e1 e2 e3``; None without one) and its origin ``centre (3,)`` (``t̄``, the
    mean input camera centre); the input cameras' ``world_from_cam (V, 4, 4)``."""

    reference: int
    new_from_old: torch.Tensor
    points: torch.Tensor
    valid: torch.Tensor
    colours: torch.Tensor
    frame: torch.Tensor | None
    centre: torch.Tensor
    world_from_cam: torch.Tensor

    def in_original_frame(self) -> "FrameView":
        """The same prediction expressed in the original world frame (``old_from_new = new_from_old^-1``)."""
        old_from_new = invert_se3(self.new_from_old)
        rot, trans = old_from_new[:3, :3], old_from_new[:3, 3]
        return replace(
            self,
            new_from_old=torch.eye(4, dtype=rot.dtype),
            points=self.points @ rot.T + trans,
            frame=None if self.frame is None else rot @ self.frame,
            centre=rot @ self.centre + trans,
            world_from_cam=old_from_new @ self.world_from_cam,
        )


def frames_at_each_camera(model, views, *, progress: bool = False) -> list[FrameView]:
    """One :class:`FrameView` per input camera of the first sample of ``views`` (batched
    :class:`~equiperceiver.containers.Views`): the model's depth of every input view's pixels and its
    canonical frame, the world frame at that camera. The model must decode ray queries to depth."""
    from tqdm import tqdm

    from equiperceiver.tasks.toolkit.depth_task import predict_depth_maps

    h, w = views.image_size
    out = []
    for i in tqdm(range(views.num_views), desc="frame", unit="reference", disable=not progress):
        pose = views.cam_from_world[0, i]
        # the rotation projected onto SO(3): poses read in float32 are orthonormal only to float32 rounding,
        # and a world change must be rigid for the exact (float64) comparison
        g = make_se3(mean_rotation(pose[None, :3, :3]), pose[:3, 3])
        with torch.no_grad():
            depth, _, frame, _ = predict_depth_maps(
                model, views, views.intrinsics, views.cam_from_world, h, w, new_from_old=g
            )
        moved = views.with_world_change(g)
        world_from_cam = invert_se3(moved.cam_from_world[0])
        points, valid = [], []
        for v in range(views.num_views):
            d = depth[0, v]
            every = torch.ones_like(d, dtype=torch.bool)
            points.append(unproject_depth(d, views.intrinsics[0, v], moved.cam_from_world[0, v], every))
            valid.append((torch.isfinite(d) & (d > 0)).reshape(-1))
        colours = views.images[0].permute(0, 2, 3, 1).reshape(-1, 3).clamp(0.0, 1.0)
        out.append(
            FrameView(
                reference=i,
                new_from_old=g,
                points=torch.cat(points),
                valid=torch.cat(valid),
                colours=colours,
                frame=None if frame is None else frame[0],
                centre=world_from_cam[:, :3, 3].mean(dim=0),
                world_from_cam=world_from_cam,
            )
        )
    return out


def coincidence(views: list[FrameView]) -> dict[str, float | None]:
    """How far the references' predictions are apart once expressed in the original frame: the largest
    distance between the same pixel's points (``points``, world units, over pixels valid in both), between
    the frames' entries (``frame``; None without a frame) and between the centres, over every reference
    against the first. All 0 to float rounding for an invariant model."""
    base = views[0].in_original_frame()
    worst = {"points": 0.0, "frame": None if base.frame is None else 0.0, "centre": 0.0}
    for view in views[1:]:
        other = view.in_original_frame()
        both = base.valid & other.valid
        worst["points"] = max(worst["points"], float((base.points - other.points)[both].norm(dim=-1).max()))
        worst["centre"] = max(worst["centre"], float((base.centre - other.centre).norm()))
        if base.frame is not None:
            worst["frame"] = max(worst["frame"], float((base.frame - other.frame).abs().max()))
    return worst


def _subsample(view: FrameView, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    index = torch.nonzero(view.valid).squeeze(1)
    pick = torch.randperm(len(index), generator=torch.Generator().manual_seed(0))[:max_points]
    index = index[pick.sort().values]  # a seeded random subset: a stride would draw the pixel rows
    return view.points[index].double().numpy(), view.colours[index].double().numpy()


def _axis_length(view: FrameView) -> float:
    pts = view.points[view.valid]
    return 0.3 * float((pts.quantile(0.95, dim=0) - pts.quantile(0.05, dim=0)).norm()) if len(pts) else 0.5


#: display coordinates of a camera frame (x right, y down, z forward): x right, z into the picture, -y up
CAMERA_DISPLAY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _draw(ax, view: FrameView, reference: np.ndarray, *, max_points: int, length: float, display: np.ndarray):
    """One panel: ``view``'s cloud, cameras and canonical frame, and the reference frame (the pose
    ``reference (4, 4)`` in ``view``'s coordinates) as red axes, all mapped by the rotation ``display``."""
    pts, rgb = _subsample(view, max_points)
    ax.scatter(*(pts @ display.T).T, c=rgb, s=1.5, depthshade=False, linewidths=0)
    origin = display @ reference[:3, 3]
    for k in range(3):
        axis = display @ reference[:3, k] * length * 0.6
        ax.plot(*np.stack([origin, origin + axis]).T, color="red", linewidth=1.2, linestyle="--")
        ax.text(*(origin + axis * 1.15), "xyz"[k], color="red", fontsize=7)
    cams = view.world_from_cam[:, :3, 3].double().numpy() @ display.T
    ax.scatter(*cams.T, c="black", s=12, marker="^", depthshade=False)
    if view.frame is not None:  # the canonical frame: e1 e2 e3 as red, green, blue arrows at t̄
        c = display @ view.centre.double().numpy()
        frame = display @ view.frame.double().numpy()
        for k, colour in enumerate(("#d62728", "#2ca02c", "#1f77b4")):
            ax.quiver(*c, *(frame[:, k] * length), color=colour, linewidth=2.2, arrow_length_ratio=0.15)
            ax.text(*(c + frame[:, k] * length * 1.12), f"e{k + 1}", color=colour, fontsize=7)
    corners = _bounds(view, reference) @ display.T
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    mid, half = (lo + hi) / 2, float((hi - lo).max()) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.1)
    ax.tick_params(labelsize=5, pad=0)


def _bounds(view: FrameView, reference: np.ndarray) -> np.ndarray:
    """The 8 corners ``(8, 3)`` of a box around the bulk of the cloud, the cameras and the frames."""
    pts = view.points[view.valid].double()
    extra = torch.cat(
        [
            view.centre.double()[None],
            view.world_from_cam[:, :3, 3].double(),
            torch.from_numpy(reference[None, :3, 3]),
        ]
    )
    both = torch.cat([pts.quantile(0.02, dim=0)[None], pts.quantile(0.98, dim=0)[None], extra])
    lo, hi = both.min(dim=0).values.numpy(), both.max(dim=0).values.numpy()
    return np.array([[(lo, hi)[(i >> k) & 1][k] for k in range(3)] for i in range(8)])


def render_frame_figure(
    views: list[FrameView], path: str | Path, *, max_points: int = 3000, dpi: int = 72, title: str = ""
) -> Path:
    """PNG: top row, the prediction with the world frame at each input camera in turn (that reference frame
    as red axes at the origin, seen from behind the camera; the canonical frame as red, green and blue arrows
    at ``t̄``; the cameras as black triangles); bottom row, the same predictions expressed in the original
    frame, where the reference frame sits at its camera: for EPIO cloud and canonical frame coincide there."""
    import mpl_toolkits.mplot3d  # noqa: F401 - registers the 3d projection
    from matplotlib.figure import Figure

    n = len(views)
    fig = Figure(figsize=(3.6 * n, 7.2))
    length = _axis_length(views[0])
    for k, view in enumerate(views):
        ax = fig.add_subplot(2, n, k + 1, projection="3d")
        _draw(ax, view, np.eye(4), max_points=max_points, length=length, display=CAMERA_DISPLAY)
        ax.view_init(elev=25, azim=-65)
        ax.set_title(f"world frame at camera {view.reference}", fontsize=9)
        ax = fig.add_subplot(2, n, n + k + 1, projection="3d")
        reference = invert_se3(view.new_from_old).double().numpy()  # the reference camera, original frame
        _draw(
            ax, view.in_original_frame(), reference, max_points=max_points, length=length, display=np.eye(3)
        )
        ax.view_init(elev=25, azim=-65)
        ax.set_title("the same, in the original frame", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.text(
        0.5,
        0.008,
        "dashed red: the reference (world) frame; arrows e1 e2 e3: the predicted canonical frame at t̄; "
        "triangles: the input cameras",
        ha="center",
        fontsize=7,
    )
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.06, top=0.88, wspace=0.05, hspace=0.12)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path


def _axis_points(origin: np.ndarray, frame: np.ndarray, length: float, colours, count: int = 150):
    t = np.linspace(0.0, length, count)[:, None]
    pts = [origin + t * frame[:, k] for k in range(3)]
    rgb = [np.tile(np.asarray(colours[k], dtype=np.float64), (count, 1)) for k in range(3)]
    return np.concatenate(pts), np.concatenate(rgb)


def write_frame_ply(view: FrameView, path: str | Path) -> Path:
    """Binary PLY (Open3D) of the valid cloud points with their colours, the canonical frame's axes as red,
    green and blue points from ``t̄`` and the reference frame's as dark red points from the origin."""
    import open3d as o3d

    length = _axis_length(view)
    pts = [view.points[view.valid].double().numpy()]
    rgb = [view.colours[view.valid].double().numpy()]
    axes = _axis_points(np.zeros(3), np.eye(3), 0.6 * length, [(0.5, 0.0, 0.0)] * 3)
    pts.append(axes[0])
    rgb.append(axes[1])
    if view.frame is not None:
        axes = _axis_points(
            view.centre.double().numpy(),
            view.frame.double().numpy(),
            length,
            [(1, 0, 0), (0, 1, 0), (0, 0, 1)],
        )
        pts.append(axes[0])
        rgb.append(axes[1])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    cloud.colors = o3d.utility.Vector3dVector(np.concatenate(rgb))
    path = Path(path)
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"{path}: Open3D could not write the point cloud")
    return path


def write_frame_glb(view: FrameView, path: str | Path) -> Path:
    """GLB (trimesh) scene: the valid cloud points with their colours, the canonical frame as an axis triad
    (x red, y green, z blue) at ``t̄`` and a thinner triad for the reference frame at the origin."""
    import trimesh

    length = _axis_length(view)
    scene = trimesh.Scene()
    rgb = (view.colours[view.valid].double().numpy() * 255).round().astype(np.uint8)
    rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    scene.add_geometry(
        trimesh.PointCloud(view.points[view.valid].double().numpy(), colors=rgba), geom_name="points"
    )
    scene.add_geometry(
        trimesh.creation.axis(
            origin_size=0.01 * length, axis_radius=0.005 * length, axis_length=0.6 * length
        ),
        geom_name="reference_frame",
    )
    if view.frame is not None:
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = view.frame.double().numpy(), view.centre.double().numpy()
        scene.add_geometry(
            trimesh.creation.axis(
                origin_size=0.03 * length, axis_radius=0.012 * length, axis_length=length, transform=transform
            ),
            geom_name="canonical_frame",
        )
    path = Path(path)
    path.write_bytes(scene.export(file_type="glb"))
    return path

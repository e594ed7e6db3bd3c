"""Helpers shared by the data tests (a uniquely named module: pytest puts this folder on sys.path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
# The real COLMAP model lives BESIDE the repository (CI clones the repo with shared/ next to it).
KAPTURE_MODEL = REPO_ROOT.parent / "shared" / "data" / "kapture_maupertuis_colmap"


def camera_centre(cam_from_world: np.ndarray) -> np.ndarray:
    return -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]


def rotation_angle_deg(rotation: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))))


# --- COLMAP text models written by hand (independent of pycolmap) --------------------------------
def quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return np.array([w, x, y, z])


def write_colmap_text_model(
    model_dir: Path,
    image_dir: Path,
    *,
    model: str = "PINHOLE",
    params=None,
    width: int = 64,
    height: int = 48,
    num_images: int = 3,
    num_points: int = 40,
    seed: int = 0,
    write_images: bool = True,
):
    """A small consistent COLMAP text model: cameras on an arc looking at random points.

    Observations are exact projections (with SIMPLE_RADIAL distortion ``k`` when ``model`` is it).
    Returns ``(points (N, 3), cam_from_world list, K (3, 3))``.
    """
    from PIL import Image

    from equiperceiver.data.synthetic.camera_sampling import look_at

    rng = np.random.default_rng(seed)
    f, cx, cy = 50.0, width / 2, height / 2
    if params is None:
        params = {
            "SIMPLE_PINHOLE": [f, cx, cy],
            "PINHOLE": [f, f * 1.02, cx, cy],
            "SIMPLE_RADIAL": [f, cx, cy, 0.08],
            "OPENCV_FISHEYE": [f, f, cx, cy, 0.01, 0, 0, 0],
        }[model]
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL"):
        fx = fy = params[0]
        cx, cy = params[1], params[2]
    else:  # PINHOLE, OPENCV_FISHEYE: fx, fy, cx, cy, ...
        fx, fy, cx, cy = params[:4]
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    radial = params[3] if model == "SIMPLE_RADIAL" else 0.0
    points = rng.uniform([-1, -1, 4], [1, 1, 6], size=(num_points, 3))
    poses = []
    model_dir.mkdir(parents=True, exist_ok=True)
    image_dir.mkdir(parents=True, exist_ok=True)
    tracks = {i: [] for i in range(num_points)}
    image_lines = []
    for j in range(num_images):
        eye = np.array([-1.0 + j, 0.2 * j, 0.0])
        pose = look_at(eye, np.array([0, 0, 5.0]), up=np.array([0, -1.0, 0]))
        poses.append(pose)
        cam = points @ pose[:3, :3].T + pose[:3, 3]
        xn, yn = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        scale = 1 + radial * (xn**2 + yn**2)
        u, v = k[0, 0] * xn * scale + k[0, 2], k[1, 1] * yn * scale + k[1, 2]
        obs = []
        for i in range(num_points):
            if 0 <= u[i] < width and 0 <= v[i] < height:
                tracks[i].append((j + 1, len(obs)))
                obs.append(f"{u[i]:.10f} {v[i]:.10f} {i + 1}")
        q = quaternion_wxyz(pose[:3, :3])
        t = pose[:3, 3]
        name = f"im{j:02d}.png"
        image_lines.append(
            f"{j + 1} {' '.join(f'{x:.12f}' for x in q)} {' '.join(f'{x:.12f}' for x in t)} 1 {name}\n"
            + " ".join(obs)
            + "\n"
        )
        if write_images:
            Image.fromarray(rng.integers(0, 255, (height, width, 3), dtype=np.uint8)).save(image_dir / name)
    (model_dir / "cameras.txt").write_text(f"1 {model} {width} {height} {' '.join(str(p) for p in params)}\n")
    (model_dir / "images.txt").write_text("".join(image_lines))
    point_lines = []
    for i in range(num_points):
        if tracks[i]:
            track = " ".join(f"{a} {b}" for a, b in tracks[i])
            point_lines.append(
                f"{i + 1} {' '.join(f'{x:.12f}' for x in points[i])} 128 128 128 0.1 {track}\n"
            )
    (model_dir / "points3D.txt").write_text("".join(point_lines))
    return points, poses, k


# --- RGB-D layouts ------------------------------------------------------------------------------
def write_matrix(path: Path, matrix: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(" ".join(f"{x:.9g}" for x in row) for row in matrix) + "\n")


def write_scannet_scene(
    root: Path,
    renderer,
    cam_from_world: np.ndarray,
    *,
    color_size=(96, 128),
    depth_size=(48, 64),
    hfov_deg: float = 60.0,
) -> np.ndarray:
    """A ScanNet exported scene of rendered frames (colour JPG at ``color_size``, depth PNG mm at
    ``depth_size``).

    Returns the project-convention K at the depth resolution that the loader should recover.
    """
    from PIL import Image

    from equiperceiver.data.synthetic.camera_sampling import pinhole_intrinsics

    k_color = pinhole_intrinsics(height=color_size[0], width=color_size[1], hfov_deg=hfov_deg)
    k_color[0, 2] += 1.3  # an off-centre principal point, to catch convention slips
    sx, sy = depth_size[1] / color_size[1], depth_size[0] / color_size[0]
    k_depth = np.diag([sx, sy, 1.0]) @ k_color
    k_opencv = k_color.copy()
    k_opencv[:2, 2] -= 0.5  # ScanNet's files use OpenCV's convention (pixel centres at integers)
    intrinsic = np.eye(4)
    intrinsic[:3, :3] = k_opencv
    write_matrix(root / "intrinsic" / "intrinsic_color.txt", intrinsic)
    for sub in ("color", "depth", "pose"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(cam_from_world):
        colour = renderer.render(
            intrinsics=k_color, cam_from_world=pose, height=color_size[0], width=color_size[1]
        )
        depth = renderer.render(
            intrinsics=k_depth, cam_from_world=pose, height=depth_size[0], width=depth_size[1], shade=False
        ).depth
        Image.fromarray((colour.rgb * 255).round().astype(np.uint8)).save(
            root / "color" / f"{i}.jpg", quality=95
        )
        Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(root / "depth" / f"{i}.png")
        write_matrix(root / "pose" / f"{i}.txt", np.linalg.inv(pose))
    return k_depth


# --- a rendered capture through any COLMAP camera model -----------------------------------------
def write_camera_capture(
    out_dir: Path,
    camera,
    *,
    renderer,
    cam_from_world: np.ndarray,
    supersample: float | None = 1.5,
    points_per_view: int = 150,
    seed: int = 0,
) -> dict:
    """Render ``cam_from_world (V, 4, 4)`` through the pycolmap ``camera`` (any model) and write a COLMAP
    scene.

    With ``supersample`` each view is rendered by a pinhole camera ``supersample`` times finer than ``camera``
    at its centre and wide enough for all its rays, then warped to ``camera`` (pycolmap's ``cam_from_img``):
    colour bilinearly, z-depth nearest neighbour. ``supersample=None`` renders a pinhole ``camera`` directly.
    Writes ``out_dir/images/NNNN.png``, ``out_dir/depth/NNNN.npy`` (z-depth, metres) and the text model
    ``out_dir/sparse/`` with ``points_per_view`` sparse points per view (GT depth at random pixels, observed
    where they project unoccluded). Returns the folders, ``depth (V, H, W)`` and ``surface (M, 3)``: the GT
    surface points the cameras see (every second pixel).
    """
    from PIL import Image
    from scipy.ndimage import map_coordinates
    from scipy.spatial.transform import Rotation

    h, w = camera.height, camera.width
    v_idx, u_idx = np.mgrid[0:h, 0:w]
    centres = np.stack([u_idx.ravel() + 0.5, v_idx.ravel() + 0.5], axis=1).astype(np.float64)
    rays = np.asarray(camera.cam_from_img(centres), dtype=np.float64).reshape(h, w, 2)
    if supersample is None:
        k_src = np.asarray(camera.calibration_matrix(), dtype=np.float64)
        size_src = (h, w)
    else:
        f = supersample * float(camera.mean_focal_length())
        cx, cy = f * np.abs(rays[..., 0]).max() + 2, f * np.abs(rays[..., 1]).max() + 2
        k_src = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        size_src = (int(np.ceil(2 * cy)), int(np.ceil(2 * cx)))
    image_dir, depth_dir, model_dir = out_dir / "images", out_dir / "depth", out_dir / "sparse"
    for folder in (image_dir, depth_dir, model_dir):
        folder.mkdir(parents=True, exist_ok=True)
    names, depths = [], []
    for i, pose in enumerate(cam_from_world):
        r = renderer.render(intrinsics=k_src, cam_from_world=pose, height=size_src[0], width=size_src[1])
        if supersample is None:
            rgb, depth = r.rgb, r.depth
        else:  # source pixel coordinates of each target pixel centre (centres at +0.5)
            su, sv = k_src[0, 0] * rays[..., 0] + k_src[0, 2], k_src[1, 1] * rays[..., 1] + k_src[1, 2]
            rgb = np.stack(
                [
                    map_coordinates(r.rgb[..., c], [sv - 0.5, su - 0.5], order=1, mode="nearest")
                    for c in range(3)
                ],
                axis=-1,
            )
            depth = r.depth[
                np.clip(np.floor(sv).astype(int), 0, size_src[0] - 1),
                np.clip(np.floor(su).astype(int), 0, size_src[1] - 1),
            ]
        name = f"{i:04d}.png"
        Image.fromarray((np.clip(rgb, 0, 1) * 255).round().astype(np.uint8)).save(image_dir / name)
        np.save(depth_dir / f"{i:04d}.npy", depth.astype(np.float32))
        names.append(name)
        depths.append(depth.astype(np.float64))
    depths = np.stack(depths)

    def lift(view: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        z = depths[view, rows, cols]
        cam = np.concatenate([rays[rows, cols], np.ones((len(z), 1))], axis=1) * z[:, None]
        world_from_cam = np.linalg.inv(cam_from_world[view])
        return cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]

    rng = np.random.default_rng(seed)
    points, surface = [], []
    for view in range(len(names)):
        rows, cols = np.nonzero(depths[view] > 0)
        pick = rng.choice(len(rows), size=min(points_per_view, len(rows)), replace=False)
        points.append(lift(view, rows[pick], cols[pick]))
        every = (rows % 2 == 0) & (cols % 2 == 0)
        surface.append(lift(view, rows[every], cols[every]))
    points = np.concatenate(points)
    tracks: list[list[str]] = [[] for _ in points]
    image_lines = []
    for view, (name, pose) in enumerate(zip(names, cam_from_world)):
        cam = points @ pose[:3, :3].T + pose[:3, 3]
        xy = np.asarray(camera.img_from_cam(cam), dtype=np.float64)
        ok = np.isfinite(xy).all(axis=1) & (cam[:, 2] > 0)
        col = np.floor(np.where(ok, xy[:, 0], -1)).astype(int)
        row = np.floor(np.where(ok, xy[:, 1], -1)).astype(int)
        ok &= (col >= 0) & (col < w) & (row >= 0) & (row < h)
        seen = np.zeros(len(points))
        seen[ok] = depths[view, row[ok], col[ok]]
        ok &= (seen > 0) & (np.abs(seen - cam[:, 2]) < 0.01 * cam[:, 2])
        obs = []
        for i in np.flatnonzero(ok):
            tracks[i].append(f"{view + 1} {len(obs)}")
            obs.append(f"{xy[i, 0]:.9f} {xy[i, 1]:.9f} {i + 1}")
        x, y, z, qw = Rotation.from_matrix(pose[:3, :3]).as_quat()
        numbers = " ".join(f"{q:.17g}" for q in (qw, x, y, z, *pose[:3, 3]))
        image_lines.append(f"{view + 1} {numbers} 1 {name}\n{' '.join(obs)}\n")
    params = " ".join(f"{p:.17g}" for p in camera.params)
    (model_dir / "cameras.txt").write_text(f"1 {camera.model.name} {w} {h} {params}\n")
    (model_dir / "images.txt").write_text("".join(image_lines))
    (model_dir / "points3D.txt").write_text(
        "".join(
            f"{i + 1} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g} 128 128 128 0.1 {' '.join(tr)}\n"
            for i, (p, tr) in enumerate(zip(points, tracks))
            if tr
        )
    )
    return {
        "image_dir": image_dir,
        "depth_dir": depth_dir,
        "model_dir": model_dir,
        "depth": depths,
        "surface": np.concatenate(surface),
    }

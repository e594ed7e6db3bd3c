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


def write_colmap_text_model(model_dir: Path, image_dir: Path, *, model: str = "PINHOLE", params=None,
                            width: int = 64, height: int = 48, num_images: int = 3, num_points: int = 40,
                            seed: int = 0, write_images: bool = True):
    """A small consistent COLMAP text model: cameras on an arc looking at random points.

    Observations are exact projections (with SIMPLE_RADIAL distortion ``k`` when ``model`` is it).
    Returns ``(points (N, 3), cam_from_world list, K (3, 3))``.
    """
    from PIL import Image

    from equiperceiver.data.synthetic.cameras import look_at

    rng = np.random.default_rng(seed)
    f, cx, cy = 50.0, width / 2, height / 2
    if params is None:
        params = {"SIMPLE_PINHOLE": [f, cx, cy], "PINHOLE": [f, f * 1.02, cx, cy], "SIMPLE_RADIAL": [f, cx, cy, 0.08],
                  "OPENCV_FISHEYE": [f, f, cx, cy, 0.01, 0, 0, 0]}[model]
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
        image_lines.append(f"{j + 1} {' '.join(f'{x:.12f}' for x in q)} {' '.join(f'{x:.12f}' for x in t)} 1 {name}\n"
                           + " ".join(obs) + "\n")
        if write_images:
            Image.fromarray(rng.integers(0, 255, (height, width, 3), dtype=np.uint8)).save(image_dir / name)
    (model_dir / "cameras.txt").write_text(f"1 {model} {width} {height} {' '.join(str(p) for p in params)}\n")
    (model_dir / "images.txt").write_text("".join(image_lines))
    point_lines = []
    for i in range(num_points):
        if tracks[i]:
            track = " ".join(f"{a} {b}" for a, b in tracks[i])
            point_lines.append(f"{i + 1} {' '.join(f'{x:.12f}' for x in points[i])} 128 128 128 0.1 {track}\n")
    (model_dir / "points3D.txt").write_text("".join(point_lines))
    return points, poses, k

"""Undistortion to PINHOLE (pycolmap): every distorted model COLMAP has, one pixel map for images and
depth."""

from __future__ import annotations

import numpy as np
import pytest
from data_helpers import write_colmap_text_model

from equiperceiver.data.colmap import load_colmap
from equiperceiver.data.undistort import Undistortion, acts_as_pinhole

W, H, F = 96, 72, 60.0
# a few percent of distortion for each model's extra parameters (FOV: omega in radians)
MODELS = {
    "SIMPLE_RADIAL": [-0.08],
    "RADIAL": [-0.08, 0.01],
    "OPENCV": [-0.08, 0.01, 0.002, -0.001],
    "FULL_OPENCV": [-0.08, 0.01, 0.002, -0.001, 0.001, 0.0, 0.0, 0.0],
    "OPENCV_FISHEYE": [0.05, 0.01, 0.0, 0.0],
    "SIMPLE_RADIAL_FISHEYE": [0.05],
    "RADIAL_FISHEYE": [0.05, 0.01],
    "FOV": [0.9],
    "THIN_PRISM_FISHEYE": [0.05, 0.01, 0.002, -0.001, 0.0, 0.0, 0.001, 0.001],
    "FISHEYE": [],
}


def _camera(model: str):
    import pycolmap

    camera = pycolmap.Camera.create_from_model_name(1, model, F, W, H)
    params = np.asarray(camera.params, dtype=np.float64)
    params[camera.extra_params_idxs()] = MODELS[model]
    camera.params = params
    return camera


def _smooth_image(seed: int = 0) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    noise = gaussian_filter(np.random.default_rng(seed).random((H, W, 3)), (2.5, 2.5, 0))
    return ((noise - noise.min()) / (noise.max() - noise.min()) * 255).round().astype(np.uint8)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_images_and_depth_share_one_pixel_map(model):
    """pycolmap's bilinear image undistortion equals bilinear sampling at `source_pixels` (to uint8 rounding);
    half a pixel off it is far worse, so the depth maps (sampled at the same points) line up with the
    images."""
    from scipy.ndimage import map_coordinates

    camera = _camera(model)
    assert not acts_as_pinhole(camera)
    und = Undistortion(camera)
    assert und.pinhole.model.name == "PINHOLE"
    rgb = _smooth_image()
    out = und.image(rgb).astype(np.float64)
    src = und.source_pixels()
    assert out.shape[:2] == src.shape[:2] == und.pinhole_size
    inside = (
        np.isfinite(src).all(-1)
        & (src[..., 0] > 1)
        & (src[..., 0] < W - 1)
        & (src[..., 1] > 1)
        & (src[..., 1] < H - 1)
    )
    assert inside.mean() > 0.8
    errors = []
    for shift in (0.0, 0.5):
        mine = np.stack(
            [
                map_coordinates(
                    rgb[..., c].astype(np.float64),
                    [src[..., 1] - 0.5 + shift, src[..., 0] - 0.5 + shift],
                    order=1,
                )
                for c in range(3)
            ],
            axis=-1,
        )
        errors.append(np.abs(mine - out)[inside].max())
    assert errors[0] <= 0.5 + 1e-3 and errors[1] > 4 * errors[0] + 1, errors

    # depth: nearest neighbour at the same points, values copied, never blended; 0 outside the distorted image
    depth = np.where(np.arange(W)[None, :] < W // 2, 1.5, 3.0).astype(np.float32) * np.ones(
        (H, 1), np.float32
    )
    out_depth = und.depth(depth)
    assert set(np.unique(out_depth)) <= {0.0, 1.5, 3.0}
    col = np.floor(src[..., 0])
    np.testing.assert_array_equal(out_depth[inside], np.where(col[inside] < W // 2, 1.5, 3.0))


def test_zero_distortion_is_used_as_it_is_but_fisheye_is_not():
    import pycolmap

    radial = pycolmap.Camera.create_from_model_name(1, "SIMPLE_RADIAL", F, W, H)  # k = 0
    assert acts_as_pinhole(radial)
    assert not acts_as_pinhole(
        pycolmap.Camera.create_from_model_name(1, "FISHEYE", F, W, H)
    )  # no extra params


def test_fisheye_model_loads_undistorted_with_its_depth(tmp_path, capsys):
    """A tilted plane's depth, given at the fisheye image (at 2x its resolution), follows the images: each
    pinhole pixel holds the plane's depth along a ray within a source pixel of its own; observations
    reproject."""
    camera = _camera("OPENCV_FISHEYE")
    write_colmap_text_model(
        tmp_path / "sparse",
        tmp_path / "images",
        model="OPENCV_FISHEYE",
        params=list(camera.params),
        width=W,
        height=H,
    )
    scene = load_colmap(tmp_path / "sparse", tmp_path / "images", max_image_side=80)
    err = capsys.readouterr().err
    assert (
        err.count("\n") == 1 and "cameras.txt: undistorting camera 1 (OPENCV_FISHEYE 96x72 -> PINHOLE" in err
    )
    assert scene.camera_models == ["OPENCV_FISHEYE"] * 3 and max(scene.views.image_size) == 80
    assert scene.undistortions[0] is not None and scene.camera_sizes[0] == (H, W)

    # plane n . X = 2 in camera coordinates; depth at the pixel centres of a 2x depth file
    normal = np.array([0.3, -0.2, 1.0])
    v, u = np.mgrid[0 : 2 * H, 0 : 2 * W]
    centres = np.stack([(u.ravel() + 0.5) / 2, (v.ravel() + 0.5) / 2], axis=1)
    rays = np.concatenate([camera.cam_from_img(centres), np.ones((len(centres), 1))], axis=1)
    depth = (2.0 / (rays @ normal)).reshape(2 * H, 2 * W).astype(np.float32)
    fitted = scene.fit_depth(0, depth, "depth/im00.npy")
    assert fitted.shape == tuple(scene.views.image_size)
    k = scene.views.intrinsics[0].double().numpy()
    h, w = fitted.shape
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u.ravel() + 0.5, v.ravel() + 0.5, np.ones(h * w)], axis=1)
    expected = (2.0 / ((pix @ np.linalg.inv(k).T) @ normal)).reshape(h, w)
    valid = fitted > 0
    assert valid.mean() > 0.8
    assert np.median(np.abs(fitted[valid] / expected[valid] - 1)) < 0.01
    with pytest.raises(ValueError, match=r"depth/im00\.npy: depth map is 10x10 .* aspect ratios differ"):
        scene.fit_depth(0, np.ones((10, 10), np.float32), "depth/im00.npy")

"""Rays, camera centres, SE(3) helpers and their input checks."""

import pytest
import torch

from equiperceiver.geometry import (
    apply_world_change,
    check_rotation,
    invert_se3,
    pixel_grid,
    pixel_rays,
    random_rotation,
    random_se3,
    rays_from_pixels,
)


def test_invert_and_random_se3(float64):
    world_from_cam = random_se3(5, translation_scale=2.0)
    eye = torch.eye(4).expand(5, 4, 4)
    assert torch.allclose(world_from_cam @ invert_se3(world_from_cam), eye)
    check_rotation(world_from_cam[..., :3, :3])
    gen = torch.Generator().manual_seed(3)
    a = random_rotation(4, generator=gen)
    b = random_rotation(4, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    check_rotation(a)


def test_rays_point_at_the_pixel_they_come_from(float64):
    """Project a point along a pixel's ray back into the camera: it lands on that pixel centre."""
    k = torch.tensor([[[50.0, 0, 15.5], [0, 60.0, 12.0], [0, 0, 1]]])
    world_from_cam = random_se3(1, translation_scale=1.0)
    cam_from_world = invert_se3(world_from_cam)
    rays, centres = pixel_rays(k[None], cam_from_world[None], 24, 32)
    assert rays.shape == (1, 1, 24, 32, 3) and centres.shape == (1, 1, 3)
    assert torch.allclose(centres[0, 0], world_from_cam[0, :3, 3])
    assert torch.allclose(rays.norm(dim=-1), torch.ones(()))
    points = centres[0, 0] + 2.5 * rays[0, 0]  # (24, 32, 3)
    cam = (cam_from_world[0, :3, :3] @ points.reshape(-1, 3).T).T + cam_from_world[0, :3, 3]
    uv = (k[0] @ cam.T).T
    uv = uv[:, :2] / uv[:, 2:]
    assert torch.allclose(uv.reshape(24, 32, 2), pixel_grid(24, 32))
    assert torch.allclose(pixel_grid(24, 32)[0, 0], torch.tensor([0.5, 0.5]))


def test_strided_grid_samples_block_centres():
    grid = pixel_grid(8, 12, stride=4)
    assert grid.shape == (2, 3, 2)
    assert torch.allclose(grid[0, 0], torch.tensor([2.0, 2.0])) and torch.allclose(
        grid[1, 2], torch.tensor([10.0, 6.0])
    )


def _ray_world_change_errors(rays_of) -> dict:
    """Under a world change ``g``: ``rays`` ``|r(g x) - R r(x)|``, ``centres`` ``|c(g x) - (R c(x) + t)|`` and
    ``moved`` ``|r(g x) - r(x)|`` (the rays do move), for ``rays_of(world_from_cam) -> (rays, centres)``."""
    world_from_cam = random_se3(1, 2)
    g = random_se3(translation_scale=3.0)
    rays, centres = rays_of(world_from_cam)
    rays_g, centres_g = rays_of(apply_world_change(world_from_cam, g))
    return {
        "rays": float((rays_g - rays @ g[:3, :3].T).abs().max()),
        "centres": float((centres_g - (centres @ g[:3, :3].T + g[:3, 3])).abs().max()),
        "moved": float((rays_g - rays).abs().max()),
    }


K = torch.tensor([[40.0, 0, 8], [0, 40.0, 8], [0, 0, 1]], dtype=torch.float64).expand(1, 2, 3, 3)


def test_world_change_moves_rays_and_centres(float64):
    err = _ray_world_change_errors(lambda w: pixel_rays(K, invert_se3(w), 16, 16))
    assert err["rays"] <= 1e-12 and err["centres"] <= 1e-12, err
    assert err["moved"] > 0.1, err


def test_rays_of_the_uninverted_pose_fail_the_same_check(float64):
    """Negative control: world_from_cam passed where cam_from_world belongs (rays R^T K^-1 p)."""
    err = _ray_world_change_errors(lambda w: pixel_rays(K, w, 16, 16))
    assert err["rays"] > 0.1 and err["centres"] > 0.1, err


def test_bad_geometry_inputs_raise_clear_errors():
    k = torch.tensor([[[40.0, 0, 8], [0, 40.0, 8], [0, 0, 1]]])
    good = invert_se3(random_se3(1))
    with pytest.raises(ValueError, match="focal lengths fx, fy > 0"):
        rays_from_pixels(torch.zeros(1, 4, 2), k * torch.tensor([0.0, 1, 1])[:, None], good)
    sheared = good.clone()
    sheared[0, 0, 1] += 0.3
    with pytest.raises(ValueError, match="orthonormal"):
        pixel_rays(k[None], sheared[None], 8, 8)
    reflected = good.clone()
    reflected[0, :3, 0] *= -1
    with pytest.raises(ValueError, match="det"):
        check_rotation(reflected[:, :3, :3])
    with pytest.raises(ValueError, match="non-finite"):
        rays_from_pixels(torch.full((1, 2, 2), float("nan")), k, good)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        check_rotation(torch.eye(4))

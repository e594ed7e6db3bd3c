"""resize_views keeps geometry: a pixel centre's ray is the same before and after resizing."""

import torch

from equiperceiver.containers import Views
from equiperceiver.data.transforms import resize_views
from equiperceiver.geometry import invert_se3, pixel_rays, random_se3


def test_resize_views_scales_intrinsics_consistently():
    k = torch.tensor([[[50.0, 0, 33.0], [0, 52.0, 23.5], [0, 0, 1]]]).double()
    views = Views(
        images=torch.rand(1, 3, 48, 64).double(),
        intrinsics=k,
        cam_from_world=invert_se3(random_se3(1, dtype=torch.float64)),
        depth=torch.rand(1, 48, 64).double() + 1,
        mask=torch.ones(1, 48, 64, dtype=torch.bool),
    )
    small = resize_views(views, (24, 32))
    assert (
        small.images.shape == (1, 3, 24, 32)
        and small.depth.shape == (1, 24, 32)
        and small.mask.dtype == torch.bool
    )
    # the ray through small pixel (i, j) equals the ray through the centre of the 2x2 block it covers
    rays_big, _ = pixel_rays(views.intrinsics[None], views.cam_from_world[None], 48, 64, stride=2)
    rays_small, _ = pixel_rays(small.intrinsics[None], small.cam_from_world[None], 24, 32)
    assert torch.allclose(rays_big, rays_small, atol=1e-12)
    assert resize_views(views, (48, 64)) is views

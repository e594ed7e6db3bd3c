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


def test_resize_views_of_a_batch_equals_each_sample_resized():
    """Batched views ``(B, V, ...)`` resize as each sample alone; depth and mask are nearest samples of
    the source (no depth blended across an edge), as :func:`resize_depth`."""
    import numpy as np

    from equiperceiver.data.transforms import resize_depth

    gen = torch.Generator().manual_seed(0)
    k = torch.tensor([[50.0, 0, 33.0], [0, 52.0, 23.5], [0, 0, 1]]).expand(3, 2, 3, 3)
    depth = torch.rand(3, 2, 48, 64, generator=gen) + 1
    views = Views(
        images=torch.rand(3, 2, 3, 48, 64, generator=gen),
        intrinsics=k.clone(),
        cam_from_world=invert_se3(random_se3(6, dtype=torch.float32)).reshape(3, 2, 4, 4),
        depth=depth,
        mask=depth > 1.5,
    )
    small = resize_views(views, (24, 40))
    for b in range(3):
        one = resize_views(
            Views(
                images=views.images[b],
                intrinsics=views.intrinsics[b],
                cam_from_world=views.cam_from_world[b],
                depth=views.depth[b],
                mask=views.mask[b],
            ),
            (24, 40),
        )
        assert torch.equal(small.images[b], one.images) and torch.equal(small.intrinsics[b], one.intrinsics)
        assert torch.equal(small.depth[b], one.depth) and torch.equal(small.mask[b], one.mask)
        for v in range(2):
            expected = resize_depth(views.depth[b, v].numpy(), (24, 40))
            assert np.array_equal(small.depth[b, v].numpy(), expected)
            assert np.isin(expected, views.depth[b, v].numpy()).all()

"""Photometric augmentation: deterministic per generator, shape and range kept, identity when disabled."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from equiperceiver.data.augment import AugmentConfig, augment_batch, augment_views


def _images(seed=0, v=2, h=24, w=32):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(v, 3, h, w, generator=g)


def test_same_generator_state_same_result_other_seed_other_result():
    x = _images()
    a = augment_views(x, AugmentConfig(), torch.Generator().manual_seed(3))
    b = augment_views(x, AugmentConfig(), torch.Generator().manual_seed(3))
    c = augment_views(x, AugmentConfig(p_none=0.0), torch.Generator().manual_seed(4))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(a, c)


def test_shape_dtype_and_range_kept_and_views_differ():
    x = _images(v=4)
    cfg = AugmentConfig(p_none=0.0, p_jpeg=1.0, p_blur=1.0)
    out = augment_views(x, cfg, torch.Generator().manual_seed(0))
    assert out.shape == x.shape and out.dtype == torch.float32
    assert out.min() >= 0 and out.max() <= 1
    delta = (out - x).abs().mean(dim=(1, 2, 3))
    assert (delta > 1e-3).all(), "every view changes"
    assert len(set((delta * 1e4).round().tolist())) == 4, "views are augmented independently"


def test_disabled_is_the_identity_and_batches_use_their_generators():
    x = _images()
    assert augment_views(x, AugmentConfig(enabled=False), torch.Generator()) is x
    batch = torch.stack([x, _images(1)])
    gens = lambda: [torch.Generator().manual_seed(s) for s in (5, 6)]  # noqa: E731
    out = augment_batch(batch, AugmentConfig(), gens())
    torch.testing.assert_close(
        out[1], augment_views(batch[1], AugmentConfig(), torch.Generator().manual_seed(6))
    )
    none = dataclasses.replace(AugmentConfig(), p_none=1.0)
    torch.testing.assert_close(augment_batch(batch, none, gens()), batch)


def test_blur_lowers_local_contrast_and_noise_raises_it():
    x = _images(v=1, h=48, w=48)
    quiet = dict(
        p_none=0.0, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, gamma_range=(1.0, 1.0), p_jpeg=0.0
    )
    blur = AugmentConfig(
        **quiet,
        p_blur=1.0,
        blur_sigma_range=(1.0, 1.0),
        noise_std_range=(0.0, 0.0),
        shot_noise_range=(0.0, 0.0),
    )
    noise = AugmentConfig(**quiet, p_blur=0.0, noise_std_range=(0.05, 0.05), shot_noise_range=(0.0, 0.0))
    tv = lambda y: (y[..., 1:] - y[..., :-1]).abs().mean()  # noqa: E731
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    smooth = torch.full((1, 3, 48, 48), 0.5)
    assert tv(augment_views(x, blur, g())) < 0.6 * tv(x)
    assert tv(augment_views(smooth, noise, g())) > 0.02


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="jpeg_quality_range|JPEG"):
        AugmentConfig(jpeg_quality_range=(0, 200))
    with pytest.raises(ValueError, match="p_blur"):
        AugmentConfig(p_blur=1.5)
    with pytest.raises(ValueError, match=r"\(V, 3, H, W\)"):
        augment_views(torch.zeros(3, 8, 8), AugmentConfig(), torch.Generator())

"""Photometric augmentation of training images, per view and deterministic in a ``torch.Generator``.

Real photos of one scene differ in exposure, white balance, sharpness, noise and compression; this
turns a clean render into such a photo. Applied per view independently (in camera-pipeline order:
optical blur, sensor noise, colour jitter and gamma, JPEG), each view skipped with ``p_none``.
Geometry (intrinsics, poses, depth) is untouched, so it is for training only.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True, kw_only=True)
class AugmentConfig:
    """Ranges of the photometric augmentation (each drawn uniformly per view).

    Fields:
        enabled: False returns the images unchanged.
        p_none: share of views left untouched.
        brightness, contrast, saturation: multiplicative factors are drawn in ``[1 - x, 1 + x]``.
        hue: hue shift in turns (fraction of the colour circle), drawn in ``[-hue, hue]``.
        gamma_range: exponent applied to the image.
        p_blur, blur_sigma_range: share of blurred views and the Gaussian sigma (pixels).
        noise_std_range: Gaussian read noise (image units); shot_noise_range: Poisson-like noise whose
            variance grows with intensity, ``std = k * sqrt(x)``.
        p_jpeg, jpeg_quality_range: share of JPEG-compressed views (Pillow) and their quality.
    """

    enabled: bool = True
    p_none: float = 0.1
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.3
    hue: float = 0.02
    gamma_range: tuple[float, float] = (0.8, 1.25)
    p_blur: float = 0.3
    blur_sigma_range: tuple[float, float] = (0.3, 1.2)
    noise_std_range: tuple[float, float] = (0.0, 0.02)
    shot_noise_range: tuple[float, float] = (0.0, 0.03)
    p_jpeg: float = 0.5
    jpeg_quality_range: tuple[int, int] = (30, 95)

    def __post_init__(self) -> None:
        for name in ("p_none", "p_blur", "p_jpeg", "brightness", "contrast", "saturation"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(
                    f"AugmentConfig.{name}: expected a value in [0, 1], got {getattr(self, name)}"
                )
        if not 0 <= self.hue <= 0.5:
            raise ValueError(f"AugmentConfig.hue: expected a shift in [0, 0.5] turns, got {self.hue}")
        for name in (
            "gamma_range",
            "blur_sigma_range",
            "noise_std_range",
            "shot_noise_range",
            "jpeg_quality_range",
        ):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"AugmentConfig.{name}: expected 0 <= lo <= hi, got {(lo, hi)}")
        if (
            self.gamma_range[0] <= 0
            or not 1 <= self.jpeg_quality_range[0] <= self.jpeg_quality_range[1] <= 100
        ):
            raise ValueError("AugmentConfig: gamma must be positive and JPEG quality within 1..100")


def augment_views(images: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """Augment float images ``(V, 3, H, W)`` in [0, 1], each view independently; returns a new tensor
    ``(V, 3, H, W)`` in [0, 1] (the input itself when ``cfg.enabled`` is False). The result depends only on
    the images, ``cfg`` and the generator's state."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"augment_views: expected images (V, 3, H, W), got {tuple(images.shape)}")
    if not cfg.enabled:
        return images
    return torch.stack([_augment_one(view, cfg, generator) for view in images])


def augment_batch(
    images: torch.Tensor, cfg: AugmentConfig, generators: list[torch.Generator]
) -> torch.Tensor:
    """:func:`augment_views` per sample of a batch ``(B, V, 3, H, W)``, sample ``b`` with
    ``generators[b]``."""
    if not cfg.enabled:
        return images
    return torch.stack(
        [augment_views(sample, cfg, gen) for sample, gen in zip(images, generators, strict=True)]
    )


def _uniform(generator: torch.Generator, lo: float, hi: float) -> float:
    return float(lo + (hi - lo) * torch.rand((), generator=generator, dtype=torch.float64))


def _augment_one(x: torch.Tensor, cfg: AugmentConfig, g: torch.Generator) -> torch.Tensor:
    import kornia

    # Draw every parameter first, so each view uses the same number of draws whatever is skipped.
    u = torch.rand(4, generator=g, dtype=torch.float64).tolist()  # none, blur, jpeg, spare
    brightness = _uniform(g, 1 - cfg.brightness, 1 + cfg.brightness)
    contrast = _uniform(g, 1 - cfg.contrast, 1 + cfg.contrast)
    saturation = _uniform(g, 1 - cfg.saturation, 1 + cfg.saturation)
    hue = _uniform(g, -cfg.hue, cfg.hue)
    gamma = float(np.exp(_uniform(g, *np.log(cfg.gamma_range))))
    sigma = _uniform(g, *cfg.blur_sigma_range)
    read_std = _uniform(g, *cfg.noise_std_range)
    shot = _uniform(g, *cfg.shot_noise_range)
    quality = int(round(_uniform(g, *cfg.jpeg_quality_range)))
    noise = torch.randn(x.shape, generator=g, dtype=torch.float32)
    if u[0] < cfg.p_none:
        return x.clone()

    x = x.float()
    if u[1] < cfg.p_blur and sigma > 0:
        k = 2 * int(np.ceil(2.5 * sigma)) + 1
        x = kornia.filters.gaussian_blur2d(x[None], (k, k), (sigma, sigma), border_type="reflect")[0]
    x = (x + noise * torch.sqrt(read_std**2 + shot**2 * x.clamp(min=0))).clamp(0, 1)
    x = x * brightness
    mean = (0.299 * x[0] + 0.587 * x[1] + 0.114 * x[2]).mean()
    x = (x - mean) * contrast + mean
    grey = (0.299 * x[0] + 0.587 * x[1] + 0.114 * x[2])[None]
    x = ((x - grey) * saturation + grey).clamp(0, 1)
    if hue != 0:
        x = kornia.enhance.adjust_hue(x[None], 2 * np.pi * hue)[0]
    x = x.clamp(0, 1) ** gamma
    if u[2] < cfg.p_jpeg:
        x = _jpeg(x, quality)
    return x.clamp(0, 1)


def _jpeg(x: torch.Tensor, quality: int) -> torch.Tensor:
    """JPEG round trip through Pillow at ``quality`` (8-bit, 4:2:0 chroma as cameras write it)."""
    from PIL import Image

    array = (x.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="JPEG", quality=quality)
    buffer.seek(0)
    decoded = np.asarray(Image.open(buffer).convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(decoded).permute(2, 0, 1).contiguous()

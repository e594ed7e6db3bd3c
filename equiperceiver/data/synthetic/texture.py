"""Procedural solid textures: an albedo evaluated at 3D surface points, so every view of a point agrees.

Each surface gets a :class:`Texture` (a pattern, a 3-colour palette and frequencies). All patterns
carry multi-scale value noise down to a few centimetres, because SIFT needs corners and blobs at
several scales: FIELD-NOTES measured that smooth textures give too few keypoints for COLMAP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PATTERNS = ("fbm", "marble", "checker", "spots", "stripes")


@dataclass(frozen=True, kw_only=True)
class Texture:
    """Parameters of one surface's solid texture.

    Fields:
        pattern: one of :data:`PATTERNS`.
        palette: ``(3, 3)`` RGB colours in [0, 1] the pattern blends between.
        frequency: cycles per metre of the pattern's base layer.
        detail_frequency: cycles per metre of the finest brightness-noise octave's parent.
        axis: ``(3,)`` unit vector orienting stripes and marble veins.
        seed: decorrelates the noise of different surfaces.
    """

    pattern: str
    palette: np.ndarray
    frequency: float
    detail_frequency: float
    axis: np.ndarray
    seed: int


def random_texture(rng: np.random.Generator, *, pattern: str | None = None) -> Texture:
    """A random texture: random pattern (unless given), saturated-enough palette, base frequency 1.5-6 cycles/m."""
    pattern = pattern or PATTERNS[rng.integers(len(PATTERNS))]
    if pattern not in PATTERNS:
        raise ValueError(f"pattern: expected one of {PATTERNS}, got {pattern!r}")
    hue = rng.uniform(0, 1)
    hues = (hue + np.array([0.0, rng.uniform(0.08, 0.5), rng.uniform(0.5, 0.9)])) % 1.0
    sat = rng.uniform(0.25, 0.9, size=3)
    val = np.array([rng.uniform(0.15, 0.4), rng.uniform(0.5, 0.75), rng.uniform(0.8, 1.0)])
    palette = _hsv_to_rgb(hues, sat, val)
    axis = rng.normal(size=3)
    return Texture(
        pattern=pattern,
        palette=palette,
        frequency=float(rng.uniform(1.5, 6.0)),
        detail_frequency=float(rng.uniform(8.0, 16.0)),
        axis=axis / np.linalg.norm(axis),
        seed=int(rng.integers(2**31)),
    )


def evaluate(texture: Texture, points: np.ndarray) -> np.ndarray:
    """Albedo ``(N, 3)`` in [0, 1] at world points ``(N, 3)`` (metres)."""
    p = np.asarray(points, dtype=np.float64)
    f, seed = texture.frequency, texture.seed
    if texture.pattern == "fbm":
        t = fbm(p * f, seed=seed, octaves=4)
    elif texture.pattern == "marble":
        warp = fbm(p * f, seed=seed, octaves=4)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * f * (p @ texture.axis) + 6.0 * warp)
    elif texture.pattern == "checker":
        cells = np.floor(p * f + 0.05 * fbm(p * 4 * f, seed=seed, octaves=2)[:, None]).astype(np.int64).sum(-1)
        t = 0.15 + 0.7 * (cells % 2) + 0.3 * (fbm(p * 2 * f, seed=seed + 1, octaves=3) - 0.5)
    elif texture.pattern == "spots":
        t = (fbm(p * f, seed=seed, octaves=3) > 0.52).astype(np.float64)
        t = 0.8 * t + 0.2 * fbm(p * 3 * f, seed=seed + 1, octaves=3)
    elif texture.pattern == "stripes":
        phase = f * (p @ texture.axis) + 0.4 * fbm(p * f, seed=seed, octaves=3)
        t = 0.2 + 0.6 * (np.floor(2 * phase) % 2) + 0.2 * fbm(p * 2 * f, seed=seed + 1, octaves=2)
    else:
        raise ValueError(f"unknown texture pattern {texture.pattern!r}")
    colour = _ramp(texture.palette, np.clip(t, 0.0, 1.0))
    # Fine multi-scale brightness noise: the keypoints SIFT finds at every distance.
    detail = fbm(p * texture.detail_frequency, seed=seed + 7, octaves=3)
    return np.clip(colour * (0.65 + 0.7 * detail)[:, None], 0.0, 1.0)


def fbm(points: np.ndarray, *, seed: int, octaves: int, lacunarity: float = 2.03, gain: float = 0.5) -> np.ndarray:
    """Fractal value noise in [0, 1] at ``points (N, 3)`` (lattice units); each octave is rotated to hide the lattice."""
    total = np.zeros(points.shape[0])
    amplitude, norm = 1.0, 0.0
    p = points
    for octave in range(octaves):
        total += amplitude * value_noise(p, seed=seed + 1013 * octave)
        norm += amplitude
        amplitude *= gain
        p = (p @ _OCTAVE_ROTATION.T) * lacunarity + 17.31
    return total / norm


def value_noise(points: np.ndarray, *, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1]: hashed lattice values, trilinear with a quintic fade; ``(N, 3) -> (N,)``."""
    cell = np.floor(points)
    frac = points - cell
    fade = frac * frac * frac * (frac * (frac * 6.0 - 15.0) + 10.0)
    with np.errstate(over="ignore"):
        # Per-axis hash terms of the two lattice planes; a corner's hash mixes one term per axis.
        terms = [
            [(cell[:, axis].astype(np.int64) + d).astype(np.uint32) * _PRIMES[axis] for d in (0, 1)]
            for axis in range(3)
        ]
    seed32 = np.uint32(seed & 0xFFFFFFFF)
    corner = {(dx, dy, dz): _mix(terms[0][dx] ^ terms[1][dy] ^ terms[2][dz] ^ seed32)
              for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)}
    fx, fy, fz = fade[:, 0], fade[:, 1], fade[:, 2]
    lerp = lambda a, b, t: a + t * (b - a)
    x00 = lerp(corner[0, 0, 0], corner[1, 0, 0], fx)
    x10 = lerp(corner[0, 1, 0], corner[1, 1, 0], fx)
    x01 = lerp(corner[0, 0, 1], corner[1, 0, 1], fx)
    x11 = lerp(corner[0, 1, 1], corner[1, 1, 1], fx)
    return lerp(lerp(x00, x10, fy), lerp(x01, x11, fy), fz)


_PRIMES = (np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F))


def _mix(h: np.ndarray) -> np.ndarray:
    """uint32 -> uniform [0, 1) (a multiply-xorshift finaliser)."""
    with np.errstate(over="ignore"):
        h ^= h >> np.uint32(16)
        h *= np.uint32(0x7FEB352D)
        h ^= h >> np.uint32(15)
        h *= np.uint32(0x846CA68B)
        h ^= h >> np.uint32(16)
    return h.astype(np.float64) * (1.0 / 2**32)


def _ramp(palette: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Piecewise-linear blend of 3 colours: t=0 -> palette[0], 0.5 -> palette[1], 1 -> palette[2]."""
    low = np.clip(2.0 * t, 0.0, 1.0)[:, None]
    high = np.clip(2.0 * t - 1.0, 0.0, 1.0)[:, None]
    return np.where(t[:, None] < 0.5, palette[0] + low * (palette[1] - palette[0]), palette[1] + high * (palette[2] - palette[1]))


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    from matplotlib.colors import hsv_to_rgb

    return hsv_to_rgb(np.stack([h, s, v], axis=-1))


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    a = np.asarray(axis) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


_OCTAVE_ROTATION = _rotation((0.36, 0.48, 0.80), 0.9)

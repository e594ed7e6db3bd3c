"""Procedural solid textures: an albedo evaluated at 3D surface points, so every view of a point agrees.

Each surface gets a :class:`Texture` (a pattern, a 3-colour palette and frequencies). The basic
:data:`PATTERNS` carry multi-scale value noise down to a few centimetres, because SIFT needs corners and
blobs at several scales: smooth textures gave COLMAP too few keypoints to register the views.
The photo-like :data:`PHOTO_PATTERNS` add real-photo statistics: 1/f noise (``pink``), sharp-edged
``tiles``, ``planks``, ``bricks``, ``facade`` windows, ``poster`` prints of random shapes and text-like
strokes, smooth ``gradient`` and weakly textured ``plain`` surfaces. The sharp-edged ones are laid out in
the surface's own plane (the two world axes across its normal, "up" = z on vertical surfaces), so they
need the surface normals; without them the plane is taken across ``Texture.axis``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

PATTERNS = ("fbm", "marble", "checker", "spots", "stripes")
PHOTO_PATTERNS = ("pink", "tiles", "planks", "bricks", "poster", "facade", "gradient", "plain")
ALL_PATTERNS = PATTERNS + PHOTO_PATTERNS


@dataclass(frozen=True, kw_only=True)
class TextureConfig:
    """How random textures are drawn.

    Fields:
        patterns: drawn uniformly (repeat a name to weight it); a subset of :data:`ALL_PATTERNS`.
        saturation_range: palette saturation (HSV); real scenes are mostly weakly saturated.
        gradient_range: amplitude of a smooth, metres-wide brightness gradient over the surface.
    """

    patterns: tuple[str, ...] = PATTERNS
    saturation_range: tuple[float, float] = (0.25, 0.9)
    gradient_range: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        unknown = set(self.patterns) - set(ALL_PATTERNS)
        if unknown or not self.patterns:
            raise ValueError(
                f"TextureConfig.patterns: expected a non-empty subset of {ALL_PATTERNS}, got {self.patterns}"
            )
        for name in ("saturation_range", "gradient_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= 1:
                raise ValueError(f"TextureConfig.{name}: expected 0 <= lo <= hi <= 1, got {(lo, hi)}")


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
        cell: size (metres) of tiles, bricks, planks, windows and poster cells.
        gradient: amplitude of the smooth brightness gradient (0: none).
    """

    pattern: str
    palette: np.ndarray
    frequency: float
    detail_frequency: float
    axis: np.ndarray
    seed: int
    cell: float = 0.3
    gradient: float = 0.0


def random_texture(
    rng: np.random.Generator, *, pattern: str | None = None, config: TextureConfig = TextureConfig()
) -> Texture:
    """A random texture: random pattern (unless given), a per-surface palette, base frequency 1.5-6 cycles/m.

    With the default config the draws are those of the basic textures (same ``rng`` use as before).
    """
    pattern = pattern or config.patterns[rng.integers(len(config.patterns))]
    if pattern not in ALL_PATTERNS:
        raise ValueError(f"pattern: expected one of {ALL_PATTERNS}, got {pattern!r}")
    hue = rng.uniform(0, 1)
    hues = (hue + np.array([0.0, rng.uniform(0.08, 0.5), rng.uniform(0.5, 0.9)])) % 1.0
    sat = rng.uniform(*config.saturation_range, size=3)
    val = np.array([rng.uniform(0.15, 0.4), rng.uniform(0.5, 0.75), rng.uniform(0.8, 1.0)])
    palette = _hsv_to_rgb(hues, sat, val)
    axis = rng.normal(size=3)
    texture = Texture(
        pattern=pattern,
        palette=palette,
        frequency=float(rng.uniform(1.5, 6.0)),
        detail_frequency=float(rng.uniform(8.0, 16.0)),
        axis=axis / np.linalg.norm(axis),
        seed=int(rng.integers(2**31)),
    )
    if pattern in PATTERNS and config.gradient_range[1] == 0:
        return texture
    cell = {
        "tiles": (0.1, 0.6),
        "planks": (0.08, 0.25),
        "bricks": (0.06, 0.12),
        "facade": (1.2, 3.0),
        "poster": (0.08, 0.5),
    }.get(pattern, (0.3, 0.3))
    return dataclasses.replace(
        texture, cell=float(rng.uniform(*cell)), gradient=float(rng.uniform(*config.gradient_range))
    )


def evaluate(texture: Texture, points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Albedo ``(N, 3)`` in [0, 1] at world points ``(N, 3)`` (metres) with world normals ``(N, 3)``
    (optional)."""
    p = np.asarray(points, dtype=np.float64)
    if texture.pattern in PHOTO_PATTERNS:
        colour = _photo_albedo(texture, p, normals)
    else:
        colour = _basic_albedo(texture, p)
    if texture.gradient > 0:  # smooth light/colour falloff over metres, as on real walls
        colour = (
            colour * (1.0 + texture.gradient * np.sin(0.8 * (p @ texture.axis) + texture.seed % 7))[:, None]
        )
    return np.clip(colour, 0.0, 1.0)


def _basic_albedo(texture: Texture, p: np.ndarray) -> np.ndarray:
    f, seed = texture.frequency, texture.seed
    if texture.pattern == "fbm":
        t = fbm(p * f, seed=seed, octaves=4)
    elif texture.pattern == "marble":
        warp = fbm(p * f, seed=seed, octaves=4)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * f * (p @ texture.axis) + 6.0 * warp)
    elif texture.pattern == "checker":
        cells = (
            np.floor(p * f + 0.05 * fbm(p * 4 * f, seed=seed, octaves=2)[:, None]).astype(np.int64).sum(-1)
        )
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


def _plane_coordinates(texture: Texture, p: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """``(N, 2)`` in-plane coordinates (metres): the world axes across the dominant normal axis, v = z on
    walls."""
    n = np.broadcast_to(texture.axis, p.shape) if normals is None else np.asarray(normals, np.float64)
    dominant = np.abs(n).argmax(-1)
    uv = np.empty((p.shape[0], 2))
    for axis, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
        sel = dominant == axis
        uv[sel, 0], uv[sel, 1] = p[sel, a], p[sel, b]
    return uv + 0.37 * dominant[:, None]  # decorrelate the planes of one object


def _cell_random(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [0, 1) per integer cell ``(i, j)`` and seed."""
    with np.errstate(over="ignore"):
        h = (
            i.astype(np.int64).astype(np.uint32) * _PRIMES[0]
            ^ j.astype(np.int64).astype(np.uint32) * _PRIMES[1]
        )
        return _mix(h ^ np.uint32(seed & 0xFFFFFFFF))


def _photo_albedo(texture: Texture, p: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    pattern, seed, palette, f = texture.pattern, texture.seed, texture.palette, texture.frequency
    if pattern == "pink":  # 1/f: amplitude halves as frequency doubles, over 6 octaves from ~0.3 m up
        t = fbm(p * 0.6 * f, seed=seed, octaves=6, gain=0.5)
        return _ramp(palette, np.clip(1.8 * (t - 0.5) + 0.5, 0, 1))
    if pattern in ("gradient", "plain"):
        t = fbm(p * 0.3 * f, seed=seed, octaves=2)
        weak = fbm(p * texture.detail_frequency, seed=seed + 7, octaves=2)
        if pattern == "gradient":
            t = 0.5 + 0.5 * np.sin(0.6 * f * (p @ texture.axis)) * 0.8 + 0.2 * (t - 0.5)
            return _ramp(palette, np.clip(t, 0, 1)) * (0.93 + 0.14 * weak)[:, None]
        base = palette[1] + 0.15 * (t - 0.5)[:, None] * (palette[2] - palette[0])  # weakly textured wall
        return base * (0.97 + 0.06 * weak)[:, None]
    uv = _plane_coordinates(texture, p, normals) / texture.cell
    detail = fbm(p * texture.detail_frequency, seed=seed + 7, octaves=2)
    if pattern == "planks":
        row = np.floor(uv[:, 1])
        shift = _cell_random(row, row * 0 + 7, seed) * 20
        col = np.floor(uv[:, 0] / 8 + shift)  # boards ~8 widths long
        board = _cell_random(row, col, seed + 1)
        grain = fbm(np.stack([uv[:, 0] * 0.6, uv[:, 1] * 12, p[:, 0] * 0], 1), seed=seed + 2, octaves=3)
        t = 0.25 + 0.5 * board + 0.4 * (grain - 0.5)
        gap = np.minimum(uv[:, 1] - row, 1 - (uv[:, 1] - row)) < 0.04
        colour = _ramp(palette, np.clip(t, 0, 1))
        colour[gap] *= 0.35
        return colour * (0.85 + 0.3 * detail)[:, None]
    if pattern in ("tiles", "bricks"):
        su = 2.0 if pattern == "bricks" else 1.0  # bricks are twice as long as high
        row = np.floor(uv[:, 1])
        u = uv[:, 0] / su + (0.5 * (row % 2) if pattern == "bricks" else 0.0)
        col = np.floor(u)
        fu, fv = (u - col) * su, uv[:, 1] - row
        mortar = np.minimum(np.minimum(fu, su - fu), np.minimum(fv, 1 - fv)) < (
            0.08 if pattern == "bricks" else 0.04
        )
        r = _cell_random(row, col, seed)
        t = (0.35 + 0.3 * r) if pattern == "bricks" else (0.6 + 0.15 * r)
        colour = _ramp(palette, t)
        colour[mortar] = 0.6 * palette[2] + 0.4 * np.array([0.8, 0.8, 0.78])
        return colour * (0.8 + 0.4 * detail)[:, None]
    if pattern == "facade":  # a grid of windows (dark glass with frames) on a plastered wall
        cu, cv = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        fu, fv = uv[:, 0] - cu, uv[:, 1] - cv
        window = (np.abs(fu - 0.5) < 0.3) & (np.abs(fv - 0.55) < 0.3)
        frame = window & ((np.abs(fu - 0.5) > 0.26) | (np.abs(fv - 0.55) > 0.26) | (np.abs(fu - 0.5) < 0.02))
        wall = _ramp(palette, 0.55 + 0.3 * (fbm(p * 0.5, seed=seed, octaves=2) - 0.5))
        lit = _cell_random(cu, cv, seed)
        glass = np.array([0.12, 0.15, 0.2]) + lit[:, None] * np.array([0.3, 0.3, 0.25])
        colour = np.where(window[:, None], glass, wall)
        colour[frame] = np.array([0.85, 0.85, 0.82])
        return colour * (0.85 + 0.3 * detail)[:, None]
    if pattern == "poster":  # printed shapes on paper: discs, rectangles, bars, and rows of text-like strokes
        colour = np.broadcast_to(0.75 * palette[2] + 0.25, p.shape).copy()
        for level, scale in enumerate((1.0, 0.45)):
            q = uv / scale
            ci, cj = np.floor(q[:, 0]), np.floor(q[:, 1])
            fu, fv = q[:, 0] - ci, q[:, 1] - cj
            r0, r1, r2 = (_cell_random(ci, cj, seed + 11 * level + k) for k in range(3))
            shape = np.floor(r0 * 6)  # 0-2: a shape, 3-5: none
            disc = (shape == 0) & ((fu - 0.5) ** 2 + (fv - 0.5) ** 2 < (0.15 + 0.3 * r1) ** 2)
            rect = (shape == 1) & (np.abs(fu - 0.5) < 0.1 + 0.35 * r1) & (np.abs(fv - 0.5) < 0.1 + 0.35 * r2)
            bar = (shape == 2) & (np.abs((fu - 0.5) * np.cos(6 * r1) + (fv - 0.5) * np.sin(6 * r1)) < 0.06)
            ink = _hsv_to_rgb((r1 + r2) % 1, np.full_like(r1, 0.7), 0.2 + 0.6 * r2)
            on = disc | rect | bar
            colour[on] = ink[on]
        # text: rows of short strokes, 1/8 cell high
        q = uv * 8
        ti, tj = np.floor(q[:, 0] * 2), np.floor(q[:, 1])
        fu, fv = q[:, 0] * 2 - ti, q[:, 1] - tj
        glyph = _cell_random(ti, tj, seed + 5)
        in_text = (_cell_random(np.floor(ti / 12), tj, seed + 6) < 0.35) & (glyph > 0.2)
        stroke = ((np.abs(fu - 0.5) < 0.12) & (np.abs(fv - 0.5) < 0.3)) | (
            (glyph > 0.6) & (np.abs(fv - 0.5) < 0.08) & (np.abs(fu - 0.5) < 0.35)
        )
        colour[in_text & stroke] = 0.1
        return colour * (0.92 + 0.16 * detail)[:, None]
    raise ValueError(f"unknown texture pattern {pattern!r}")


def fbm(
    points: np.ndarray, *, seed: int, octaves: int, lacunarity: float = 2.03, gain: float = 0.5
) -> np.ndarray:
    """Fractal value noise in [0, 1] at ``points (N, 3)`` (lattice units); each octave is rotated to hide the
    lattice."""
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
    """Smooth value noise in [0, 1]: hashed lattice values, trilinear with a quintic fade;
    ``(N, 3) -> (N,)``."""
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
    corner = {
        (dx, dy, dz): _mix(terms[0][dx] ^ terms[1][dy] ^ terms[2][dz] ^ seed32)
        for dx in (0, 1)
        for dy in (0, 1)
        for dz in (0, 1)
    }
    fx, fy, fz = fade[:, 0], fade[:, 1], fade[:, 2]
    lerp = lambda a, b, t: a + t * (b - a)  # noqa: E731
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
    return np.where(
        t[:, None] < 0.5,
        palette[0] + low * (palette[1] - palette[0]),
        palette[1] + high * (palette[2] - palette[1]),
    )


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    from matplotlib.colors import hsv_to_rgb

    return hsv_to_rgb(np.stack([h, s, v], axis=-1))


def _rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    a = np.asarray(axis) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


_OCTAVE_ROTATION = _rotation((0.36, 0.48, 0.80), 0.9)

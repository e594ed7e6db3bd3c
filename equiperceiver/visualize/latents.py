"""The equivariant latents as functions on the sphere (the appendix "Visualization of the Equivariant
Latent"): channel ``c`` of type ``l`` of a latent is read as the coefficients of ``S_c(x) = Y^l(x)^T H_c``.
When the world rotates by ``R`` the latents become ``D^l(R) H_c`` and the function ``S_c(R^T x)``: the
sphere turns with the scene. DeFiNe's latents (a plain vector of the same width, read as the same irreps)
obey no such relation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from e3nn import o3

from equiperceiver.nn.sphere_grid import irreps_on_sphere


@dataclass
class LatentPair:
    """The encoder's latents of one input, ``latents (N_R, irreps.dim)`` (e3nn layout), and ``moved``, those
    of the same input after the world change ``new_from_old (4, 4)``; ``irreps`` is how they are read
    (DeFiNe's plain latents of the same width as the same irreps); ``kind`` the model's."""

    irreps: o3.Irreps
    latents: torch.Tensor
    moved: torch.Tensor
    new_from_old: torch.Tensor
    kind: str = "epio"

    @property
    def rotation(self) -> torch.Tensor:
        """``R (3, 3)``, the rotation of the world change."""
        return self.new_from_old[:3, :3]


def encode_pair(model, views, new_from_old: torch.Tensor) -> LatentPair:
    """The latents of the first sample of ``views`` (batched :class:`~equiperceiver.containers.Views`) and of
    the same views in the world frame ``new_from_old (4, 4)``, in the model's dtype."""
    g = new_from_old.to(views.cam_from_world)
    with torch.no_grad():
        latents = model.encode(views).latents[0]
        moved = model.encode(views.with_world_change(g)).latents[0]
    return LatentPair(model.cfg.irreps, latents, moved, g, model.cfg.kind)


def type_channels(irreps: o3.Irreps) -> dict[int, list[int]]:
    """``{l: [sphere channel index, ...]}``: the channels (``irreps.num_irreps`` of them, in the order of
    ``irreps``) of each type."""
    out: dict[int, list[int]] = {}
    channel = 0
    for mul, ir in o3.Irreps(irreps):
        out.setdefault(ir.l, []).extend(range(channel, channel + mul))
        channel += mul
    return out


def channel_picks(
    irreps: o3.Irreps, *, types: list[int] | None = None, channels: list[int] = (0,)
) -> list[list[tuple[int, int]]]:
    """Rows of ``(l, sphere channel index)``: one row per type of ``types`` (default: every ``l > 0`` type),
    channels ``channels`` of that type (indices within the type). ValueError naming ``--types`` or
    ``--channels`` for a type the latents lack or a channel beyond a type's count."""
    available = type_channels(irreps)
    types = [l for l in available if l > 0] if types is None else list(types)
    missing = [l for l in types if l not in available]
    if missing or not types:
        raise ValueError(
            f"--types: the latents ({irreps}) have types {sorted(available)}, got {types or 'none'}"
        )
    if not channels or min(channels) < 0:
        raise ValueError(f"--channels: expected channel indices >= 0, got {list(channels)}")
    rows = []
    for l in types:
        if max(channels) >= len(available[l]):
            raise ValueError(
                f"--channels: type {l} has {len(available[l])} channels (0 to {len(available[l]) - 1}), "
                f"got {max(channels)}"
            )
        rows.append([(l, available[l][c]) for c in channels])
    return rows


def sphere_points(resolution: int, dtype=torch.float64) -> torch.Tensor:
    """A latitude-longitude mesh of unit directions ``(resolution + 1, 2 resolution + 1, 3)`` (poles and the
    seam included, for drawing surfaces)."""
    theta = torch.linspace(0.0, math.pi, resolution + 1, dtype=dtype)
    phi = torch.linspace(0.0, 2 * math.pi, 2 * resolution + 1, dtype=dtype)
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    return torch.stack([t.sin() * p.cos(), t.sin() * p.sin(), t.cos()], dim=-1)


def sphere_values(latent: torch.Tensor, irreps: o3.Irreps, channels: list[int], points: torch.Tensor):
    """``S_c(x)`` of sphere channels ``channels`` of one latent ``(irreps.dim,)`` at ``points (..., 3)`` ->
    ``(len(channels), ...)``."""
    flat = points.reshape(-1, 3).to(latent)
    values = irreps_on_sphere(latent, irreps, flat)[channels]  # (K, P)
    return values.view(len(channels), *points.shape[:-1])


def relation_error(pair: LatentPair, channels: list[int], points: torch.Tensor, *, latent: int = 0) -> float:
    """``max_x |S'_c(x) - S_c(R^T x)| / max |S_c|`` over ``channels`` of latent ``latent``: 0 (to rounding)
    for latents that rotate with the world, of order 1 otherwise."""
    points = points.reshape(-1, 3).to(pair.latents)
    moved = sphere_values(pair.moved[latent], pair.irreps, channels, points)
    expected = sphere_values(pair.latents[latent], pair.irreps, channels, points @ pair.rotation.to(points))
    return float((moved - expected).abs().max() / expected.abs().max().clamp_min(1e-300))


def rotation_angle_deg(rotation: torch.Tensor) -> float:
    cos = ((torch.diagonal(rotation).sum() - 1) / 2).clamp(-1.0, 1.0)
    return math.degrees(math.acos(float(cos)))


def render_latent_spheres(
    pair: LatentPair,
    rows: list[list[tuple[int, int]]],
    path: str | Path,
    *,
    latent: int = 0,
    resolution: int = 40,
    dpi: int = 80,
) -> Path:
    """PNG of the sphere functions: one row per type, for each chosen channel the sphere of the original
    input and, beside it, the sphere after the world change (both seen from the same fixed viewpoint, one
    symmetric colour scale per channel: red positive, blue negative). ``rows`` from :func:`channel_picks`."""
    import mpl_toolkits.mplot3d  # noqa: F401 - registers the 3d projection
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    points = sphere_points(resolution)
    xyz = [points[..., k].numpy() for k in range(3)]
    flat = [c for row in rows for _, c in row]
    error = relation_error(pair, flat, points, latent=latent)
    cols = 2 * len(rows[0])
    fig = Figure(figsize=(1.9 * cols, 2.0 * len(rows) + 1.0))
    cmap = colormaps["RdBu_r"]
    for r, row in enumerate(rows):
        for k, (l, channel) in enumerate(row):
            within = channel - type_channels(pair.irreps)[l][0]
            before = sphere_values(pair.latents[latent], pair.irreps, [channel], points)[0]
            after = sphere_values(pair.moved[latent], pair.irreps, [channel], points)[0]
            top = float(torch.maximum(before.abs().max(), after.abs().max())) or 1.0
            norm = Normalize(-top, top)
            for j, (values, label) in enumerate(((before, "input"), (after, "world rotated"))):
                ax = fig.add_subplot(len(rows), cols, r * cols + 2 * k + j + 1, projection="3d")
                ax.plot_surface(
                    *xyz,
                    facecolors=cmap(norm(values.double().numpy())),
                    rstride=1,
                    cstride=1,
                    linewidth=0,
                    antialiased=False,
                    shade=False,
                )
                ax.set_box_aspect((1, 1, 1), zoom=1.45)
                ax.view_init(elev=20, azim=35)
                ax.set_axis_off()
                ax.set_title(f"type {l}, channel {within}\n{label}", fontsize=8)
    what = "EPIO" if pair.kind == "epio" else "DeFiNe (read as the same irreps)"
    fig.suptitle(
        f"{what}, latent {latent}: S(x) = Y^l(x)^T H, before and after a world rotation R of "
        f"{rotation_angle_deg(pair.rotation):.0f} deg\nafter it S'(x) = S(R^T x) to "
        f"{error:.1e} (max |S'(x) - S(R^T x)| / max |S|)",
        fontsize=9,
    )
    fig.subplots_adjust(
        left=0.01, right=0.99, bottom=0.01, top=1 - 1.0 / fig.get_figheight(), wspace=0.02, hspace=0.25
    )
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path

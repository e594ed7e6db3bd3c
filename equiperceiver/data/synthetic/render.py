"""Ray-cast rendering of a :class:`SyntheticScene` with Open3D's ``RaycastingScene`` (Embree, CPU, no
display).

One primary ray per pixel through the pixel centre ``(u + 0.5, v + 0.5)`` (the project convention,
built with :func:`equiperceiver.geometry.pixel_grid`), with camera-frame direction ``K^-1 [u, v, 1]``
whose z is 1, so the hit distance ``t`` IS the z-depth. Shading: the texture's albedo times
``ambient + (1 - ambient) * max(0, n . l)`` for a point light, with cast shadows (one shadow ray per
hit). Lambertian shading does not depend on the viewpoint, which keeps matching across views easy.
Scenes with several :class:`Light` s (coloured, point or directional) sum them; only the key light casts
shadows (one shadow ray per pixel, whatever the number of lights). Rays that miss get the scene's sky
gradient (outdoor scenes) and stay invalid (depth 0, mask False). ``exposure`` scales the whole image
(a camera's exposure) and ``vignetting`` darkens it towards the corners by up to that share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from equiperceiver.data.synthetic.scene import SyntheticScene
from equiperceiver.geometry.cameras import pixel_grid


@dataclass(kw_only=True)
class Rendering:
    """One rendered view (numpy, ``H x W``).

    Fields:
        rgb: ``(H, W, 3)`` float32 in [0, 1].
        depth: ``(H, W)`` float32 metric z-depth along the camera's optical axis; 0 where no hit.
        normals: ``(H, W, 3)`` float32 unit normals in the CAMERA frame (OpenCV axes), facing the
            camera; 0 where no hit.
        mask: ``(H, W)`` bool, True where the ray hit the scene.
        part_ids: ``(H, W)`` int32 index into ``scene.parts``; -1 where no hit.
    """

    rgb: np.ndarray
    depth: np.ndarray
    normals: np.ndarray
    mask: np.ndarray
    part_ids: np.ndarray


@dataclass(frozen=True, kw_only=True)
class ShadingConfig:
    """Lighting of the renders: ``ambient`` share of light everywhere, ``shadows`` from the point light."""

    ambient: float = 0.35
    shadows: bool = True


class Renderer:
    """Holds the Embree scene of one :class:`SyntheticScene`; renders any intrinsics, pose and size."""

    def __init__(self, scene: SyntheticScene, *, shading: ShadingConfig = ShadingConfig()):
        import open3d as o3d

        self.scene = scene
        self.shading = shading
        self._o3d = o3d
        self._raycaster = o3d.t.geometry.RaycastingScene()
        self._raycaster.add_triangles(
            o3d.core.Tensor(np.asarray(scene.mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(scene.mesh.faces, dtype=np.uint32)),
        )
        self._face_normals = np.asarray(scene.mesh.face_normals, dtype=np.float64)
        self._invalid = o3d.t.geometry.RaycastingScene.INVALID_ID
        self._pixel_cache: dict[tuple[int, int], np.ndarray] = {}

    # --- queries ------------------------------------------------------------------------------
    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hit distances ``(N,)`` (inf on a miss, in units of ``|direction|``) and face ids ``(N,)`` (-1 on a
        miss)."""
        rays = np.concatenate([np.broadcast_to(origins, directions.shape), directions], axis=-1).astype(
            np.float32
        )
        out = self._raycaster.cast_rays(self._o3d.core.Tensor(rays))
        t_hit = out["t_hit"].numpy().astype(np.float64)
        faces = out["primitive_ids"].numpy().astype(np.int64)
        miss = (faces == self._invalid) | ~np.isfinite(t_hit)
        faces[miss] = -1
        t_hit[miss] = np.inf
        return t_hit, faces

    def distance_to_surface(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(N,)`` from world points ``(N, 3)`` to the nearest triangle."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self._raycaster.compute_distance(query).numpy().astype(np.float64)

    # --- rendering ----------------------------------------------------------------------------
    def render(
        self,
        *,
        intrinsics: np.ndarray,
        cam_from_world: np.ndarray,
        height: int,
        width: int,
        shade: bool = True,
        exposure: float = 1.0,
        vignetting: float = 0.0,
    ) -> Rendering:
        """Render one view. ``intrinsics (3, 3)`` at the ``height x width`` resolution,
        ``cam_from_world (4, 4)``.

        ``shade=False`` skips texturing and lighting (``rgb`` is then zeros): geometry only, faster.
        ``exposure`` multiplies the light, ``vignetting`` in [0, 1) darkens the corners by that share.
        """
        intrinsics = np.asarray(intrinsics, dtype=np.float64)
        cam_from_world = np.asarray(cam_from_world, dtype=np.float64)
        if intrinsics[0, 0] <= 0 or intrinsics[1, 1] <= 0:
            raise ValueError(
                f"intrinsics: focal lengths must be positive, got {intrinsics[0, 0]}, {intrinsics[1, 1]}"
            )
        dirs_cam = self._camera_rays(intrinsics, height, width)  # (N, 3), z = 1
        rotation_wc = cam_from_world[:3, :3].T
        centre = -rotation_wc @ cam_from_world[:3, 3]
        dirs_world = dirs_cam @ rotation_wc.T
        t_hit, faces = self.cast(centre[None], dirs_world)
        hit = faces >= 0
        depth = np.where(hit, t_hit, 0.0)

        normals_world = np.zeros_like(dirs_world)
        normals_world[hit] = self._face_normals[faces[hit]]
        facing_away = (normals_world * dirs_world).sum(-1) > 0
        normals_world[facing_away] *= -1.0
        part_ids = np.full(faces.shape, -1, dtype=np.int32)
        part_ids[hit] = self.scene.face_part[faces[hit]]

        rgb = np.zeros_like(dirs_world)
        if shade and hit.any():
            points = centre + t_hit[hit, None] * dirs_world[hit]
            albedo = self.scene.albedo(points, part_ids[hit], normals_world[hit])
            light = (
                self._lights(points, normals_world[hit])
                if self.scene.lights
                else self._light(points, normals_world[hit])[:, None]
            )
            rgb[hit] = albedo * light
        if shade and self.scene.sky is not None and not hit.all():
            up = dirs_world[~hit, 2] / np.linalg.norm(dirs_world[~hit], axis=-1)
            t = np.sqrt(np.clip(up, 0.0, 1.0))[:, None]
            rgb[~hit] = (1 - t) * self.scene.sky[0] + t * self.scene.sky[1]
        if shade and (exposure != 1.0 or vignetting > 0):
            rgb *= exposure
            if vignetting > 0:
                pix = self._pixel_cache[(height, width)]
                r2 = ((pix[:, 0] - intrinsics[0, 2]) / (width / 2)) ** 2 + (
                    (pix[:, 1] - intrinsics[1, 2]) / (height / 2)
                ) ** 2
                rgb *= (1.0 - vignetting * np.clip(r2 / 2, 0.0, 1.0))[:, None]

        normals_cam = normals_world @ cam_from_world[:3, :3].T
        return Rendering(
            rgb=np.clip(rgb, 0.0, 1.0).reshape(height, width, 3).astype(np.float32),
            depth=depth.reshape(height, width).astype(np.float32),
            normals=normals_cam.reshape(height, width, 3).astype(np.float32),
            mask=hit.reshape(height, width),
            part_ids=part_ids.reshape(height, width),
        )

    def _camera_rays(self, intrinsics: np.ndarray, height: int, width: int) -> np.ndarray:
        """Camera-frame directions ``(H*W, 3)`` with z = 1 through the pixel centres (cached per size)."""
        key = (height, width)
        if key not in self._pixel_cache:
            pixels = pixel_grid(height, width, dtype=torch.float64).numpy().reshape(-1, 2)
            self._pixel_cache = {key: np.concatenate([pixels, np.ones((pixels.shape[0], 1))], axis=1)}
        dirs = self._pixel_cache[key] @ np.linalg.inv(intrinsics).T
        return dirs / dirs[:, 2:3]  # exact z = 1 despite rounding in inv(K)

    def _lights(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """RGB light ``(N, 3)`` of the scene's lights at surface points with normals facing the viewer."""
        ambient = self.shading.ambient if self.scene.ambient is None else self.scene.ambient
        total = np.full((points.shape[0], 3), ambient)
        for light in self.scene.lights:
            if light.directional:
                to_light = np.broadcast_to(light.position, points.shape)
                distance = np.full(points.shape[0], np.inf)
            else:
                to_light = light.position - points
                distance = np.linalg.norm(to_light, axis=-1)
                to_light = to_light / distance[:, None]
            diffuse = np.clip((normals * to_light).sum(-1), 0.0, None)
            if light.shadows and self.shading.shadows:
                lit = np.flatnonzero(diffuse > 0)
                if len(lit):
                    eps = 1e-3
                    t_hit, _ = self.cast(
                        points[lit] + eps * normals[lit], np.ascontiguousarray(to_light[lit])
                    )
                    diffuse[lit[t_hit < distance[lit] - 2 * eps]] = 0.0
            total += (1.0 - ambient) * diffuse[:, None] * light.colour
        return total

    def _light(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Light intensity ``(N,)`` at surface points with normals facing the viewer."""
        to_light = self.scene.light_position - points
        distance = np.linalg.norm(to_light, axis=-1)
        to_light /= distance[:, None]
        diffuse = np.clip((normals * to_light).sum(-1), 0.0, None)
        if self.shading.shadows:
            lit = diffuse > 0
            if lit.any():
                eps = 1e-3
                origins = points[lit] + eps * normals[lit]
                t_hit, _ = self.cast(origins, to_light[lit])
                diffuse[np.flatnonzero(lit)[t_hit < distance[lit] - 2 * eps]] = 0.0
        ambient = self.shading.ambient
        return ambient + (1.0 - ambient) * diffuse

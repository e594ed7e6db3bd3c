"""SE(3) helpers on 4x4 homogeneous matrices (column vectors): build, invert, sample, re-frame."""

from __future__ import annotations

import torch
from e3nn import o3


def check_rotation(rotation: torch.Tensor, *, name: str = "rotation", atol: float | None = None) -> None:
    """Raise ``ValueError`` unless ``rotation (..., 3, 3)`` is finite, orthonormal and has det +1."""
    if rotation.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {tuple(rotation.shape)}")
    if not torch.isfinite(rotation).all():
        raise ValueError(f"{name}: expected a finite rotation matrix, got non-finite entries")
    if atol is None:
        # float64 poses are often float32 poses cast up (about 5e-8 off orthonormal): accept those
        atol = 1e-4 if rotation.dtype in (torch.float16, torch.bfloat16, torch.float32) else 1e-6
    r = rotation.detach().double()  # exact check, also under autocast
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    err = (r.transpose(-1, -2) @ r - eye).abs().amax() if r.numel() else 0.0
    if err > atol:
        raise ValueError(
            f"{name}: expected an orthonormal matrix (R^T R = I), max deviation {float(err):.3g} > {atol:g}"
        )
    det = torch.linalg.det(r)
    if (det <= 0).any():
        raise ValueError(f"{name}: expected det(R) = +1 (a proper rotation), got det {float(det.min()):.3g}")


def make_se3(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)``, ``(..., 3)`` -> ``(..., 4, 4)`` homogeneous transform."""
    out = torch.zeros(rotation.shape[:-2] + (4, 4), dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_se3(transform: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms ``(..., 4, 4)``: ``(R, t) -> (R^-1, -R^-1 t)``.

    ``R^-1`` rather than ``R^T``: poses rounded to float32 are orthonormal only to ~3e-8, and with ``R^T`` a
    camera centre ``-R^T t`` moves by ``(R^T R - I)`` times the frame shift under a world change, which breaks
    exact (float64) equivariance; the true inverse is exact for any invertible block."""
    rotation = transform[..., :3, :3]
    translation = transform[..., :3, 3]
    rot_inv = torch.linalg.inv(rotation)
    return make_se3(rot_inv, -(rot_inv @ translation.unsqueeze(-1)).squeeze(-1))


def mean_rotation(rotations: torch.Tensor) -> torch.Tensor:
    """Chordal L2 mean of rotations ``(..., V, 3, 3)`` -> ``(..., 3, 3)``: the mean matrix projected onto
    SO(3) (SVD). Equivariant: ``mean_rotation(g R_i) = g mean_rotation(R_i)``. Computed in at least float32
    (half-precision inputs, e.g. under bf16 autocast, come back as float32)."""
    if rotations.dtype not in (torch.float32, torch.float64):
        rotations = rotations.float()
    with torch.autocast(device_type=rotations.device.type, enabled=False):
        u, _, vh = torch.linalg.svd(rotations.mean(dim=-3))
        d = torch.ones(u.shape[:-1], dtype=u.dtype, device=u.device)
        d[..., -1] = torch.linalg.det(u @ vh).sign()
        return u @ torch.diag_embed(d) @ vh


def random_rotation(
    *shape: int, dtype: torch.dtype | None = None, device=None, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Uniform (Haar) random rotations ``(*shape, 3, 3)`` with det +1 (e3nn's sampler)."""
    if generator is None:
        return o3.rand_matrix(*shape, dtype=dtype, device=device)
    # e3nn's sampler takes no generator: sample unit quaternions ourselves (also Haar-uniform).
    q = torch.randn(*shape, 4, generator=generator, dtype=dtype or torch.get_default_dtype())
    q = q / q.norm(dim=-1, keepdim=True)
    return o3.quaternion_to_matrix(q).to(device)


def random_se3(
    *shape: int,
    translation_scale: float = 1.0,
    dtype: torch.dtype | None = None,
    device=None,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Random rigid transforms ``(*shape, 4, 4)``: Haar rotation, Gaussian translation (std
    ``translation_scale``)."""
    rotation = random_rotation(*shape, dtype=dtype, device=device, generator=generator)
    translation = translation_scale * torch.randn(*shape, 3, generator=generator, dtype=rotation.dtype).to(
        rotation.device
    )
    return make_se3(rotation, translation)


def apply_world_change(world_from_cam: torch.Tensor, new_from_old: torch.Tensor) -> torch.Tensor:
    """Re-express camera poses in a new world frame.

    Args:
        world_from_cam: ``(B, V, 4, 4)`` (or any ``(..., 4, 4)``) poses in the old world frame.
        new_from_old: ``(B, 4, 4)`` (broadcast over views) or ``(4, 4)``: the frame change ``g``.

    Returns:
        ``g @ world_from_cam``, same shape. Images and intrinsics are unaffected by such a change.
    """
    while new_from_old.dim() < world_from_cam.dim():
        new_from_old = new_from_old.unsqueeze(-3)
    return new_from_old @ world_from_cam


def cam_from_world_in_new_world(cam_from_world: torch.Tensor, new_from_old: torch.Tensor) -> torch.Tensor:
    """``cam_from_world @ g^-1``: :func:`apply_world_change` for ``cam_from_world (..., 4, 4)`` poses, without
    a round trip through ``world_from_cam`` (for a rotation that is not exactly orthonormal, e.g. float32
    rounded, that round trip moves the camera centre by ``(R R^T - I) t``)."""
    old_from_new = invert_se3(new_from_old)
    while old_from_new.dim() < cam_from_world.dim():
        old_from_new = old_from_new.unsqueeze(-3)
    return cam_from_world @ old_from_new

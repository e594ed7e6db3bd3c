"""Equivariance checks usable from tests, benchmarks and the CLI (in the spirit of ``e3nn.util.test``)."""

from __future__ import annotations

import copy
from typing import Callable

import torch
from e3nn import o3

#: model overrides of a tiny model for fast tests (8-channel backbone, 16 latents, one self-attention block)
TINY_MODEL = (
    "backbone.widths=[8,8,8,8]",
    "backbone.blocks_per_stage=1",
    "num_latents=16",
    "hidden_irreps=16x0e+8x1o+8x2e+8x4e+8x8e",
    "num_self_attention=1",
    "decoder.width=32",
    "max_tokens=0",
)


def relative_change(reference: torch.Tensor, other: torch.Tensor) -> float:
    """``max |reference - other| / max |reference|`` (0 when both are 0)."""
    scale = reference.abs().max()
    diff = (reference - other).abs().max()
    if scale == 0:
        return float(diff)
    return float(diff / scale)


def float32_rotation_check(
    module: torch.nn.Module,
    irreps_in: o3.Irreps,
    irreps_out: o3.Irreps,
    *,
    call: Callable[[torch.nn.Module, torch.Tensor], torch.Tensor] | None = None,
    batch_shape: tuple[int, ...] = (4, 7),
    trials: int = 3,
) -> tuple[float, float]:
    """``(error, bound)``: the float32 relative equivariance error of ``module`` (as
    :func:`rotation_equivariance_error`) and the part of it that float32 rounding alone explains, derived on
    the same inputs and rotations rather than fixed. With ``f`` a float64 copy (same weights), ``x`` the
    float32 input, ``D``/``D32`` the float64/float32 Wigner matrices and ``y = fl(x D32^T)``, the triangle
    inequality gives ``|f32(y) - f32(x) D32^T| <= |f32(y) - f(y)| + |f32(x) - f(x)| + |f(y) - f(x D^T)| +
    |f(x) (D - D32)^T| + |f(x D^T) - f(x) D^T|``: the two evaluations' rounding, the rounded input's and
    Wigner matrix's effect (all measured), and the float64 equivariance error (1e-14 for an equivariant
    ``module``). Twice their sum plus 32 epsilon (the product with ``D32``) bounds the float32 error on any
    CPU; none of these terms grows when ``module`` breaks equivariance, so the check still fails then."""
    call = call or (lambda m, x: m(x))
    irreps_in, irreps_out = o3.Irreps(irreps_in), o3.Irreps(irreps_out)
    exact = copy.deepcopy(module).double()
    error = bound = 0.0
    with torch.no_grad():
        for _ in range(trials):
            x = torch.randn(*batch_shape, irreps_in.dim, dtype=torch.float32)
            g = o3.rand_matrix(dtype=torch.float64)
            d_in, d_out = irreps_in.D_from_matrix(g), irreps_out.D_from_matrix(g)
            d_in32, d_out32 = d_in.float(), d_out.float()
            y = x @ d_in32.T
            fx, fy = call(module, x), call(module, y)
            ex, ey, ex_rot = (
                call(exact, x.double()),
                call(exact, y.double()),
                call(exact, x.double() @ d_in.T),
            )
            scale = float(ex.abs().max())
            error = max(error, relative_change(fx @ d_out32.T, fy))
            terms = [
                (fy.double() - ey),
                (fx.double() - ex),
                (ey - ex_rot),
                ex @ (d_out - d_out32.double()).T,
            ]
            explained = sum(float(t.abs().max()) for t in terms) / scale
            bound = max(bound, 2 * explained + 32 * torch.finfo(torch.float32).eps)
    return error, bound


def rotation_equivariance_error(
    func: Callable[[torch.Tensor], torch.Tensor],
    irreps_in: o3.Irreps,
    irreps_out: o3.Irreps,
    *,
    batch_shape: tuple[int, ...] = (4, 7),
    trials: int = 3,
    dtype: torch.dtype | None = None,
    generator: torch.Generator | None = None,
) -> float:
    """Largest relative ``|f(D_in(g) x) - D_out(g) f(x)|`` over ``trials`` random rotations ``g``.

    Inputs are Gaussian ``(*batch_shape, irreps_in.dim)``; Wigner matrices come from e3nn
    (``Irreps.D_from_matrix``) and are built in ``dtype``.
    """
    dtype = dtype or torch.get_default_dtype()
    irreps_in, irreps_out = o3.Irreps(irreps_in), o3.Irreps(irreps_out)
    worst = 0.0
    with torch.no_grad():
        worst = _worst_rotation_error(func, irreps_in, irreps_out, batch_shape, trials, dtype, generator)
    return worst


def _worst_rotation_error(func, irreps_in, irreps_out, batch_shape, trials, dtype, generator) -> float:
    worst = 0.0
    for _ in range(trials):
        x = torch.randn(*batch_shape, irreps_in.dim, dtype=dtype, generator=generator)
        g = o3.rand_matrix(dtype=dtype)
        d_in = irreps_in.D_from_matrix(g).to(dtype)
        d_out = irreps_out.D_from_matrix(g).to(dtype)
        worst = max(worst, relative_change(func(x) @ d_out.T, func(x @ d_in.T)))
    return worst


def random_views_and_queries(
    *,
    batch: int = 1,
    views: int = 2,
    height: int = 64,
    width: int = 64,
    query_stride: int = 8,
    baseline: float = 0.5,
    dtype: torch.dtype | None = None,
    generator: torch.Generator | None = None,
):
    """Random images and cameras (all looking roughly at the origin) plus the pixel queries of every camera.

    Returns ``(Views, RayQueries)`` with images ``(B, V, 3, H, W)``.
    """
    from equiperceiver.containers import Views, queries_for_cameras
    from equiperceiver.geometry.se3 import invert_se3, make_se3, random_rotation

    dtype = dtype or torch.get_default_dtype()
    rot = random_rotation(batch, views, dtype=dtype, generator=generator)
    centres = baseline * torch.randn(batch, views, 3, dtype=dtype, generator=generator)
    # place each camera 2 m in front of the origin along its optical axis, then jitter
    centres = centres - 2.0 * rot[..., :, 2]
    world_from_cam = make_se3(rot, centres)
    f = 0.9 * width
    k = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]], dtype=dtype).expand(
        batch, views, 3, 3
    )
    images = torch.rand(batch, views, 3, height, width, dtype=dtype, generator=generator)
    v = Views(images=images, intrinsics=k.clone(), cam_from_world=invert_se3(world_from_cam))
    queries, _ = queries_for_cameras(v.intrinsics, v.cam_from_world, height, width, stride=query_stride)
    return v, queries


def world_frame_check(
    model,
    views,
    queries,
    *,
    trials: int = 3,
    translation_scale: float = 2.0,
    generator: torch.Generator | None = None,
) -> dict:
    """Apply ``trials`` random SE(3) world-frame changes ``g`` to the inputs (views or point cloud) and the
    queries.

    Returns ``{"max_rel_change": max_g |f(g x) - f(x)| / |f(x)|, "frame_error": max_g |R(g x) - g R(x)|}``
    (``frame_error`` is None for models without a canonical frame).
    """
    from equiperceiver.geometry.se3 import random_se3

    model = model.eval()
    with torch.no_grad():
        ref = model(views, queries)
        worst, frame_err = 0.0, None if ref.frame is None else 0.0
        for _ in range(trials):
            dtype = (
                views.images.dtype if hasattr(views, "images") else views.points.dtype
            )  # Views or PointCloud inputs
            g = random_se3(translation_scale=translation_scale, dtype=dtype, generator=generator)
            out = model(views.with_world_change(g), queries.with_world_change(g))
            worst = max(worst, relative_change(ref.prediction, out.prediction))
            if ref.frame is not None:
                frame_err = max(frame_err, float((out.frame - g[:3, :3] @ ref.frame).abs().max()))
    return {"max_rel_change": worst, "frame_error": frame_err}


def outputs_and_gradients_per_key_path(
    module: torch.nn.Module, inputs: list[torch.Tensor], call
) -> dict[str, list[torch.Tensor]]:
    """For ``module.key_path`` in ``project`` and ``reassociate``: ``[output, d/d inputs..., d/d
    parameters...]`` of a fixed linear functional of ``call()`` (the two attention paths must agree on all of
    them). Every parameter must get a gradient (DDP needs one for each)."""
    results = {}
    for key_path in ("project", "reassociate"):
        module.key_path = key_path
        module.zero_grad(set_to_none=True)
        for x in inputs:
            x.grad = None
        out = call()
        (out * torch.linspace(-1, 1, out.shape[-1], dtype=out.dtype)).sum().backward()
        params = [(n, p.grad) for n, p in module.named_parameters()]
        missing = [n for n, g in params if g is None]
        if missing:
            raise AssertionError(f"key_path {key_path!r}: no gradient for {missing}")
        results[key_path] = [out.detach()] + [x.grad.clone() for x in inputs] + [g.clone() for _, g in params]
    return results


def partner_shift(depth_a, depth_b, K, cam_from_world) -> float:
    """The largest distance in pixels between where two depth maps ``(2, H, W)`` of a pair put a pixel in
    the other view (``K (2, 3, 3)``, ``cam_from_world (2, 4, 4)``; pixel centres at +0.5). It is the unit a
    plane-sweep refinement resolves (its planes are spaced in pixels of epipolar motion); a relative depth
    change is not (a far pixel's depth moves by a large fraction for a fraction of a pixel)."""
    from kornia.geometry.camera.perspective import project_points

    from equiperceiver.geometry.depth_maps import unproject_depth

    K = torch.as_tensor(K).double()
    cam_from_world = torch.as_tensor(cam_from_world).double()
    worst = 0.0
    for a, b in ((0, 1), (1, 0)):
        found = []
        for depth in (depth_a[a], depth_b[a]):
            depth = torch.as_tensor(depth).double()
            world = unproject_depth(depth, K[a], cam_from_world[a], torch.ones_like(depth, dtype=torch.bool))
            cam = world @ cam_from_world[b, :3, :3].T + cam_from_world[b, :3, 3]
            found.append(project_points(cam, K[b].expand(len(cam), 3, 3)))
        worst = max(worst, float((found[0] - found[1]).norm(dim=-1).max()))
    return worst

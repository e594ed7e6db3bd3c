"""Autograd functions over the fused kernels: ``(rows, dim)`` in, ``(rows, dim)`` out, in the layout that the
module's index buffers describe (:class:`~equiperceiver.nn.layout_module.LayoutModule`)."""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

NORM_MODES = {"layer": 0, "rms": 1, "none": 2}
ACTIVATIONS = {"gelu": 0, "relu": 1, "silu": 2, "leaky_relu": 3, "tanh": 4}


def _layout(module) -> tuple[torch.Tensor, ...]:
    return (
        module.scalar_index,
        module.vector_index,
        module.channel_of_entry,
        module.group_of_channel,
        module.group_count,
    )


class _LayerNorm(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, scalar_weight, scalar_bias, vector_weight, vector_bias, ops, layout, eps, mode):
        y, *stats = ops.norm_forward(
            x, *layout, scalar_weight, scalar_bias, vector_weight, vector_bias, eps, mode
        )
        ctx.save_for_backward(x, scalar_weight, vector_weight, vector_bias, *stats)
        ctx.ops, ctx.layout, ctx.mode = ops, layout, mode
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, scalar_weight, vector_weight, vector_bias, *stats = ctx.saved_tensors
        gx, g_sw, g_sb, g_vw, g_vb = ctx.ops.norm_backward(
            grad, x, *ctx.layout, scalar_weight, vector_weight, vector_bias, ctx.mode, *stats
        )
        has_sw, has_vw, has_vb = (t is not None for t in (scalar_weight, vector_weight, vector_bias))
        return (
            gx,
            g_sw if has_sw else None,
            g_sb if has_sw else None,
            g_vw if has_vw else None,
            g_vb if has_vb else None,
            None,
            None,
            None,
            None,
        )


class _VectorNeuron(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, direction, ops, layout, eps, kind, unit):
        ctx.save_for_backward(x, direction)
        ctx.ops, ctx.layout, ctx.eps, ctx.kind, ctx.unit = ops, layout, eps, kind, unit
        return ops.vector_neuron_forward(x, direction, *layout, eps, kind, unit)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, direction = ctx.saved_tensors
        gx, gd = ctx.ops.vector_neuron_backward(grad, x, direction, *ctx.layout, ctx.eps, ctx.kind, ctx.unit)
        return gx, gd.to(direction.dtype), None, None, None, None, None


def _same_dtype(x: torch.Tensor, *tensors) -> bool:
    return all(t is None or (t.dtype == x.dtype and t.device == x.device) for t in tensors)


def layer_norm(ops, module, x: torch.Tensor) -> torch.Tensor | None:
    """:class:`~equiperceiver.nn.norm.EquivariantLayerNorm` of ``x (rows, dim)``, or None where the kernel
    does not apply (parameters of another dtype)."""
    params = (module.scalar_weight, module.scalar_bias, module.vector_weight, module.vector_bias)
    if not _same_dtype(x, *params):
        return None
    mode = NORM_MODES[module.vector_mode]
    return _LayerNorm.apply(x, *params, ops, _layout(module), float(module.eps), mode)


def vector_neuron(ops, module, x: torch.Tensor, direction: torch.Tensor) -> torch.Tensor | None:
    """:class:`~equiperceiver.nn.activation.EquivariantActivation` of ``x (rows, dim)`` given the learned
    ``direction (rows, n_vec)``, or None where the kernel does not apply."""
    kind = ACTIVATIONS.get(module.activation)
    if kind is None or not _same_dtype(x, direction):
        return None
    return _VectorNeuron.apply(
        x, direction, ops, _layout(module), float(module.eps), kind, module.projection == "unit"
    )


class _RotateIrreps(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, rotation, ops, plan, transpose):
        y, *wigner = ops.rotate_irreps_forward(x, rotation, *plan, transpose)
        ctx.save_for_backward(x, rotation, *wigner)
        ctx.ops, ctx.plan, ctx.transpose = ops, plan, transpose
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, rotation, *wigner = ctx.saved_tensors
        gx, g_rotation = ctx.ops.rotate_irreps_backward(grad, x, rotation, *ctx.plan, wigner, ctx.transpose)
        return gx, g_rotation, None, None, None


def rotate_irreps(
    ops, x: torch.Tensor, rotation: torch.Tensor, plan: tuple, transpose: bool
) -> torch.Tensor | None:
    """:func:`~equiperceiver.geometry.wigner.rotate_irreps` of ``x (B, M, dim)`` by ``rotation (B, 3, 3)``
    with ``plan = (F, T, blocks, orders, halves, couplings)`` (see ``equivariant.cpp``), or None where the
    kernel does not apply."""
    if not _same_dtype(x, rotation):
        return None
    return _RotateIrreps.apply(x, rotation, ops, plan, transpose)


class _Linear(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, ops, plan):
        y, scaled, *rows_in = ops.linear_forward(x, weight, bias, *plan)
        ctx.save_for_backward(scaled, *(x.new_zeros(0) if r is None else r for r in rows_in))  # None: no path
        ctx.ops, ctx.plan, ctx.has_bias = ops, plan, bias is not None
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        scaled, *rows_in = ctx.saved_tensors
        w_scale, b_scale, side_in, side_out, paths, bias_blocks = ctx.plan
        gx, gw, gb = ctx.ops.linear_backward(
            grad, scaled, rows_in, w_scale, b_scale, ctx.has_bias, side_in, side_out, paths, bias_blocks
        )
        return gx, gw, gb if ctx.has_bias else None, None, None


def linear(
    ops, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, plan: tuple
) -> torch.Tensor | None:
    """The per-type products of :class:`~equiperceiver.nn.linear.EquivariantLinear` on ``x (rows, dim_in)``
    (``plan``: its :meth:`~equiperceiver.nn.linear.EquivariantLinear.kernel_plan`), or None where the kernel
    does not apply (autocast, other dtypes)."""
    if torch.is_autocast_enabled(x.device.type) or not _same_dtype(x, weight, bias):
        return None
    return _Linear.apply(x, weight, bias, ops, plan)


class _CanonicalFrame(torch.autograd.Function):
    @staticmethod
    def forward(ctx, vectors, w1, wd, w2, wo, ops, scales, shapes, cartesian, layout, vn):
        mats = [(w * s).view(shape) for w, s, shape in zip((w1, wd, w2, wo), scales, shapes)]
        frame, *saved = ops.frame_forward(vectors, *mats, cartesian, *layout, *vn, 1e-6)
        ctx.save_for_backward(vectors, *mats, *saved)
        ctx.ops, ctx.scales, ctx.cartesian, ctx.layout, ctx.vn = ops, scales, cartesian, layout, vn
        return frame

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        vectors, *rest = ctx.saved_tensors
        mats, saved = rest[:4], rest[4:]
        g_vectors, *g_mats = ctx.ops.frame_backward(
            grad.contiguous(), saved, vectors, *mats, ctx.cartesian, *ctx.layout, *ctx.vn
        )
        g_weights = [(g * s).flatten() for g, s in zip(g_mats, ctx.scales)]
        return (g_vectors, *g_weights, None, None, None, None, None, None)


def canonical_frame(ops, frame, vectors: torch.Tensor, cartesian: torch.Tensor) -> torch.Tensor | None:
    """:class:`~equiperceiver.model.frame.CanonicalFrame` of its type-1 latents ``vectors (B, N, mul 1o)``
    (e3nn's layout) -> ``(B, 3, 3)``, or None where the kernel does not apply. ``cartesian``: ``A`` with
    ``v_cartesian = A v_e3nn``."""
    mlp = frame.mlp
    act = mlp.act
    linears = (mlp.fc1, getattr(act, "direction", None), mlp.fc2, frame.out)
    kind = ACTIVATIONS.get(getattr(act, "activation", None))
    if kind is None or any(lin is None or lin.n_paths != 1 or lin.linear.bias_numel for lin in linears):
        return None
    weights = [lin.linear.weight for lin in linears]
    if torch.is_autocast_enabled("cpu") or not _same_dtype(vectors, *weights, cartesian):
        return None
    scales = [float(lin.weight_scale[0]) for lin in linears]
    shapes = [(lin.paths[0][2], lin.paths[0][3]) for lin in linears]
    vn = (float(act.eps), kind, act.projection == "unit")
    return _CanonicalFrame.apply(vectors, *weights, ops, scales, shapes, cartesian, _layout(act), vn)


class _SmallLinear(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias, ops, plan):
        w_scale, b_scale, bias_pos, in_pos, out_pos, meta, n_out, max_out = plan
        w = weight * w_scale
        b = bias * b_scale if bias is not None else x.new_zeros(0)
        ctx.save_for_backward(x, w)
        ctx.ops, ctx.plan, ctx.has_bias = ops, plan, bias is not None
        return ops.small_linear_forward(x, w, b, bias_pos, in_pos, out_pos, meta, n_out, max_out)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        x, w = ctx.saved_tensors
        w_scale, b_scale, bias_pos, in_pos, out_pos, meta, _, max_out = ctx.plan
        gx, gw, gb = ctx.ops.small_linear_backward(grad, x, w, bias_pos, in_pos, out_pos, meta, max_out)
        return gx, gw * w_scale, gb * b_scale if ctx.has_bias else None, None, None


def small_linear(
    ops, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, plan: tuple
) -> torch.Tensor | None:
    """:func:`linear` as loops over the rows (``plan``: :meth:`~equiperceiver.nn.linear.EquivariantLinear.
    loop_plan`), for layers too small for matrix products to pay off; None where the kernel does not apply."""
    if torch.is_autocast_enabled(x.device.type) or not _same_dtype(x, weight, bias):
        return None
    return _SmallLinear.apply(x, weight, bias, ops, plan)

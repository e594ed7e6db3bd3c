"""The fused kernels as ``torch.library`` ops, ``torch.ops.equiperceiver.*``.

Schemas, fake implementations (the outputs' shapes and dtypes, for ``torch.compile`` and meta tensors) and
autograd formulas (each backward is an op of its own) are defined here when the package is imported, with no
build; the CPU implementations are the extension's (``TORCH_LIBRARY_IMPL`` in each ``*.cpp``), registered
when :func:`~equiperceiver.nn.kernels.load` imports it. So the ops exist, trace and check (``opcheck``)
wherever this module is imported, and run wherever the extension was built; the modules call them only after
:func:`~equiperceiver.nn.kernels.fused` (which loads it) said yes.

Every op returns, after its result, what its backward reads (marked non-differentiable); the wrappers at the
bottom, which the modules call, return the result alone. Arguments are schema types: the modules' layouts and
plans are index tensors and int lists computed once (module buffers or attributes), nothing per call.
"""

from __future__ import annotations

import torch

LIB = torch.library.Library("equiperceiver", "DEF")

_LAYOUT = "Tensor scalar_index, Tensor vector_index, Tensor channel_of_entry, Tensor group_of_channel, " + (
    "Tensor group_count"
)
_LINEAR_PLAN = "int[] side_in, int[] side_out, int[] paths, int[] bias_blocks, int[] saved"
_ROTATION_PLAN = "int[] coupling_offsets, int[] blocks, int[] orders, int[] halves, bool transpose"
_FRAME_IN = f"float[] scales, int[] shapes, Tensor cartesian, {_LAYOUT}, float eps_vn, int kind, bool unit"
_FRAME_SAVED = ", ".join(f"Tensor {n}" for n in "x0 x1 d x2 pooled c n1 e1 s u2 n2 e2".split())


def _tensors(n: int) -> str:
    return "(" + ", ".join(["Tensor"] * n) + ")"


SCHEMAS = {  # name: (arguments, returns)
    "layer_norm": (
        f"Tensor x, {_LAYOUT}, Tensor? scalar_weight, Tensor? scalar_bias, Tensor? vector_weight, "
        "Tensor? vector_bias, float eps, int mode",
        _tensors(6),
    ),
    "layer_norm_backward": (
        f"Tensor grad, Tensor x, {_LAYOUT}, Tensor? scalar_weight, Tensor? vector_weight, "
        "Tensor? vector_bias, int mode, Tensor scalar_mean, Tensor scalar_rstd, Tensor norms, "
        "Tensor normalised, Tensor group_rrms",
        _tensors(5),
    ),
    "vector_neuron": (f"Tensor x, Tensor direction, {_LAYOUT}, float eps, int kind, bool unit", "Tensor"),
    "vector_neuron_backward": (
        f"Tensor grad, Tensor x, Tensor direction, {_LAYOUT}, float eps, int kind, bool unit",
        _tensors(2),
    ),
    "linear": (
        f"Tensor x, Tensor weight, Tensor? bias, Tensor weight_scale, Tensor bias_scale, {_LINEAR_PLAN}",
        _tensors(2),
    ),
    "linear_backward": (
        "Tensor grad, Tensor x, Tensor weight, Tensor weight_scale, Tensor bias_scale, Tensor saved_rows, "
        f"bool has_bias, {_LINEAR_PLAN}",
        _tensors(3),
    ),
    "small_linear": (
        "Tensor x, Tensor weight, Tensor? bias, Tensor weight_scale, Tensor bias_scale, Tensor bias_pos, "
        "Tensor in_pos, Tensor out_pos, Tensor meta, int n_out, int max_out",
        "Tensor",
    ),
    "small_linear_backward": (
        "Tensor grad, Tensor x, Tensor weight, Tensor weight_scale, Tensor bias_scale, Tensor bias_pos, "
        "Tensor in_pos, Tensor out_pos, Tensor meta, int max_out, bool has_bias",
        _tensors(3),
    ),
    "rotate_irreps": (
        "Tensor x, Tensor rotation, Tensor from_cartesian, Tensor to_cartesian, Tensor couplings, "
        f"{_ROTATION_PLAN}",
        _tensors(2),
    ),
    "rotate_irreps_backward": (
        "Tensor grad, Tensor x, Tensor rotation, Tensor from_cartesian, Tensor to_cartesian, "
        f"Tensor couplings, Tensor wigner, {_ROTATION_PLAN}",
        _tensors(2),
    ),
    "canonical_frame": (
        f"Tensor vectors, Tensor w1, Tensor wd, Tensor w2, Tensor wo, {_FRAME_IN}, float eps_gs",
        _tensors(13),
    ),
    "canonical_frame_backward": (
        f"Tensor grad, Tensor vectors, Tensor w1, Tensor wd, Tensor w2, Tensor wo, {_FRAME_IN}, "
        f"{_FRAME_SAVED}",
        _tensors(5),
    ),
    # classical stereo (equiperceiver/stereo): inference only, no autograd
    "plane_sweep_zncc": (
        "Tensor ref, Tensor[] srcs, Tensor[] directions, Tensor[] translations, Tensor depths, int window, "
        "float min_texture, int keep",
        "Tensor",
    ),
    "sgm_aggregate": ("Tensor costs, float p1, float p2", "Tensor"),
    "sgm_winner": ("Tensor total, Tensor inverse, float min_curvature", _tensors(2)),
    # the model's plane-sweep matching costs (equiperceiver/model/matching.py): inference only
    "plane_sweep_features": (
        "Tensor features, Tensor intrinsics, Tensor cam_from_world, Tensor origins, Tensor directions, "
        "Tensor depths, int image_height, int image_width",
        "Tensor",
    ),
}
#: the ops without autograd (called on tensors that need no gradient)
INFERENCE_ONLY = ("plane_sweep_zncc", "sgm_aggregate", "sgm_winner", "plane_sweep_features")
for _name, (_arguments, _returns) in SCHEMAS.items():
    torch.library.define(f"equiperceiver::{_name}", f"({_arguments}) -> {_returns}", lib=LIB)

OPS = torch.ops.equiperceiver
NORM_MODES = {"layer": 0, "rms": 1, "none": 2}
ACTIVATIONS = {"gelu": 0, "relu": 1, "silu": 2, "leaky_relu": 3, "tanh": 4}
ALIGN = 16  # elements: where linear.cpp and rotate_irreps.cpp start each packed block (64 bytes of float32)


def aligned(n):
    """``n`` elements rounded up to a multiple of :data:`ALIGN`."""
    return (n + ALIGN - 1) // ALIGN * ALIGN


def _fake(name):
    return torch.library.register_fake(f"equiperceiver::{name}", lib=LIB)


def _side(side) -> list[tuple[int, int]]:
    """``(mul, 2l+1)`` per block of a linear's side description (see ``linear.cpp``)."""
    return [(side[i + 2], side[i + 3]) for i in range(2, len(side), 4)]


# ---- fake implementations: the shapes and dtypes that the C++ ones return (all contiguous)


@_fake("layer_norm")
def _(x, si, vi, ch, grp, count, sw, sb, vw, vb, eps, mode):
    rows, ns, nv, nc, ng = x.shape[0], si.shape[0], vi.shape[0], grp.shape[0], count.shape[0]
    norms = nv > 0 and mode != 2
    scalar_stats = [x.new_empty(rows if ns else 0) for _ in range(2)]
    channel_stats = [x.new_empty(rows, nc if norms else 0) for _ in range(2)]
    return x.new_empty(x.shape), *scalar_stats, *channel_stats, x.new_empty(rows, ng if norms else 0)


@_fake("layer_norm_backward")
def _(grad, x, si, vi, ch, grp, count, sw, vw, vb, mode, *stats):
    ns, nc = si.shape[0], grp.shape[0]
    n_sw, n_vw, n_vb = (
        (ns if sw is not None else 0),
        (nc if vw is not None else 0),
        (nc if vb is not None else 0),
    )
    return x.new_empty(x.shape), x.new_empty(n_sw), x.new_empty(n_sw), x.new_empty(n_vw), x.new_empty(n_vb)


@_fake("vector_neuron")
def _(x, direction, si, vi, ch, grp, count, eps, kind, unit):
    return x.new_empty(x.shape)


@_fake("vector_neuron_backward")
def _(grad, x, direction, si, vi, ch, grp, count, eps, kind, unit):
    return x.new_empty(x.shape), x.new_empty(direction.shape)


@_fake("linear")
def _(x, weight, bias, w_scale, b_scale, side_in, side_out, paths, bias_blocks, saved):
    rows = x.shape[0]
    n_out = sum(mul * d for mul, d in _side(side_out))
    total = sum(aligned(rows * mul * d) for (mul, d), keep in zip(_side(side_in), saved) if keep)
    return x.new_empty(rows, n_out), x.new_empty(total)


@_fake("linear_backward")
def _(grad, x, weight, w_scale, b_scale, saved_rows, has_bias, side_in, side_out, paths, bias_blocks, saved):
    out = _side(side_out)
    n_bias = sum(out[bias_blocks[i]][0] * out[bias_blocks[i]][1] for i in range(0, len(bias_blocks), 2))
    return (
        grad.new_empty(grad.shape[0], sum(mul * d for mul, d in _side(side_in))),
        weight.new_empty(weight.shape),
        weight.new_empty(n_bias if has_bias else 0),
    )


@_fake("small_linear")
def _(x, weight, bias, w_scale, b_scale, bias_pos, in_pos, out_pos, meta, n_out, max_out):
    return x.new_empty(x.shape[0], n_out)


@_fake("small_linear_backward")
def _(grad, x, weight, w_scale, b_scale, bias_pos, in_pos, out_pos, meta, max_out, has_bias):
    return (
        x.new_empty(x.shape),
        weight.new_empty(weight.shape),
        x.new_empty(bias_pos.shape[0] if has_bias else 0),
    )


@_fake("rotate_irreps")
def _(x, rotation, from_cartesian, to_cartesian, couplings, offsets, blocks, orders, halves, transpose):
    return x.new_empty(x.shape), rotation.new_empty(rotation.shape[0], sum((2 * l + 1) ** 2 for l in orders))


@_fake("rotate_irreps_backward")
def _(grad, x, rotation, *rest):
    return grad.new_empty(x.shape), rotation.new_empty(rotation.shape)


@_fake("canonical_frame")
def _(vectors, w1, wd, w2, wo, scales, shapes, *rest):
    b, n = vectors.shape[0], vectors.shape[1]
    mul, h, h2 = shapes[0], shapes[1], shapes[5]
    rows = b * n
    new = vectors.new_empty
    x0, x1, d, x2 = new(rows * 3, mul), new(rows * 3, h), new(rows * 3, h), new(rows, 3 * h)
    pooled, c = new(b, 3, h2), new(b, 3, 2)
    n1, e1, s, u2, n2, e2 = new(b, 1), new(b, 3), new(b, 1), new(b, 3), new(b, 1), new(b, 3)
    return new(b, 3, 3), x0, x1, d, x2, pooled, c, n1, e1, s, u2, n2, e2


@_fake("canonical_frame_backward")
def _(grad, vectors, w1, wd, w2, wo, *rest):
    return tuple(t.new_empty(t.shape) for t in (vectors, w1, wd, w2, wo))


# ---- autograd: each backward is the backward op; the saved outputs are not differentiable


_EAGER: dict = {}  # op name -> its eager autograd.Function (below)


def _autograd(name, setup, backward):
    """Registers ``backward`` (and ``setup``, which saves what it reads) as the op's autograd formula, and
    makes the same pair an ``autograd.Function`` over the op for eager calls (:func:`_caller`)."""
    op = getattr(OPS, name).default
    inputs = len(op._schema.arguments)

    def setup_context(ctx, inputs, output):
        setup(ctx, inputs, output)
        if isinstance(output, tuple):
            ctx.mark_non_differentiable(*output[1:])
        ctx.set_materialize_grads(False)  # (no zeros for the saved outputs' gradients)

    def backward_or_none(ctx, grad, *rest):
        return (None,) * inputs if grad is None else backward(ctx, grad, *rest)

    torch.library.register_autograd(
        f"equiperceiver::{name}", backward_or_none, setup_context=setup_context, lib=LIB
    )

    def forward(ctx, *args):
        with torch._C._AutoDispatchBelowAutograd():  # straight to the CPU implementation
            output = op(*args)
        setup_context(ctx, args, output)
        return output

    methods = {"forward": staticmethod(forward), "backward": staticmethod(backward_or_none)}
    _EAGER[name] = type(f"Eager_{name}", (torch.autograd.Function,), methods)


def _caller(name):
    """``op(*args)``, the registered op as it is under ``torch.compile`` (traced: its fake implementation and
    registered autograd formula). Eager calls take a shortcut past the dispatcher's Python autograd kernel
    (about 80 us a call forward and backward, as much as a small layer's work): the same formula as an
    ``autograd.Function`` whose forward calls the op below autograd, or the op below autograd alone where
    no gradient is needed."""
    op, eager = getattr(OPS, name).default, _EAGER[name]

    def call(*args):
        if torch.compiler.is_compiling():
            return op(*args)
        if torch.is_grad_enabled() and torch._C._any_requires_grad(*args):
            return eager.apply(*args)
        with torch._C._AutoDispatchBelowAutograd():
            return op(*args)

    return call


def _layer_norm_setup(ctx, inputs, output):
    x, si, vi, ch, grp, count, sw, sb, vw, vb, eps, mode = inputs
    ctx.save_for_backward(x, si, vi, ch, grp, count, sw, vw, vb, *output[1:])
    ctx.mode, ctx.has = mode, (sw is not None, vw is not None, vb is not None)


def _layer_norm_backward(ctx, grad, *_):
    x, si, vi, ch, grp, count, sw, vw, vb, *stats = ctx.saved_tensors
    gx, g_sw, g_sb, g_vw, g_vb = OPS.layer_norm_backward.default(
        grad, x, si, vi, ch, grp, count, sw, vw, vb, ctx.mode, *stats
    )
    has_sw, has_vw, has_vb = ctx.has
    params = (
        g_sw if has_sw else None,
        g_sb if has_sw else None,
        g_vw if has_vw else None,
        g_vb if has_vb else None,
    )
    return gx, None, None, None, None, None, *params, None, None


def _vector_neuron_setup(ctx, inputs, output):
    x, direction, *layout = inputs[:7]
    ctx.save_for_backward(x, direction, *layout)
    ctx.args = inputs[7:]


def _vector_neuron_backward(ctx, grad):
    gx, gd = OPS.vector_neuron_backward.default(grad, *ctx.saved_tensors, *ctx.args)
    return gx, gd, *(None,) * 8


def _linear_setup(ctx, inputs, output):
    x, weight, bias, w_scale, b_scale, *plan = inputs
    ctx.save_for_backward(x, weight, w_scale, b_scale, output[1])
    ctx.plan, ctx.has_bias = plan, bias is not None


def _linear_backward(ctx, grad, _):
    x, weight, w_scale, b_scale, saved_rows = ctx.saved_tensors
    gx, gw, gb = OPS.linear_backward.default(
        grad, x, weight, w_scale, b_scale, saved_rows, ctx.has_bias, *ctx.plan
    )
    return gx, gw, gb if ctx.has_bias else None, *(None,) * 7


def _small_linear_setup(ctx, inputs, output):
    x, weight, bias, w_scale, b_scale, bias_pos, in_pos, out_pos, meta, n_out, max_out = inputs
    ctx.save_for_backward(x, weight, w_scale, b_scale, bias_pos, in_pos, out_pos, meta)
    ctx.max_out, ctx.has_bias = max_out, bias is not None


def _small_linear_backward(ctx, grad):
    gx, gw, gb = OPS.small_linear_backward.default(grad, *ctx.saved_tensors, ctx.max_out, ctx.has_bias)
    return gx, gw, gb if ctx.has_bias else None, *(None,) * 8


def _rotate_irreps_setup(ctx, inputs, output):
    x, rotation, from_cartesian, to_cartesian, couplings, *plan = inputs
    ctx.save_for_backward(x, rotation, from_cartesian, to_cartesian, couplings, output[1])
    ctx.plan = plan


def _rotate_irreps_backward(ctx, grad, _):
    gx, g_rotation = OPS.rotate_irreps_backward.default(grad, *ctx.saved_tensors, *ctx.plan)
    return gx, g_rotation, *(None,) * 8


def _frame_setup(ctx, inputs, output):
    vectors, w1, wd, w2, wo, scales, shapes, cartesian, si, vi, ch, grp, count, *vn = inputs
    ctx.save_for_backward(vectors, w1, wd, w2, wo, cartesian, si, vi, ch, grp, count, *output[1:])
    ctx.scales, ctx.shapes, ctx.vn = scales, shapes, vn[:3]


def _frame_backward(ctx, grad, *_):
    vectors, w1, wd, w2, wo, cartesian, si, vi, ch, grp, count, *saved = ctx.saved_tensors
    grads = OPS.canonical_frame_backward.default(
        grad,
        vectors,
        w1,
        wd,
        w2,
        wo,
        ctx.scales,
        ctx.shapes,
        cartesian,
        si,
        vi,
        ch,
        grp,
        count,
        *ctx.vn,
        *saved,
    )
    return *grads, *(None,) * 12


_autograd("layer_norm", _layer_norm_setup, _layer_norm_backward)
_autograd("vector_neuron", _vector_neuron_setup, _vector_neuron_backward)
_autograd("linear", _linear_setup, _linear_backward)
_autograd("small_linear", _small_linear_setup, _small_linear_backward)
_autograd("rotate_irreps", _rotate_irreps_setup, _rotate_irreps_backward)
_autograd("canonical_frame", _frame_setup, _frame_backward)


@_fake("plane_sweep_zncc")
def _(ref, srcs, directions, translations, depths, window, min_texture, keep):
    return ref.new_empty(ref.shape[0], ref.shape[1], depths.shape[0])


@_fake("plane_sweep_features")
def _(features, intrinsics, cam_from_world, origins, directions, depths, image_height, image_width):
    return origins.new_empty(origins.shape[0], origins.shape[1], 2 * depths.shape[0])


@_fake("sgm_aggregate")
def _(costs, p1, p2):
    return costs.new_empty(costs.shape)


@_fake("sgm_winner")
def _(total, inverse, min_curvature):
    return total.new_empty(total.shape[:2]), total.new_empty(total.shape[:2])


# ---- what the modules call: the op's result alone

_layer_norm = _caller("layer_norm")
_vector_neuron = _caller("vector_neuron")
_linear = _caller("linear")
_small_linear = _caller("small_linear")
_rotate_irreps = _caller("rotate_irreps")
_canonical_frame = _caller("canonical_frame")


def layer_norm(x, layout, scalar_weight, scalar_bias, vector_weight, vector_bias, eps: float, mode: int):
    """:class:`~equiperceiver.nn.norm.EquivariantLayerNorm` of ``x (rows, dim)`` -> ``(rows, dim)``;
    ``layout``: the module's five index tensors (:meth:`~equiperceiver.nn.layout_module.LayoutModule.
    kernel_layout`), ``mode`` of :data:`NORM_MODES`."""
    return _layer_norm(x, *layout, scalar_weight, scalar_bias, vector_weight, vector_bias, eps, mode)[0]


def vector_neuron(x, direction, layout, eps: float, kind: int, unit: bool):
    """:class:`~equiperceiver.nn.activation.EquivariantActivation` of ``x (rows, dim)`` given the learned
    ``direction (rows, n_vec)`` -> ``(rows, dim)``; ``kind`` of :data:`ACTIVATIONS`."""
    return _vector_neuron(x, direction, *layout, eps, kind, unit)


def linear(x, weight, bias, weight_scale, bias_scale, plan):
    """:class:`~equiperceiver.nn.linear.EquivariantLinear`'s per-type products of ``x (rows, dim_in)`` ->
    ``(rows, dim_out)`` as matrix products; ``plan``: ``(side_in, side_out, paths, bias_blocks, saved)``."""
    return _linear(x, weight, bias, weight_scale, bias_scale, *plan)[0]


def small_linear(x, weight, bias, weight_scale, bias_scale, plan):
    """:func:`linear` as loops over the rows; ``plan``: ``(bias_pos, in_pos, out_pos, meta, n_out,
    max_out)``."""
    return _small_linear(x, weight, bias, weight_scale, bias_scale, *plan)


def rotate_irreps(x, rotation, constants, plan, transpose: bool):
    """:func:`~equiperceiver.geometry.wigner.rotate_irreps` of ``x (B, M, dim)`` by ``rotation (B, 3, 3)``;
    ``constants``: ``(F, T, couplings)`` in ``x``'s dtype, ``plan``: ``(coupling_offsets, blocks, orders,
    halves)`` (:class:`~equiperceiver.nn.rotation.IrrepsRotation`)."""
    return _rotate_irreps(x, rotation, *constants, *plan, transpose)[0]


def canonical_frame(vectors, arguments):
    """:class:`~equiperceiver.model.frame.CanonicalFrame` of its type-1 latents ``vectors (B, N, mul 1o)``
    (e3nn's layout) -> ``(B, 3, 3)``; ``arguments``: the rest of the op's inputs, in its schema's order
    (:meth:`~equiperceiver.model.frame.CanonicalFrame.kernel_arguments`)."""
    return _canonical_frame(vectors, *arguments)[0]


def plane_sweep_zncc(ref, srcs, directions, translations, depths, window: int, min_texture: float, keep: int):
    """:func:`~equiperceiver.stereo.matching.multi_view_zncc_costs`: ``(H, W, D)`` costs of ``ref (H, W)``
    against the partners ``srcs`` (a list of ``(H', W')``, float32) on the planes ``depths (D,)``, per pixel
    and plane the mean of the ``keep`` lowest; ``directions[i] (3, H W)``, ``translations[i] (3,)``: partner
    ``i``'s homogeneous pixel ``directions[i][:, p] d + translations[i]`` of pixel ``p`` at depth ``d``."""
    return OPS.plane_sweep_zncc(ref, srcs, directions, translations, depths, window, min_texture, keep)


def sgm_aggregate(costs, p1: float, p2: float):
    """:func:`~equiperceiver.stereo.matching.aggregate` of ``costs (H, W, D)`` float32 -> ``(H, W, D)``."""
    return OPS.sgm_aggregate(costs, p1, p2)


def sgm_winner(total, inverse, min_curvature: float):
    """:func:`~equiperceiver.stereo.matching.winner` of ``total (H, W, D)`` float32 and the planes' inverse
    depths ``inverse (D,)`` -> depth ``(H, W)`` and the ratio of the best cost to the best beyond its
    neighbours ``(H, W)``."""
    return OPS.sgm_winner(total, inverse, min_curvature)


def plane_sweep_features(features, intrinsics, cam_from_world, origins, directions, depths, image_size):
    """:class:`~equiperceiver.model.matching.PlaneSweepCost` without a gradient: channel-last unit
    ``features (B, V, h, w, C)``, ``intrinsics (B, V, 3, 3)``, ``cam_from_world (B, V, 4, 4)``, rays
    ``origins, directions (B, Q, 3)``, ``depths (K,)`` (all float32), ``image_size (H, W)`` of the intrinsics
    -> ``(B, Q, 2K)``: K costs, then K fractions of the views that see each point."""
    return OPS.plane_sweep_features(
        features,
        intrinsics,
        cam_from_world,
        origins,
        directions,
        depths,
        int(image_size[0]),
        int(image_size[1]),
    )

"""The fused CPU kernels equal the modules' PyTorch reference code: values and every gradient, in each layout,
norm mode, projection and activation; the attention block and the model take them and stay equivariant.
Each comparison also checks that the kernels' run called the ``torch.ops.equiperceiver`` ops (forward and
backward): a silent fallback to the reference would compare the reference with itself."""

import collections
import contextlib
import copy
import math

import pytest
import torch
from e3nn import o3
from torch.utils._python_dispatch import TorchDispatchMode

from equiperceiver.nn import EquivariantAttentionBlock, kernels
from equiperceiver.nn.activation import ACTIVATIONS, EquivariantActivation
from equiperceiver.nn.norm import EquivariantLayerNorm

IRREPS = o3.Irreps("6x0e+4x1o+2x2e+2x4e+2x8e")


class CountOps(TorchDispatchMode):
    """Counts the calls of ``torch.ops.equiperceiver`` ops (by name, backward ops included) while active."""

    def __init__(self):
        super().__init__()
        self.calls = collections.Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.namespace == "equiperceiver":
            self.calls[func.__name__.split(".")[0]] += 1
        return func(*args, **(kwargs or {}))


@contextlib.contextmanager
def expect_ops(flag: str, *names: str):
    """With the kernels on (``flag == "1"``), each op of ``names`` and its backward must be called; off,
    none."""
    with CountOps() as counter:
        yield counter
    if flag == "1":
        missing = [n for name in names for n in (name, name + "_backward") if not counter.calls[n]]
        assert not missing, f"the fused run did not call {missing} (called: {dict(counter.calls)})"
    else:
        assert not counter.calls, f"the reference run called fused ops: {dict(counter.calls)}"


def _both(monkeypatch, module, x, grad, ops=()):
    """``[output, input gradient, parameter gradients...]`` with the reference code and with the kernels
    (which must call ``ops``)."""
    results = []
    for flag in ("0", "1"):
        monkeypatch.setenv(kernels.ENV, flag)
        x.grad = None
        module.zero_grad()
        with expect_ops(flag, *ops):
            y = module(x)
            y.backward(grad)
        results.append([y.detach(), x.grad.clone()] + [p.grad.clone() for p in module.parameters()])
    return results


def _assert_close(reference, fused, tol):
    assert len(reference) == len(fused)
    for a, b in zip(reference, fused):
        scale = max(1.0, float(a.abs().max()))
        assert (a - b).abs().max() <= tol * scale


@pytest.mark.parametrize("mode", ["layer", "rms", "none"])
@pytest.mark.parametrize("component_major", [False, True])
@pytest.mark.parametrize("affine", [True, False])
def test_layer_norm_kernel_equals_reference(ops, monkeypatch, float64, mode, component_major, affine):
    norm = EquivariantLayerNorm(IRREPS, vector_mode=mode, component_major=component_major, affine=affine)
    with torch.no_grad():
        for p in norm.parameters():
            p.normal_()
    x = torch.randn(3, 11, IRREPS.dim, requires_grad=True)
    with torch.no_grad():
        x[0, 0, 6:] = 0.0  # zero channels: finite gradients both ways
    reference, fused = _both(monkeypatch, norm, x, torch.randn(3, 11, IRREPS.dim), ["layer_norm"])
    _assert_close(reference, fused, 1e-11)
    assert all(torch.isfinite(t).all() for t in fused)


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("projection", ["unit", "paper"])
@pytest.mark.parametrize("component_major", [False, True])
def test_vector_neuron_kernel_equals_reference(
    ops, monkeypatch, float64, activation, projection, component_major
):
    act = EquivariantActivation(
        IRREPS, activation=activation, projection=projection, component_major=component_major
    )
    x = torch.randn(2, 13, IRREPS.dim, requires_grad=True)
    reference, fused = _both(monkeypatch, act, x, torch.randn(2, 13, IRREPS.dim), ["vector_neuron"])
    _assert_close(reference, fused, 1e-11)


EPS32 = torch.finfo(torch.float32).eps


def _rounding_unit(module, x, grad, truth, trials=8):
    """Per output tensor, the largest change of the float64 results when every input (``x``, ``grad`` and
    the parameters) is perturbed by a relative ``EPS32`` with random signs, plus ``EPS32`` times the result's
    size: the error that rounding the inputs and the result to float32 alone causes, i.e. the conditioning of
    that output at float32's precision."""
    state = {k: v.double() for k, v in module.state_dict().items()}
    spread = [torch.zeros_like(t) for t in truth]
    for trial in range(trials):
        generator = torch.Generator().manual_seed(1000 + trial)

        def nudge(t):
            signs = torch.randint(0, 2, t.shape, generator=generator, dtype=torch.float64) * 2 - 1
            return t.double() * (1 + EPS32 * signs)

        perturbed = copy.deepcopy(module).double()
        perturbed.load_state_dict({k: nudge(v) for k, v in state.items()})
        out = _evaluate(perturbed, nudge(x), nudge(grad))
        spread = [torch.maximum(s, (o - t).abs()) for s, o, t in zip(spread, out, truth)]
    return [float(s.max()) + EPS32 * float(t.abs().max()) for s, t in zip(spread, truth)]


def _evaluate(module, x, grad):
    """``[output, input gradient, parameter gradients...]`` of ``module`` at ``x`` (a copy)."""
    x = x.detach().clone().requires_grad_()
    module.zero_grad()
    y = module(x)
    y.backward(grad)
    return [y.detach(), x.grad.clone()] + [p.grad.clone() for p in module.parameters()]


def _float32_error_ratios(module, x, grad, results) -> dict[str, float]:
    """Each float32 result's error against a float64 evaluation over the bound derived from the problem, not
    from one CPU's measured error. A backward-stable float32 evaluation equals the exact result at inputs
    perturbed by at most ``k`` roundings, ``k`` the longest chain of rounded operations (a sum over the
    largest irreps block, at most ``block`` terms; random rounding errors add up like ``sqrt(k)``), so its
    error is at most ``sqrt(k)`` rounding units (:func:`_rounding_unit`); a factor 4 covers the tail of that
    sum. The bound holds for any compiler's or CPU's order of operations (with or without fused
    multiply-adds)."""
    truth = _evaluate(copy.deepcopy(module).double(), x.double(), grad.double())
    units = _rounding_unit(module, x, grad, truth)
    block = max(mul * ir.dim for mul, ir in module.irreps_in)
    factor = 4 * math.sqrt(block)
    names = ["output", "input gradient"] + [f"gradient of {n}" for n, _ in module.named_parameters()]
    assert len(names) == len(results) == len(truth) == len(units)
    ratios = {}
    for name, value, t, unit in zip(names, results, truth, units):
        assert unit < 1e-2 * float(t.abs().max()), f"{name}: too ill-conditioned to test in float32"
        ratios[name] = float((value.double() - t).abs().max()) / (factor * unit)
    return ratios


@pytest.mark.parametrize("irreps", [IRREPS, o3.Irreps("16x0e+8x1o+8x2e+8x4e"), o3.Irreps("5x1o")])
@pytest.mark.parametrize("kind", [EquivariantLayerNorm, EquivariantActivation])
def test_float32_kernels_are_as_accurate_as_the_reference(ops, monkeypatch, irreps, kind):
    """Both paths' float32 results within the derived bound (:func:`_float32_error_ratios`); the reference
    code must meet it too (a check of the bound itself). Negative control: the same layer with its input
    rounded to float16 first, an error a wrong kernel (a float16 intermediate) would make, exceeds it."""
    torch.manual_seed(0)
    module = kind(irreps)
    x = torch.randn(64, irreps.dim, requires_grad=True)
    grad = torch.randn(64, irreps.dim)
    op = "layer_norm" if kind is EquivariantLayerNorm else "vector_neuron"
    reference, fused = _both(monkeypatch, module, x, grad, [op])
    monkeypatch.setenv(kernels.ENV, "0")
    for path, results in (("reference", reference), ("kernel", fused)):
        ratios = _float32_error_ratios(module, x, grad, results)
        assert max(ratios.values()) <= 1.0, f"{path}: errors over the float32 bound: {ratios}"
    coarse = _evaluate(module, x.detach().half().float(), grad)
    assert _float32_error_ratios(module, x, grad, coarse)["output"] > 10.0


def test_attention_block_with_kernels_equals_reference(ops, monkeypatch, float64):
    block = EquivariantAttentionBlock(IRREPS, num_heads=2, component_major=True)
    x = torch.randn(2, 9, IRREPS.dim, requires_grad=True)
    ops = ["layer_norm", "vector_neuron"]  # (at 18 rows the linears are dense products)
    reference, fused = _both(monkeypatch, block, x, torch.randn(2, 9, IRREPS.dim), ops)
    _assert_close(reference, fused, 1e-11)


def test_kernel_gradients_pass_gradcheck(ops, float64):
    norm = EquivariantLayerNorm(IRREPS, component_major=True)
    act = EquivariantActivation(IRREPS, component_major=True)
    x = torch.randn(5, IRREPS.dim, requires_grad=True)
    with expect_ops("1", "layer_norm", "vector_neuron"):
        assert torch.autograd.gradcheck(lambda t: act(norm(t)), (x,))


def test_bfloat16_and_disabled_take_the_reference(ops, monkeypatch):
    norm = EquivariantLayerNorm(IRREPS)
    calls = []
    monkeypatch.setattr(kernels, "load", lambda: calls.append(1) or ops)
    norm(torch.randn(4, IRREPS.dim, dtype=torch.bfloat16).float())
    assert calls, "float32 input should use the kernels"
    calls.clear()
    norm.to(torch.bfloat16)(torch.randn(4, IRREPS.dim, dtype=torch.bfloat16))
    assert not calls
    monkeypatch.setenv(kernels.ENV, "0")
    norm.float()(torch.randn(4, IRREPS.dim))
    assert not calls


@pytest.mark.parametrize("transpose", [False, True])
@pytest.mark.parametrize("irreps", ["64x0e+16x1o+8x2e+8x4e+8x8e", "2x0e+3x1o+2x3o+1x5e+2x1o+1x6e", "4x0e"])
def test_rotate_irreps_kernel_equals_reference(ops, monkeypatch, float64, transpose, irreps):
    from equiperceiver.nn.rotation import rotate_irreps

    irreps = o3.Irreps(irreps)
    x = torch.randn(2, 5, irreps.dim, requires_grad=True)
    rotation = o3.rand_matrix(2).requires_grad_()
    grad = torch.randn(2, 5, irreps.dim)
    results = []
    for flag in ("0", "1"):
        monkeypatch.setenv(kernels.ENV, flag)
        x.grad = rotation.grad = None
        with expect_ops(flag, "rotate_irreps"):
            y = rotate_irreps(x, irreps, rotation, transpose=transpose)
            y.backward(grad)
        # 0e only: the rotation is unused
        g_rotation = torch.zeros(2, 3, 3) if rotation.grad is None else rotation.grad.clone()
        results.append([y.detach(), x.grad.clone(), g_rotation])
    _assert_close(*results, 1e-12)


def _linear_cases():
    from equiperceiver.nn.irreps_layout import component_major_order, head_major_permutation

    irreps = o3.Irreps("8x0e+4x1o+2x2e+2x4e")
    uneven_in, uneven_out = o3.Irreps("3x0e+2x1o+1x1o+2x2e+1x5o"), o3.Irreps("2x0e+3x1o+1x3o+2x0e")
    return {
        "e3nn": (irreps, irreps, {}),
        "component": (irreps, irreps, dict(input_order=component_major_order(irreps), output_order=None)),
        "heads out": (irreps, irreps, dict(output_order=head_major_permutation(irreps, 2))),
        "heads in": (
            irreps,
            irreps,
            dict(input_order=head_major_permutation(irreps, 2), output_order=component_major_order(irreps)),
        ),
        "unsimplified, unused and path-less blocks": (uneven_in, uneven_out, {}),
    }


@pytest.mark.parametrize("case", sorted(_linear_cases()))
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("loops", [True, False], ids=["row loops", "matrix products"])
def test_linear_kernel_equals_reference(ops, monkeypatch, float64, case, bias, loops):
    from equiperceiver.nn import linear as linear_module
    from equiperceiver.nn.linear import EquivariantLinear

    monkeypatch.setattr(linear_module, "LOOP_MACS", 10**12 if loops else 0)

    irreps_in, irreps_out, orders = _linear_cases()[case]
    lin = EquivariantLinear(irreps_in, irreps_out, bias=bias, mode="per_type")
    lin.add_layout("test", **orders)
    with torch.no_grad():
        for p in lin.parameters():
            p.normal_()
    x = torch.randn(3, 4, irreps_in.dim, requires_grad=True)
    grad = torch.randn(3, 4, irreps_out.dim)
    results = []
    for flag in ("0", "1"):
        monkeypatch.setenv(kernels.ENV, flag)
        x.grad = None
        lin.zero_grad()
        with expect_ops(flag, "small_linear" if loops else "linear"):
            lin(x, "test").backward(grad)
        results.append([lin(x, "test").detach(), x.grad.clone()] + [p.grad.clone() for p in lin.parameters()])
    _assert_close(*results, 1e-12)


def test_linear_under_autocast_takes_the_reference(ops, monkeypatch):
    from equiperceiver.nn.linear import EquivariantLinear

    lin = EquivariantLinear(IRREPS, IRREPS, mode="per_type")
    with CountOps() as counter, torch.autocast("cpu", dtype=torch.bfloat16):
        y = lin(torch.randn(4, IRREPS.dim))
    assert y.dtype == torch.bfloat16 and not counter.calls
    with CountOps() as counter:  # and without autocast the op serves
        lin(torch.randn(4, IRREPS.dim))
    assert counter.calls["small_linear"] == 1


@pytest.mark.parametrize("channels", [0, 6])
def test_canonical_frame_kernel_equals_reference(ops, monkeypatch, float64, channels):
    from equiperceiver.model.frame import CanonicalFrame

    irreps = o3.Irreps("4x0e+5x1o+2x2e")
    frame = CanonicalFrame(irreps, channels=channels)
    latents = torch.randn(2, 7, irreps.dim, requires_grad=True)
    results = _both(monkeypatch, frame, latents, torch.randn(2, 3, 3), ["canonical_frame"])
    _assert_close(*results, 1e-11)
    rotation = results[1][0]
    # orthonormal up to the eps of its normalisations
    assert torch.allclose(rotation.transpose(1, 2) @ rotation, torch.eye(3).expand(2, 3, 3), atol=1e-8)


def test_linear_cost_model_is_the_cpus():
    """On another device than the CPU, ``mode="auto"`` is one dense product (the cost model's constants are
    the CPU's); ``meta`` stands in for CUDA (the same branch)."""
    from equiperceiver.nn.linear import EquivariantLinear

    lin = EquivariantLinear(IRREPS, IRREPS)
    rows = 100_000  # per type on the CPU
    assert not lin.use_dense(rows) and not lin.use_dense(rows, device=torch.device("cpu"))
    assert lin.use_dense(rows, device=torch.device("cuda")) and lin.use_dense(
        rows, device=torch.device("meta")
    )
    with CountOps() as counter:
        y = lin.to("meta")(torch.empty(rows, IRREPS.dim, device="meta"))
    assert y.shape == (rows, IRREPS.dim) and not counter.calls


def test_kernels_and_geometry_import_no_model():
    """The kernels package imports nothing of equiperceiver but itself (the modules pass it what it needs);
    geometry imports no nn (the fused rotation is nn's: ``equiperceiver.nn.rotation``)."""
    import ast
    import subprocess
    import sys
    from pathlib import Path

    for path in Path(kernels.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            names += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for name in names:
                assert not name.startswith("equiperceiver") or name.startswith("equiperceiver.nn.kernels"), (
                    f"{path.name} imports {name}"
                )
    code = (
        "import sys, pkgutil, importlib, equiperceiver.geometry as g\n"
        "for m in pkgutil.iter_modules(g.__path__):\n"
        "    importlib.import_module('equiperceiver.geometry.' + m.name)\n"
        "print(sorted(m for m in sys.modules if m.startswith(('equiperceiver.nn', 'equiperceiver.model'))))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", result.stdout

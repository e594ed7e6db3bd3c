"""The fused kernels are real ``torch.library`` ops: ``opcheck`` passes for each (schema, fake implementation,
autograd registration, AOT dispatch with dynamic shapes), with the arguments the modules actually pass; and
``torch.compile`` of a model traces through them (the compiled graphs call them) and gives the eager result to
float32 rounding."""

import collections
import copy
import dataclasses
import time

import pytest
import torch
from e3nn import o3
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_map

from equiperceiver.containers import RayQueries
from equiperceiver.nn import EquivariantAttentionBlock, kernels
from equiperceiver.nn.activation import EquivariantActivation
from equiperceiver.nn.irreps_layout import component_major_order, head_major_permutation
from equiperceiver.nn.kernels.ops import NORM_MODES, SCHEMAS
from equiperceiver.nn.linear import EquivariantLinear
from equiperceiver.nn.norm import EquivariantLayerNorm
from equiperceiver.nn.rotation import rotate_irreps

IRREPS = o3.Irreps("6x0e+4x1o+2x2e+2x4e")
EPS32 = torch.finfo(torch.float32).eps


@pytest.fixture(scope="module")
def built(ops):
    """The extension (the ops' CPU implementations): tests/conftest.py's ``ops``."""
    return ops


class _Record(TorchDispatchMode):
    """Keeps (a copy of) the arguments of each ``torch.ops.equiperceiver`` call, by op name."""

    def __init__(self):
        super().__init__()
        self.calls = collections.defaultdict(list)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.namespace == "equiperceiver":
            keep = tree_map(
                lambda t: (
                    t.detach().clone().requires_grad_(t.requires_grad) if isinstance(t, torch.Tensor) else t
                ),
                args,
            )
            self.calls[func.__name__.split(".")[0]].append(keep)
        return func(*args, **(kwargs or {}))


def _cases(dtype):
    """``(module, layout or None, input shape)`` that call every op: the norm in each mode, the linear with
    its sides in several layouts, the attention block, the canonical frame."""
    from equiperceiver.model.frame import CanonicalFrame

    torch.manual_seed(0)
    cases = [(EquivariantLayerNorm(IRREPS, vector_mode=mode), None, (3, IRREPS.dim)) for mode in NORM_MODES]
    cases += [
        (EquivariantLayerNorm(IRREPS, affine=False, component_major=True), None, (3, IRREPS.dim)),
        (EquivariantActivation(IRREPS, activation="silu", component_major=True), None, (4, IRREPS.dim)),
        (EquivariantAttentionBlock(IRREPS, num_heads=2, component_major=True), None, (2, 5, IRREPS.dim)),
        (CanonicalFrame(o3.Irreps("4x0e+5x1o+2x2e"), channels=6), None, (2, 7, 4 + 15 + 10)),
    ]
    for orders in (
        dict(output_order=head_major_permutation(IRREPS, 2)),
        dict(input_order=component_major_order(IRREPS)),
    ):
        lin = EquivariantLinear(IRREPS, IRREPS, mode="per_type")
        lin.add_layout("test", **orders)
        cases += [(lin, "test", (3, IRREPS.dim)), (lin, "e3nn", (3, IRREPS.dim))]
    return [(module.to(dtype), layout, shape) for module, layout, shape in cases]


def _stereo_views(dtype):
    """equiperceiver.stereo's refinement of three small random views, view 0 against two partners and the
    others against one (calls plane_sweep_zncc with two partners and with one, sgm_aggregate and sgm_winner
    in float32)."""
    from equiperceiver.stereo.refine import refine_views

    gen = torch.Generator().manual_seed(0)
    images = torch.rand(3, 3, 24, 32, generator=gen, dtype=dtype)
    K = torch.tensor([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]], dtype=torch.float64).expand(3, 3, 3)
    cam_from_world = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    cam_from_world[1, 0, 3] = -0.2
    cam_from_world[2, 1, 3] = -0.2
    refine_views(images, K, cam_from_world, torch.full((3, 24, 32), 2.0, dtype=dtype), [[1, 2], [0], [0]])


def _plane_sweep(dtype):
    """The model's plane-sweep costs without a gradient (calls plane_sweep_features in float32)."""
    from equiperceiver.model.matching import MatchingContext, PlaneSweepCost
    from equiperceiver.testing import random_views_and_queries

    gen = torch.Generator().manual_seed(0)
    posed, queries = random_views_and_queries(
        batch=1, views=2, height=24, width=32, query_stride=4, generator=gen
    )
    feats = torch.nn.functional.normalize(torch.randn(1, 2, 4, 6, 8, generator=gen), dim=2)
    context = MatchingContext(
        feats.to(dtype), posed.intrinsics.to(dtype), posed.cam_from_world.to(dtype), (24, 32)
    )
    with torch.no_grad():
        PlaneSweepCost(hypotheses=4, min_depth=0.5, max_depth=6.0)(
            context, queries.origins.to(dtype), queries.directions.to(dtype)
        )


@pytest.fixture(scope="module")
def samples(built):
    """``{op name: [arguments, ...]}`` recorded from forwards and backwards of the modules, in float64 and
    float32 (the linear's matrix products and row loops both: ``LOOP_MACS`` set each way)."""
    from equiperceiver.nn import linear as linear_module

    recorded = collections.defaultdict(list)
    loop_macs = linear_module.LOOP_MACS
    try:
        for dtype in (torch.float64, torch.float32):
            for macs in (0, 10**12):
                linear_module.LOOP_MACS = macs
                with _Record() as record:
                    for module, layout, shape in _cases(dtype):
                        x = torch.randn(*shape, dtype=dtype, requires_grad=True)
                        y = module(x) if layout is None else module(x, layout)
                        y.backward(torch.randn_like(y))
                    x = torch.randn(2, 3, IRREPS.dim, dtype=dtype, requires_grad=True)
                    rotation = o3.rand_matrix(2, dtype=dtype).requires_grad_()
                    rotate_irreps(x, IRREPS, rotation, transpose=True).sum().backward()
                    _stereo_views(dtype)  # the stereo ops (float32 only; float64 runs their reference)
                    _plane_sweep(dtype)  # the model's matching op (float32 only, as the stereo ops)
                for name, calls in record.calls.items():
                    recorded[name] += calls
    finally:
        linear_module.LOOP_MACS = loop_macs
    return recorded


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_opcheck(samples, name):
    """``torch.library.opcheck`` on each op: its schema (no mutation, no aliasing), the fake implementation
    against the real outputs (shapes, dtypes, strides), the autograd registration, and AOT dispatch with
    dynamic shapes (compiled forward and backward equal eager); every recorded case of the forward ops in
    float64, a few of each kind otherwise (the backward ops have no autograd: the last check is for
    forwards)."""
    cases = samples[name]
    assert cases, f"no module called equiperceiver::{name}"
    op = getattr(torch.ops.equiperceiver, name).default
    seen = set()
    for args in cases:
        key = (args[0].dtype, tuple(a.shape for a in args if isinstance(a, torch.Tensor) and a.dim()))
        if key in seen:  # the same case again (another call of one module, a backward of the same shapes)
            continue
        seen.add(key)
        checks = ("test_schema", "test_faketensor", "test_autograd_registration")
        if name.endswith("_backward"):  # called by autograd, with no graph of its own
            args = tree_map(lambda t: t.detach() if isinstance(t, torch.Tensor) else t, args)
        elif args[0].dtype == torch.float64:
            checks += ("test_aot_dispatch_dynamic",)
        torch.library.opcheck(op, args, test_utils=checks)


def _tiny_model():
    """The smoke preset's model, smaller (one self-attention block, 16 latents, few channels): every
    equivariant layer kind, and the canonical frame, at a fraction of the compile time."""
    from equiperceiver.model import RAY_DEPTH, build_model
    from equiperceiver.model.presets import load_model_config

    overrides = ["num_latents=16", "num_self_attention=1", "hidden_irreps=16x0e+4x1o+4x2e+2x4e+2x8e"]
    overrides += ["backbone.widths=[8,8,8,8]", "self_heads=2", "decoder.width=32"]
    torch.manual_seed(0)
    return build_model(load_model_config("epio_small", overrides), RAY_DEPTH).eval()


def _prediction(model, views, queries):
    with torch.no_grad():
        return model(views, queries).prediction


def _rounding_unit(model, views, queries, truth, trials=3):
    """The float64 prediction's largest change when the images and every parameter are perturbed by a relative
    ``EPS32`` with random signs, plus ``EPS32`` times its size: the error that rounding the inputs and the
    result to float32 alone makes (the prediction's conditioning at float32's precision)."""
    spread = torch.zeros_like(truth)
    for trial in range(trials):
        generator = torch.Generator().manual_seed(100 + trial)

        def nudge(t):
            signs = torch.randint(0, 2, t.shape, generator=generator, dtype=t.dtype) * 2 - 1
            return t * (1 + EPS32 * signs)

        perturbed = copy.deepcopy(model)
        with torch.no_grad():
            for p in perturbed.parameters():
                p.copy_(nudge(p))
        moved = dataclasses.replace(views, images=nudge(views.images))
        spread = torch.maximum(spread, (_prediction(perturbed, moved, queries) - truth).abs())
    return float(spread.max()) + EPS32 * float(truth.abs().max())


@pytest.mark.parametrize(
    "backend",
    [
        "aot_eager",  # dynamo and AOT autograd through the fake implementations, run eagerly: about 40 s here
        pytest.param(
            "inductor", marks=[pytest.mark.slow, pytest.mark.timeout(1200)]
        ),  # C++ per graph: minutes
    ],
)
def test_compiled_model_calls_the_fused_ops_and_matches_eager(built, monkeypatch, backend):
    """``torch.compile`` of the tiny model: the graphs it compiles call the fused ops, and its float32
    prediction equals the eager one within 4 rounding units (:func:`_rounding_unit`: both are float32
    evaluations of the same arithmetic, inductor's in another order in the element-wise parts). Negative
    control: the eager prediction with the images rounded to bfloat16 first (what an op computing in half
    precision would do to its input) differs by more."""
    from equiperceiver.testing import random_views_and_queries

    # e3nn 0.6's Irrep.__len__ raises, and dynamo guards the length of the tuples that forward code reads (the
    # attention layers' irreps.dim); the tuple's own length is the right answer
    monkeypatch.setattr(o3.Irrep, "__len__", tuple.__len__)
    torch._dynamo.reset()
    model = _tiny_model()
    views, queries = random_views_and_queries(
        height=32, width=32, query_stride=8, generator=torch.Generator().manual_seed(1)
    )
    eager = _prediction(model, views, queries)
    called = collections.Counter()

    def recording(gm, example_inputs):
        for node in gm.graph.nodes:
            if node.op == "call_function" and getattr(node.target, "namespace", None) == "equiperceiver":
                called[node.target.__name__.split(".")[0]] += 1
        return torch._dynamo.lookup_backend(backend)(gm, example_inputs)

    start = time.monotonic()
    compiled = _prediction(torch.compile(model, backend=recording), views, queries)
    took = time.monotonic() - start
    expected = {"layer_norm", "vector_neuron", "small_linear", "rotate_irreps", "canonical_frame"}
    assert expected <= set(called), f"compiled graphs call {dict(called)}, expected all of {expected}"

    model64 = copy.deepcopy(model).double()
    views64, queries64 = (
        views.to(torch.float64),
        RayQueries(queries.origins.double(), queries.directions.double()),
    )
    truth = _prediction(model64, views64, queries64)
    unit = _rounding_unit(model64, views64, queries64, truth)
    error = float((compiled - eager).abs().max())
    assert error <= 4 * unit, (
        f"compiled vs eager {error:.3g}: {error / unit:.2f} rounding units ({took:.0f} s)"
    )
    coarse = dataclasses.replace(views, images=views.images.bfloat16().float())
    assert float((_prediction(model, coarse, queries) - eager).abs().max()) > 4 * unit


@pytest.mark.parametrize(
    "name", sorted(n for n in SCHEMAS if not n.endswith("_backward") and n not in kernels.ops.INFERENCE_ONLY)
)
def test_eager_shortcut_equals_the_registered_autograd(samples, name):
    """Eager calls take the op's formula as an ``autograd.Function`` (``ops._caller``); it gives what the op
    with its registered autograd gives (what ``torch.compile`` traces), outputs and gradients bitwise."""
    op = getattr(torch.ops.equiperceiver, name).default
    for args in samples[name][:4]:
        results = []
        for call in (op, kernels.ops._EAGER[name].apply):
            fresh = tree_map(
                lambda t: (
                    t.detach().clone().requires_grad_(t.requires_grad) if isinstance(t, torch.Tensor) else t
                ),
                args,
            )
            output = call(*fresh)
            first = output[0] if isinstance(output, tuple) else output
            first.backward(torch.ones_like(first))
            inputs = [t for t in fresh if isinstance(t, torch.Tensor) and t.requires_grad]
            results.append([first.detach()] + [t.grad for t in inputs])
        for a, b in zip(*results):
            assert (a is None and b is None) or torch.equal(a, b)

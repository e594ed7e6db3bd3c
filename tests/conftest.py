import os

import pytest
import torch

from equiperceiver.nn import kernels


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request):
    """Run a test in float32 and float64; the default dtype is set too (e3nn builds its Wigner
    generators and random inputs in the default dtype)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(request.param)
    torch.manual_seed(0)
    yield request.param
    torch.set_default_dtype(previous)


@pytest.fixture
def float64():
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    torch.manual_seed(0)
    yield torch.float64
    torch.set_default_dtype(previous)


# Tolerances (relative) the issue fixes for layer-level equivariance.
TOL = {torch.float32: 1e-5, torch.float64: 1e-10}


@pytest.fixture
def tol(dtype):
    return TOL[dtype]


@pytest.fixture(scope="module")
def ops():
    """The built extension. Skipped where the kernels are switched off (``EQUIPERCEIVER_FUSED_KERNELS=0``: the
    suite then tests the PyTorch path alone) or no compiler exists, unless ``EQUIPERCEIVER_REQUIRE_KERNELS=1``
    (CI) says a compiler is expected: then a missing one fails."""
    if not kernels.enabled():
        pytest.skip(f"{kernels.ENV}=0: the PyTorch path is tested alone")
    missing = kernels.missing_tools()
    if missing is not None:
        if os.environ.get("EQUIPERCEIVER_REQUIRE_KERNELS") == "1":
            pytest.fail(f"EQUIPERCEIVER_REQUIRE_KERNELS=1 but the kernels can't be built: {missing}")
        pytest.skip(f"the fused kernels can't be built here: {missing}")
    module = kernels.load()
    assert module is not None, "a C++ compiler is present but the fused kernels did not build"
    return module

import pytest
import torch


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

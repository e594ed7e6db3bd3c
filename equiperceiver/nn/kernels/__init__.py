"""Fused CPU kernels (``equivariant.cpp``): the equivariant layer norm, the vector-neuron nonlinearity, the
per-type products of an equivariant linear, the Wigner-D rotation of irreps features and the canonical frame.

At the small presets' 128-row latents these layers are bound by the number of small PyTorch kernels they
launch (a linear about 15 forward and 25 backward, a norm 15 and 35), not by arithmetic; one C++ function
forward and one backward (loops over the rows, or a few ATen calls with no autograd graph) does the same work
1.5-4x faster. The extension is compiled with ``torch.utils.cpp_extension`` on first use (about a minute, once
per machine, source and torch version; cached under ``TORCH_EXTENSIONS_DIR``, by default
``~/.cache/torch_extensions``). Without a C++ compiler, or with ``EQUIPERCEIVER_FUSED_KERNELS=0``, the modules
run their PyTorch code, which stays the reference: the tests check the kernels against it.

Used for float32 and float64 CPU tensors outside ``torch.compile`` (the linears also outside autocast);
anything else (CUDA, bfloat16) takes the PyTorch path.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import platform
import warnings
from pathlib import Path

import torch

ENV = "EQUIPERCEIVER_FUSED_KERNELS"
_SOURCE = Path(__file__).with_name("equivariant.cpp")
_NAME = "equiperceiver_fused_kernels"
_FLAGS = ("-O3", "-march=native", "-fopenmp")
_state: dict = {}
log = logging.getLogger(__name__)


def enabled() -> bool:
    """Whether the kernels may be used (``EQUIPERCEIVER_FUSED_KERNELS`` is not ``0``)."""
    return os.environ.get(ENV, "1") != "0"


def _build_directory() -> Path:
    """A folder per source, torch version and flags: a cached build is imported directly (about 1 ms; torch's
    ``load`` re-checks the build with ninja on every call, about 2 s)."""
    root = Path(os.environ.get("TORCH_EXTENSIONS_DIR", Path.home() / ".cache" / "torch_extensions"))
    # -march=native: a build is this CPU's (a cache shared between machines keeps one per CPU model)
    key = f"{torch.__version__} {_FLAGS} {platform.machine()} {_cpu_model()}".encode()
    key = hashlib.sha256(_SOURCE.read_bytes() + key).hexdigest()[:16]
    return root / f"{_NAME}_{key}"


def _cpu_model() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    lines = [line for line in info.splitlines() if line.startswith(("model name", "flags"))]
    return " ".join(sorted(set(lines)))


def _import(path: Path):
    spec = importlib.util.spec_from_file_location(_NAME, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _build(directory: Path):
    from torch.utils.cpp_extension import load as load_extension

    log.warning(
        "equiperceiver: compiling the fused CPU kernels (once per machine and torch version, about a minute)"
    )
    directory.mkdir(parents=True, exist_ok=True)
    module = load_extension(
        name=_NAME,
        sources=[str(_SOURCE)],
        extra_cflags=list(_FLAGS),
        extra_ldflags=["-fopenmp"],
        build_directory=str(directory),
        verbose=False,
    )
    ready = directory / "ready"
    tmp = directory / f"ready.{os.getpid()}"
    tmp.write_text(module.__file__)
    tmp.replace(ready)  # other processes import the library only once it is complete
    return module


def load():
    """The compiled extension (building it on first use), or None where it can't be built (warns once)."""
    if "module" not in _state:
        _state["module"] = None
        try:
            directory = _build_directory()
            library = directory / f"{_NAME}.so"
            ready = (directory / "ready").is_file() and library.is_file()
            _state["module"] = _import(library) if ready else _build(directory)
        except Exception as error:  # no compiler, no headers: the PyTorch path serves
            warnings.warn(
                f"equiperceiver: fused CPU kernels unavailable ({type(error).__name__}: {error}); using the "
                f"PyTorch implementations (set {ENV}=0 to silence this)",
                stacklevel=2,
            )
    return _state["module"]


def usable(x: torch.Tensor):
    """The extension when ``x`` may run through it, else None."""
    if not enabled() or x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64):
        return None
    if torch.compiler.is_compiling():
        return None
    return load()

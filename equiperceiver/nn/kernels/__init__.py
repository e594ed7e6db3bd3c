"""Fused CPU kernels (``equivariant.cpp``) for the equivariant layer norm and the vector-neuron nonlinearity.

At 128-row latents these layers are bound by the number of small PyTorch kernels they launch (about 15
forward and 35 backward each), not by arithmetic; one C++ pass over the rows forward and one backward does
the same work several times faster. The extension is compiled with ``torch.utils.cpp_extension`` on first
use (about a minute, once per machine and torch version; cached under ``TORCH_EXTENSIONS_DIR``, by default
``~/.cache/torch_extensions``). Without a C++ compiler, or with ``EQUIPERCEIVER_FUSED_KERNELS=0``, the
modules run their PyTorch code, which stays the reference: the tests check the kernels against it.

Used for float32 and float64 CPU tensors outside ``torch.compile``; anything else (CUDA, bfloat16 inputs)
takes the PyTorch path.
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import torch

ENV = "EQUIPERCEIVER_FUSED_KERNELS"
_SOURCE = Path(__file__).with_name("equivariant.cpp")
_state: dict = {}
log = logging.getLogger(__name__)


def enabled() -> bool:
    """Whether the kernels may be used (``EQUIPERCEIVER_FUSED_KERNELS`` is not ``0``)."""
    return os.environ.get(ENV, "1") != "0"


def load():
    """The compiled extension (building it on first use), or None where it can't be built (warns once)."""
    if "module" not in _state:
        _state["module"] = None
        try:
            from torch.utils.cpp_extension import load as load_extension

            log.info("fused kernels: compiling %s on first use (about a minute, cached)", _SOURCE.name)
            _state["module"] = load_extension(
                name="equiperceiver_fused_kernels",
                sources=[str(_SOURCE)],
                extra_cflags=["-O3", "-fopenmp"],
                extra_ldflags=["-fopenmp"],
                verbose=False,
            )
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

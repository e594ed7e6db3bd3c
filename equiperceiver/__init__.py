"""equiperceiver: an SE(3)-equivariant Perceiver IO (EPIO) framework for multi-view 3D learning.

Features are plain tensors ``(..., irreps.dim)`` described by an :class:`e3nn.o3.Irreps`
(e3nn's layout: irreps concatenated, each as ``[mul, 2l+1]`` flattened).

Public entry point: ``equiperceiver.load(name_or_path)`` returns a depth predictor (see
:mod:`equiperceiver.predict`); it is imported on first use so that ``import equiperceiver`` stays cheap.
"""

__version__ = "0.1.0"
__all__ = ["load"]


def __getattr__(name: str):
    if name == "load":
        from equiperceiver.predict import load

        return load
    raise AttributeError(f"module 'equiperceiver' has no attribute {name!r}")

"""equiperceiver: an SE(3)-equivariant Perceiver IO (EPIO) framework for multi-view 3D learning.

Features are plain tensors ``(..., irreps.dim)`` described by an :class:`e3nn.o3.Irreps`
(e3nn's layout: irreps concatenated, each as ``[mul, 2l+1]`` flattened).
"""

__version__ = "0.1.0"

"""Base class for modules that split features into scalars and per-channel vectors."""

from __future__ import annotations

import torch
from e3nn import o3
from torch import nn

from equiperceiver.nn.irreps_layout import IrrepsLayout, check_irreps, gather_last


class LayoutModule(nn.Module):
    """Registers an :class:`IrrepsLayout`'s index tensors as (non-persistent) buffers.

    Per-channel sums and broadcasts are small matrix products (no gathers/scatters, whose
    backward passes are slow on CPU).
    """

    def __init__(self, irreps: o3.Irreps, *, component_major: bool = False):
        super().__init__()
        self.irreps_in = self.irreps_out = o3.Irreps(irreps)
        self.irreps_dim = (
            self.irreps_in.dim
        )  # (an int: forward reads no Irreps, which torch.compile can't guard)
        layout = IrrepsLayout(self.irreps_in, component_major=component_major)
        self.layout = layout
        for name in ("scalar_index", "vector_index", "channel_of_entry", "group_of_channel", "merge_index"):
            self.register_buffer(name, getattr(layout, name), persistent=False)
        self.register_buffer("channel_sum", layout.channel_sum, persistent=False)  # (n_vec, n_c)
        self.register_buffer(
            "channel_expand", layout.channel_sum.T.contiguous(), persistent=False
        )  # (n_c, n_vec)
        self.register_buffer("group_sum", layout.group_sum, persistent=False)  # (n_c, n_groups)
        self.register_buffer("group_count", layout.group_sum.sum(0).clamp(min=1.0), persistent=False)

    def check_input(self, x: torch.Tensor) -> None:
        if x.dim() == 0 or x.shape[-1] != self.irreps_dim:
            check_irreps(x, self.irreps_in, type(self).__name__ + " input")

    def kernel_layout(self) -> tuple[torch.Tensor, ...]:
        """The index tensors that the fused ops take for this layout (see ``nn/kernels/common.h``)."""
        return (
            self.scalar_index,
            self.vector_index,
            self.channel_of_entry,
            self.group_of_channel,
            self.group_count,
        )

    def split(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., dim) -> (..., n_scalar), (..., n_vec)``."""
        self.check_input(x)
        if self.layout.split_is_identity and not self.layout.num_scalar:
            return x[..., :0], x
        if self.layout.split_is_identity:
            # torch.split: its backward is one concatenation (slicing would zero-fill per part)
            scalars, vectors = x.split([self.layout.num_scalar, x.shape[-1] - self.layout.num_scalar], dim=-1)
            return scalars, vectors
        return gather_last(x, self.scalar_index), gather_last(x, self.vector_index)

    def split_rows(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., dim) -> (rows, n_scalar), (rows, n_vec)``: :meth:`split` of the 2-D rows (whose products
        can take a bias, e.g. ``addmm``); :meth:`merge` and ``view(*lead, dim)`` undo it."""
        self.check_input(x)
        return self.split(x.reshape(-1, x.shape[-1]))

    def merge(self, scalars: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        if self.layout.split_is_identity and not self.layout.num_scalar:
            return vectors
        out = torch.cat([scalars, vectors], dim=-1)
        return out if self.layout.split_is_identity else gather_last(out, self.merge_index)

    def channel_dot(self, a: torch.Tensor, b: torch.Tensor, plus: torch.Tensor | None = None) -> torch.Tensor:
        """Per-channel inner product of two vector parts: ``(..., n_vec) x2 -> (..., n_channels)``; with
        ``plus (n_channels,)`` (2-D rows only) that added in the same product (``addmm``)."""
        if plus is None:
            return (a * b) @ self.channel_sum.to(a.dtype)
        return torch.addmm(plus.to(a.dtype), a * b, self.channel_sum.to(a.dtype))

    def per_entry(self, per_channel: torch.Tensor) -> torch.Tensor:
        """Broadcast ``(..., n_channels) -> (..., n_vec)`` (repeat each channel's value over its 2l+1
        entries)."""
        return per_channel @ self.channel_expand.to(per_channel.dtype)

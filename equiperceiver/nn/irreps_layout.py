"""Index bookkeeping for irrep-typed features: scalar/vector split, channels, per-type groups, heads.

e3nn layout: ``irreps = m1 x ir1 + m2 x ir2 + ...``; block ``i`` occupies ``m_i * (2 l_i + 1)``
consecutive entries, channel-major (entry ``c * (2l+1) + m``). A *channel* is one ``(2l+1)``-vector.
The component-major layout keeps the blocks where they are and stores each one ``(2l+1, mul)`` (entry
``m * mul + c``), so a block of ``rows`` features is already a ``(rows (2l+1), mul)`` matrix for its linear.
"""

from __future__ import annotations

import torch
from e3nn import o3


def check_irreps(x: torch.Tensor, irreps: o3.Irreps, name: str = "input") -> None:
    """Raise ``ValueError`` unless ``x`` is ``(..., irreps.dim)``."""
    if x.dim() == 0 or x.shape[-1] != irreps.dim:
        raise ValueError(
            f"{name}: expected last dimension {irreps.dim} for irreps {irreps}, got shape {tuple(x.shape)}"
        )


def head_major_permutation(irreps: o3.Irreps, num_heads: int) -> torch.Tensor:
    """Index ``p`` with ``x[..., p].view(..., num_heads, d_head)`` = per-head features.

    Head ``h`` takes channels ``[h m/H, (h+1) m/H)`` of every block, so
    ``d_head = sum_i (m_i / H)(2 l_i + 1)`` and a per-head dot product is the invariant inner
    product summed over all types of that head.
    """
    irreps = o3.Irreps(irreps)
    index: list[list[int]] = [[] for _ in range(num_heads)]
    offset = 0
    for mul, ir in irreps:
        if mul % num_heads:
            raise ValueError(
                f"irreps {irreps}: multiplicity {mul} of {ir} is not divisible by {num_heads} heads"
            )
        per_head, d = mul // num_heads, ir.dim
        for h in range(num_heads):
            start = offset + h * per_head * d
            index[h].extend(range(start, start + per_head * d))
        offset += mul * d
    return torch.tensor([i for head in index for i in head], dtype=torch.long)


def component_major_order(irreps: o3.Irreps) -> torch.Tensor:
    """``p`` with ``x[..., p]`` = ``x`` (e3nn's layout) in the component-major layout."""
    index, offset = [], 0
    for mul, ir in o3.Irreps(irreps):
        index.append((offset + torch.arange(mul * ir.dim).view(mul, ir.dim).T).flatten())
        offset += mul * ir.dim
    return torch.cat(index) if index else torch.zeros(0, dtype=torch.long)


class ComponentMajor:
    """Features between e3nn's layout and the component-major one (:func:`component_major_order`): one
    transposing copy per block with ``mul, 2l+1 > 1`` and one cat. ``(..., irreps.dim)`` both ways."""

    def __init__(self, irreps: o3.Irreps):
        self.blocks = [(mul, ir.dim) for mul, ir in o3.Irreps(irreps)]

    def to_component_major(self, x: torch.Tensor) -> torch.Tensor:
        return self._transpose_blocks(x, to_component_major=True)

    def to_e3nn(self, x: torch.Tensor) -> torch.Tensor:
        return self._transpose_blocks(x, to_component_major=False)

    def _transpose_blocks(self, x: torch.Tensor, *, to_component_major: bool) -> torch.Tensor:
        lead = x.shape[:-1]
        pieces = x.split([mul * d for mul, d in self.blocks], dim=-1)
        out = []
        for (mul, d), piece in zip(self.blocks, pieces):
            if mul == 1 or d == 1:
                out.append(piece)
                continue
            rows, cols = (mul, d) if to_component_major else (d, mul)
            out.append(piece.reshape(*lead, rows, cols).transpose(-1, -2).reshape(*lead, mul * d))
        return torch.cat(out, dim=-1)


class IrrepsLayout:
    """Precomputed indices for one ``Irreps``, in e3nn's layout or (``component_major``) the
    component-major one.

    Attributes (all ``LongTensor``):
        scalar_index: positions of all ``l = 0`` entries, ``(n_scalar,)``.
        vector_index: positions of all ``l > 0`` entries, ``(n_vec,)``.
        channel_of_entry: for each ``vector_index`` entry, its channel id in ``[0, n_channels)``.
        group_of_channel: for each channel, its type group (one group per distinct ``l>0`` irrep).
        channel_sum: dense ``(n_vec, n_channels)`` 0/1 matrix; ``(x_vec * y_vec) @ channel_sum`` is the
            per-channel inner product.
        split_is_identity: True when the layout is already ``[scalars | vectors]``.
    """

    def __init__(self, irreps: o3.Irreps, *, component_major: bool = False):
        self.irreps = o3.Irreps(irreps)
        scalar, vector, channel_of_entry, group_of_channel = [], [], [], []
        groups: dict[o3.Irrep, int] = {}
        offset, channel = 0, 0
        for mul, ir in self.irreps:
            d = ir.dim
            if ir.l == 0:
                scalar.extend(range(offset, offset + mul))
            else:
                g = groups.setdefault(ir, len(groups))
                vector.extend(range(offset, offset + mul * d))
                if component_major:
                    channel_of_entry.extend([channel + c for _ in range(d) for c in range(mul)])
                else:
                    channel_of_entry.extend([channel + c for c in range(mul) for _ in range(d)])
                group_of_channel.extend([g] * mul)
                channel += mul
            offset += mul * d
        self.groups = list(groups)
        self.scalar_index = torch.tensor(scalar, dtype=torch.long)
        self.vector_index = torch.tensor(vector, dtype=torch.long)
        self.channel_of_entry = torch.tensor(channel_of_entry, dtype=torch.long)
        self.group_of_channel = torch.tensor(group_of_channel, dtype=torch.long)
        self.num_scalar = len(scalar)
        self.num_channels = channel
        self.num_groups = len(groups)
        self.channel_sum = torch.zeros(len(vector), channel)
        if vector:
            self.channel_sum[torch.arange(len(vector)), self.channel_of_entry] = 1.0
        self.group_sum = torch.zeros(channel, len(groups))
        if channel:
            self.group_sum[torch.arange(channel), self.group_of_channel] = 1.0
        split = torch.cat([self.scalar_index, self.vector_index])
        self.split_is_identity = bool(torch.equal(split, torch.arange(self.irreps.dim)))
        self.merge_index = torch.argsort(split)  # [scalars | vectors][..., merge_index] = original layout

    @property
    def irreps_scalar(self) -> o3.Irreps:
        return o3.Irreps([(mul, ir) for mul, ir in self.irreps if ir.l == 0]).simplify()

    @property
    def irreps_vector(self) -> o3.Irreps:
        return o3.Irreps([(mul, ir) for mul, ir in self.irreps if ir.l > 0])


class ColumnPermutation:
    """``x[..., perm]`` for a permutation ``perm`` made of contiguous runs, as one split and one cat.

    On CPU ``index_select`` along the last dimension of a 3-D tensor is ~20x slower than a copy,
    and its backward scatters; split/cat moves the same bytes and backpropagates by the reverse
    split/cat. Layouts such as head-major orders consist of few runs (a few per head and type).
    """

    def __init__(self, perm: torch.Tensor):
        perm = [int(i) for i in perm]
        if sorted(perm) != list(range(len(perm))):
            raise ValueError("ColumnPermutation: expected a permutation")
        runs = []  # (source start, length) in target order
        for k, s in enumerate(perm):
            if k and s == perm[k - 1] + 1:
                runs[-1][1] += 1
            else:
                runs.append([s, 1])
        by_source = sorted(range(len(runs)), key=lambda i: runs[i][0])
        self.sizes = [runs[i][1] for i in by_source]  # split sizes in source order
        rank = {run: pos for pos, run in enumerate(by_source)}
        self.order = [rank[i] for i in range(len(runs))]  # target run i = source piece order[i]
        self.is_identity = len(runs) <= 1 and (not perm or perm[0] == 0)
        self.blocks = _interleaved_blocks(runs)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.is_identity:
            return x
        if self.blocks is not None:  # T source blocks of A rows each, rows interleaved: views and one cat
            rows, sizes, order = self.blocks
            pieces = x.split(sizes, dim=-1)
            lead = x.shape[:-1]
            out = torch.cat([pieces[i].reshape(*lead, rows, sizes[i] // rows) for i in order], dim=-1)
            return out.view(*lead, x.shape[-1])
        pieces = x.split(self.sizes, dim=-1)
        return torch.cat([pieces[i] for i in self.order], dim=-1)


def _interleaved_blocks(runs: list[list[int]]) -> tuple[int, list[int], list[int]] | None:
    """``(rows A, block sizes in source order, target order of the blocks)`` when the target is ``A`` rows,
    each one run from every block in turn (``T`` contiguous source blocks of ``A`` equal rows, e.g. the
    types of a fused Q/K/V in head-major order), else None."""
    for t in range(1, len(runs) // 2 + 1):
        if len(runs) % t:
            continue
        a = len(runs) // t
        first = runs[:t]
        if all(
            runs[r * t + i] == [first[i][0] + r * first[i][1], first[i][1]]
            for r in range(a)
            for i in range(t)
        ):
            blocks = sorted(range(t), key=lambda i: first[i][0])
            starts = [first[i][0] for i in blocks]
            sizes = [a * first[i][1] for i in blocks]
            if starts[0] != 0 or any(s + n != e for s, n, e in zip(starts, sizes, starts[1:])):
                return None
            rank = {b: pos for pos, b in enumerate(blocks)}
            return a, sizes, [rank[i] for i in range(t)]
    return None


def gather_last(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x.index_select(-1, index)`` through a 2-D view (several times faster on CPU for 3-D inputs)."""
    return x.reshape(-1, x.shape[-1]).index_select(1, index).view(*x.shape[:-1], index.numel())

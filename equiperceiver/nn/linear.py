"""Equivariant linear layer: one weight matrix per irrep type, bias on scalars only (e3nn ``o3.Linear``).

The parameters live in an ``o3.Linear`` (``linear.weight``, ``linear.bias``: checkpoints are e3nn's).
Two exact ways to compute it, picked per call by a cost model from the number of rows:

- dense: ONE matrix product with the block-diagonal matrix ``blockdiag_l(alpha_l W_l ⊗ I_{2l+1})``,
  assembled from the weight vector by one gather and one scatter per call (few kernels, but every
  zero of ``⊗ I`` is multiplied);
- per type: one ``(rows (2l+1), mul_in) @ (mul_in, mul_out)`` product per weight path, with the
  ``2l+1`` components moved into the rows (one copy in, one out), and the output assembled by one
  concatenation, directly in a grouped (head-major) layout where one is registered. The same
  contraction as e3nn's generated code in about half the kernels; on CPU in float32 and float64 (no autocast)
  one fused op forward and one backward (``torch.ops.equiperceiver.linear``, or ``small_linear``: loops over
  the rows, for small layers; :mod:`equiperceiver.nn.kernels`), this module's code the reference.

The cost model is the CPU's (its constants were measured there); on other devices (CUDA) ``"auto"`` is always
dense, one matrix product.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import nn

from equiperceiver.nn import kernels
from equiperceiver.nn.irreps_layout import ColumnPermutation, check_irreps, component_major_order

MODES = ("auto", "dense", "per_type")

# Cost model (fwd + bwd on a 2-core CPU, milliseconds; measured with benchmarks/bench_linear.py):
# per-type: PER_PATH_MS per weight path (less COPY_MS for each side already in the component-major layout,
# which needs no transposing copy) + RUN_MS per contiguous run of a permuted layout + MAC_MS per multiply-add;
# dense: DENSE_FIXED_MS + ASSEMBLE_MS per entry of the dense matrix + MAC_MS per multiply-add. PER_PATH_MS is
# that of the fused kernel (equiperceiver/nn/kernels); the PyTorch fallback takes about 0.2.
PER_PATH_MS = 0.14
COPY_MS = 0.035
RUN_MS = 0.01
DENSE_FIXED_MS = 0.1
ASSEMBLE_MS = 2.5e-6
MAC_MS = 3e-8
# per-type products of at most this many multiply-adds (rows x the weights' 2l+1 copies) run as row loops
LOOP_MACS = 2_000_000


_TEMPLATES: dict[tuple, tuple[o3.Linear, dict[str, nn.Module]]] = {}


def e3nn_linear(irreps_in: o3.Irreps, irreps_out: o3.Irreps, biases: list[bool]) -> o3.Linear:
    """``o3.Linear(irreps_in, irreps_out, biases=biases)`` with fresh parameters, drawn as its constructor
    draws them (the same random stream).

    e3nn generates and optimises the contraction code of every layer anew (about 50 ms each); layers of one
    shape share it here (the generated module is stateless: it takes the weights as inputs).
    """
    key = (
        str(irreps_in),
        str(irreps_out),
        tuple(biases),
        torch.get_default_dtype(),
        torch.get_default_device(),
    )
    if key not in _TEMPLATES:
        with torch.random.fork_rng(devices=[]):
            template = o3.Linear(irreps_in, irreps_out, biases=biases)
        generated = {name: getattr(template, name) for name in template.__codegen__}
        for name in generated:
            del template._modules[name]
        del template.__codegen__
        _TEMPLATES[key] = (template, generated)
    template, generated = _TEMPLATES[key]
    layer = copy.deepcopy(template)
    layer._codegen_register(dict(generated))
    if isinstance(layer.weight, nn.Parameter):
        with torch.no_grad():
            layer.weight.normal_()  # what the constructor's torch.randn(weight_numel) draws
    return layer


class EquivariantLinear(nn.Module):
    """``(H_0 W_0 + b, H_1 W_1, ..., H_L W_L)``; ``(..., irreps_in.dim) -> (..., irreps_out.dim)``.

    Types present on only one side get no path (their output is 0 / their input is ignored), which
    is how the decoder's ``Q, K`` without type 0 are made (``W_0 = 0``). Equals e3nn's ``o3.Linear``
    (same parameters, path normalisation ``1/sqrt(mul_in)``) to float rounding.

    ``mode``: ``"auto"`` (cost model per call), ``"dense"`` or ``"per_type"`` (one product per weight path).
    :meth:`add_layout` registers permuted input/output orders (e.g. attention heads) that the dense
    product absorbs for free; ``forward(x, layout=name)`` uses one.
    """

    def __init__(self, irreps_in: o3.Irreps, irreps_out: o3.Irreps, *, bias: bool = True, mode: str = "auto"):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"EquivariantLinear mode: expected one of {MODES}, got {mode!r}")
        self.mode = mode
        self.irreps_in = o3.Irreps(irreps_in)
        self.irreps_out = o3.Irreps(irreps_out)
        self.dim_in, self.dim_out = self.irreps_in.dim, self.irreps_out.dim  # (forward reads no Irreps)
        # a bias only where a path feeds the block (e3nn 0.6 fails to build a bias-only 0e output)
        has_scalar_in = any(ir == o3.Irrep("0e") for _, ir in self.irreps_in)
        biases = [bias and has_scalar_in and ir == o3.Irrep("0e") for _, ir in self.irreps_out]
        self.linear = e3nn_linear(self.irreps_in, self.irreps_out, biases)
        self._build_dense_map()
        self.reorder: dict[str, tuple[ColumnPermutation | None, ColumnPermutation | None]] = {}
        self.block_orders: dict[str, tuple[BlockOrder | None, BlockOrder | None]] = {}
        self._cost: dict[str, tuple[int, int]] = {}  # per layout: the cost model's runs and component sides
        # per layout: the fused ops' plans (matrix products, row loops), None where they don't apply
        self._kernel_plans: dict[str, tuple[tuple, tuple] | None] = {}
        self.add_layout("e3nn")

    def _build_dense_map(self) -> None:
        """Per dense entry of ``W (in, out)`` with a path: its row, column and weight-vector index."""
        slices_in, slices_out = self.irreps_in.slices(), self.irreps_out.slices()
        rows, cols, src, scale = [], [], [], []
        bias_cols, bias_scale = [], []
        self.paths: list[tuple[int, int, int, int, int]] = []  # (i_in, i_out, mul_in, mul_out, 2l+1)
        self.bias_blocks: list[int] = []  # the output block of each bias part, in e3nn's bias order
        offset, n_paths, block_macs = 0, 0, 0
        for ins in self.linear.instructions:
            out_block = self.irreps_out[ins.i_out]
            if ins.i_in == -1:
                bias_cols.append(torch.arange(slices_out[ins.i_out].start, slices_out[ins.i_out].stop))
                bias_scale.append(torch.full((out_block.dim,), float(ins.path_weight)))
                self.bias_blocks.append(ins.i_out)
                continue
            mul_in, mul_out = ins.path_shape
            d = out_block.ir.dim
            if mul_in * mul_out == 0:
                continue
            n_paths += 1
            block_macs += mul_in * mul_out * d
            self.paths.append((ins.i_in, ins.i_out, mul_in, mul_out, d))
            w = torch.arange(offset, offset + mul_in * mul_out).view(mul_in, 1, mul_out)  # (u, ., w)
            m = torch.arange(d)
            # entry (u, m) -> (w, m): row start_in + u d + m, column start_out + w d + m
            r = slices_in[ins.i_in].start + torch.arange(mul_in).view(mul_in, 1, 1) * d + m.view(1, d, 1)
            c = slices_out[ins.i_out].start + torch.arange(mul_out).view(1, 1, mul_out) * d + m.view(1, d, 1)
            shape = (mul_in, d, mul_out)
            rows.append(r.expand(shape).flatten())
            cols.append(c.expand(shape).flatten())
            src.append(w.expand(shape).flatten())
            scale.append(torch.full((mul_in * mul_out,), float(ins.path_weight)))
            offset += mul_in * mul_out
        empty = torch.zeros(0, dtype=torch.long)
        # rows/cols stay on the CPU (only add_layout reads them); the positions it derives are buffers
        self.dense_rows = torch.cat(rows) if rows else empty
        self.dense_cols = torch.cat(cols) if cols else empty
        self.register_buffer("dense_src", torch.cat(src) if src else empty, persistent=False)
        self.register_buffer("weight_scale", torch.cat(scale) if scale else torch.zeros(0), persistent=False)
        self.bias_cols = torch.cat(bias_cols) if bias_cols else empty
        self.register_buffer(
            "bias_scale", torch.cat(bias_scale) if bias_scale else torch.zeros(0), persistent=False
        )
        self.n_paths, self.block_macs = n_paths, block_macs
        self.path_sizes = [mul_in * mul_out for _, _, mul_in, mul_out, _ in self.paths]
        self.bias_sizes = [self.irreps_out[i].dim for i in self.bias_blocks]

    def add_layout(
        self, name: str, *, input_order: torch.Tensor | None = None, output_order: torch.Tensor | None = None
    ) -> None:
        """Register a layout: the input is ``x_e3nn[..., input_order]``, the output
        ``y_e3nn[..., output_order]``.

        Both orders must be permutations (``None`` = e3nn's order).
        """
        for order, irreps, side in (
            (input_order, self.irreps_in, "input"),
            (output_order, self.irreps_out, "output"),
        ):
            if order is not None and not torch.equal(torch.sort(order).values, torch.arange(irreps.dim)):
                raise ValueError(
                    f"layout {name!r}: {side}_order must be a permutation of range({irreps.dim})"
                )
        n_in, n_out = self.irreps_in.dim, self.irreps_out.dim
        inv_in = torch.argsort(input_order) if input_order is not None else torch.arange(n_in)
        inv_out = torch.argsort(output_order) if output_order is not None else torch.arange(n_out)
        self.register_buffer(
            f"pos_{name}", inv_in[self.dense_rows] * n_out + inv_out[self.dense_cols], persistent=False
        )
        self.register_buffer(f"bias_pos_{name}", inv_out[self.bias_cols], persistent=False)
        # the per-type path reorders columns explicitly (split + cat of contiguous runs)
        self.reorder[name] = (
            ColumnPermutation(inv_in) if input_order is not None else None,
            ColumnPermutation(output_order) if output_order is not None else None,
        )
        # grouped orders (head-major) are read and written by the per-type products directly
        self.block_orders[name] = (
            block_order(input_order, self.irreps_in),
            block_order(output_order, self.irreps_out),
        )
        runs = sum(
            len(p.sizes)
            for p, grouped in zip(self.reorder[name], self.block_orders[name])
            if grouped is None and p is not None and not p.is_identity
        )
        component_sides = sum(side is not None and side.component_major for side in self.block_orders[name])
        self._cost[name] = (runs, component_sides)
        # the sides that the per-type products read and write (e3nn's where the layout has no block order)
        side_in = self.block_orders[name][0] or self.block_orders["e3nn"][0]
        side_out = self.block_orders[name][1] or self.block_orders["e3nn"][1]
        fusable = bool(side_in.blocks and side_out.blocks)
        self._kernel_plans[name] = (
            (self.kernel_plan(side_in, side_out), self.loop_plan(side_in, side_out)) if fusable else None
        )

    def add_component_major_layout(self, name: str = "component") -> None:
        """Register ``name``: input and output both in the component-major layout."""
        self.add_layout(
            name,
            input_order=component_major_order(self.irreps_in),
            output_order=component_major_order(self.irreps_out),
        )

    def use_dense(self, rows: int, layout: str = "e3nn", device: torch.device | None = None) -> bool:
        """Whether ``rows`` input rows in ``layout`` run as one dense product: ``mode``, else the CPU's cost
        model (on another ``device``: dense)."""
        if self.mode != "auto":
            return self.mode == "dense"
        if device is not None and device.type != "cpu":
            return True
        entries = self.dim_in * self.dim_out
        dense = DENSE_FIXED_MS + ASSEMBLE_MS * entries + MAC_MS * rows * entries
        runs, component_sides = self._cost[layout]
        per_path = PER_PATH_MS - COPY_MS * component_sides
        per_type = per_path * self.n_paths + RUN_MS * runs + MAC_MS * rows * self.block_macs
        return dense < per_type

    def dense_weight(self, layout: str = "e3nn") -> tuple[torch.Tensor, torch.Tensor | None]:
        """``W (in, out)`` and the bias ``(out,)`` (None without one) in ``layout``'s orders."""
        weight = self.linear.weight
        values = (weight * self.weight_scale.to(weight.dtype))[self.dense_src]
        n_in, n_out = self.dim_in, self.dim_out
        w = (
            weight.new_zeros(n_in * n_out)
            .index_copy(0, getattr(self, f"pos_{layout}"), values)
            .view(n_in, n_out)
        )
        if not self.linear.bias_numel:
            return w, None
        bias = self.linear.bias * self.bias_scale.to(weight.dtype)
        return w, weight.new_zeros(n_out).index_copy(0, getattr(self, f"bias_pos_{layout}"), bias)

    def forward(self, x: torch.Tensor, layout: str = "e3nn") -> torch.Tensor:
        if x.dim() == 0 or x.shape[-1] != self.dim_in:
            check_irreps(x, self.irreps_in, "EquivariantLinear input")
        if layout not in self.reorder:
            raise ValueError(
                f"EquivariantLinear: unknown layout {layout!r}; registered: {sorted(self.reorder)}"
            )
        if self.use_dense(x.numel() // max(x.shape[-1], 1), layout, x.device):
            w, b = self.dense_weight(layout)
            return F.linear(x, w.t(), b)  # autocast runs this in its dtype
        return self._per_type(x, layout)

    def _per_type(self, x: torch.Tensor, layout: str) -> torch.Tensor:
        """One ``(rows (2l+1), mul_in) @ (mul_in, mul_out)`` product per weight path (autocast runs them in
        its dtype); ``x (..., irreps_in.dim)`` and the result in ``layout``'s orders."""
        lead, n_in, n_out = x.shape[:-1], self.dim_in, self.dim_out
        rows = math.prod(lead)
        x = x.reshape(rows, n_in)
        to_e3nn, from_e3nn = self.reorder[layout]
        side_in, side_out = self.block_orders[layout]
        if side_in is None:
            x, side_in = to_e3nn(x), self.block_orders["e3nn"][0]
        out = self._fused(x, layout)
        if out is None:
            out = self._products(x, side_in, side_out)
        if side_out is None and from_e3nn is not None:
            out = from_e3nn(out)
        return out.view(*lead, n_out)

    def _fused(self, x: torch.Tensor, layout: str) -> torch.Tensor | None:
        """The per-type products of ``x (rows, dim_in)`` as one fused op forward and one backward (CPU,
        float32/64, no autocast), or None."""
        plans = self._kernel_plans[layout]
        weight = self.linear.weight
        bias = self.linear.bias if self.linear.bias_numel else None
        if plans is None or not kernels.fused(x, weight, bias, allow_autocast=False):
            return None
        scales = (self.weight_scale, self.bias_scale)
        if x.shape[0] * self.block_macs <= LOOP_MACS:
            return kernels.ops.small_linear(x, weight, bias, *scales, plans[1])
        return kernels.ops.linear(x, weight, bias, *scales, plans[0])

    def loop_plan(self, side_in: "BlockOrder", side_out: "BlockOrder") -> tuple:
        """The row-loop op's description of the products between two sides: ``(bias_pos, in_pos, out_pos,
        meta, n_out, max_out)``, per path the positions of its ``(2l+1, mul)`` inputs and outputs in a row
        (CPU index tensors; see ``kernels/small_linear.cpp``)."""
        pos_in = block_positions(side_in, self.irreps_in)
        pos_out = block_positions(side_out, self.irreps_out)
        index_in, index_out, meta, w_offset = [], [], [], 0
        for i_in, i_out, mul_in, mul_out, d in self.paths:
            a, b = pos_in[i_in], pos_out[i_out]
            consecutive = bool(
                torch.equal(a - a[:, :1], torch.arange(mul_in).expand_as(a))
                and torch.equal(b - b[:, :1], torch.arange(mul_out).expand_as(b))
            )
            offsets = [sum(map(len, index_in)), sum(map(len, index_out)), w_offset]
            meta += [mul_in, mul_out, d, *offsets, int(consecutive), 0]
            index_in.append(a.flatten())
            index_out.append(b.flatten())
            w_offset += mul_in * mul_out
        empty = torch.zeros(0, dtype=torch.long)
        bias_pos = [pos_out[i].flatten() for i in self.bias_blocks]
        return (
            torch.cat(bias_pos) if bias_pos else empty,
            torch.cat(index_in) if index_in else empty,
            torch.cat(index_out) if index_out else empty,
            torch.tensor(meta, dtype=torch.long),
            self.dim_out,
            max((p[3] for p in self.paths), default=1),
        )

    def kernel_plan(self, side_in: "BlockOrder", side_out: "BlockOrder") -> tuple:
        """The matrix-product op's description of the products between two sides: ``(side_in, side_out, paths,
        bias_blocks, saved)``, int lists (see ``kernels/linear.cpp``)."""
        sides, position = [], []
        for side, irreps in ((side_in, self.irreps_in), (side_out, self.irreps_out)):
            desc, offset, where = [side.groups, int(side.component_major)], 0, {}
            for k, i in enumerate(side.blocks):
                size = irreps[i].dim // side.groups
                desc += [offset, size, irreps[i].mul, irreps[i].ir.dim]
                offset, where[i] = offset + size, k
            sides.append(desc)
            position.append(where)
        paths, offset = [], 0
        for i_in, i_out, mul_in, mul_out, _ in self.paths:
            paths += [position[0][i_in], position[1][i_out], mul_in, mul_out, offset]
            offset += mul_in * mul_out
        bias_blocks, offset = [], 0
        for i, size in zip(self.bias_blocks, self.bias_sizes):
            bias_blocks += [position[1][i], offset]
            offset += size
        # the input blocks whose (rows (2l+1), mul) rows are a copy (kept for the backward), not a view of x
        used = {i_in for i_in, *_ in self.paths}
        saved = [int(i in used and not _rows_are_view(sides[0], k)) for k, i in enumerate(side_in.blocks)]
        return sides[0], sides[1], paths, bias_blocks, saved

    def _products(
        self, x: torch.Tensor, side_in: "BlockOrder", side_out: "BlockOrder | None"
    ) -> torch.Tensor:
        """The reference per-type products: ``x (rows, dim_in)`` -> ``(rows, dim_out)`` (the fused kernel's
        PyTorch counterpart)."""
        rows, n_in, n_out = x.shape[0], self.dim_in, self.dim_out
        groups = side_in.groups
        pieces = x.view(rows, groups, n_in // groups).split(
            [self.irreps_in[i].dim // groups for i in side_in.blocks], dim=-1
        )
        block_in = dict(zip(side_in.blocks, pieces))  # (rows, groups, mul / groups * (2l+1)) per input block
        weight = self.linear.weight
        weights = (weight * self.weight_scale.to(weight.dtype)).split(self.path_sizes)
        bias_of = {}
        if self.linear.bias_numel:
            bias = self.linear.bias * self.bias_scale.to(weight.dtype)
            bias_of = dict(zip(self.bias_blocks, bias.split(self.bias_sizes)))
        outs: dict[int, torch.Tensor] = {}  # output block -> (rows (2l+1), mul_out), components in the rows
        for (i_in, i_out, mul_in, mul_out, d), w in zip(self.paths, weights):
            if side_in.component_major:  # (rows, 1, (2l+1) mul): already component-major
                rows_in = block_in[i_in].reshape(rows * d, mul_in)
            else:
                rows_in = block_in[i_in].view(rows, groups, mul_in // groups, d).permute(0, 3, 1, 2)
                rows_in = rows_in.reshape(rows * d, mul_in)
            w = w.view(mul_in, mul_out)
            if i_out in outs:
                outs[i_out] = outs[i_out] + rows_in @ w
            elif i_out in bias_of:  # a scalar block: the bias in the same kernel
                outs[i_out] = torch.addmm(bias_of.pop(i_out), rows_in, w)
            else:
                outs[i_out] = rows_in @ w
        dtype = next(iter(outs.values())).dtype if outs else x.dtype
        for i_out, b in bias_of.items():  # a bias without a path
            outs[i_out] = b.to(dtype).expand(rows, b.numel())
        side = side_out if side_out is not None else self.block_orders["e3nn"][1]
        groups, chunks = side.groups, []
        for i in side.blocks:
            mul, d = self.irreps_out[i].mul, self.irreps_out[i].ir.dim
            y = outs.get(i)
            if y is None:
                chunks.append(x.new_zeros(rows, groups, mul // groups * d, dtype=dtype))
            elif side.component_major:
                chunks.append(y.view(rows, 1, d * mul))
            else:
                y = y.view(rows, d, groups, mul // groups).permute(0, 2, 3, 1)
                chunks.append(y.reshape(rows, groups, mul // groups * d))
        if len(chunks) == 1:  # one block: no concatenation (a copy)
            return chunks[0].reshape(rows, n_out)
        return torch.cat(chunks, dim=-1).view(rows, n_out) if chunks else x.new_zeros(rows, 0, dtype=dtype)


def _rows_are_view(side: list[int], k: int) -> bool:
    """Whether block ``k`` of a side (:meth:`EquivariantLinear.kernel_plan`) as ``(rows (2l+1), mul)`` rows is
    a view of the input (as ``kernels/linear.cpp`` takes it, on a meta tensor of two rows), not a copy."""
    groups, component_major = side[0], side[1]
    offset, size, mul, d = side[2 + 4 * k : 6 + 4 * k]
    n = sum(side[3::4]) * groups
    x = torch.empty(2, n, device="meta")
    if component_major:
        rows = x.narrow(1, offset, size).view(2, d, mul)
    else:
        rows = x.view(2, groups, n // groups).narrow(2, offset, size).view(2, groups, mul // groups, d)
        rows = rows.permute(0, 3, 1, 2)
    return rows.reshape(2 * d, mul)._is_view()


def block_positions(side: "BlockOrder", irreps: o3.Irreps) -> dict[int, torch.Tensor]:
    """Per block of ``side``: the positions in a row of its entries, ``(2l+1, mul)`` (component, channel)."""
    width, offset, out = irreps.dim // side.groups, 0, {}
    for i in side.blocks:
        mul, d = irreps[i].mul, irreps[i].ir.dim
        m, u = torch.arange(d).view(d, 1), torch.arange(mul).view(1, mul)
        if side.component_major:
            out[i] = offset + m * mul + u
        else:  # channel u = g (mul / groups) + c of group g, channel-major within the group
            per = mul // side.groups
            out[i] = (u // per) * width + offset + (u % per) * d + m
        offset += irreps[i].dim // side.groups
    return out


@dataclass(frozen=True)
class BlockOrder:
    """How one side of a layout stores the irreps blocks that the per-type products read or write:
    ``groups`` equal groups (``x.view(rows, groups, -1)``), each holding the next ``mul / groups`` channels of
    every non-empty block in the order ``blocks``, channel-major; or, with ``component_major``, one group of
    every block stored ``(2l+1, mul)``."""

    groups: int
    blocks: list[int]
    component_major: bool = False


def block_order(order: torch.Tensor | None, irreps: o3.Irreps) -> BlockOrder | None:
    """The :class:`BlockOrder` of ``x[..., order]`` (``x`` in e3nn's layout): e3nn's for ``order=None``,
    the component-major layout, or groups (a head-major order, the heads of a fused Q/K/V); else None."""
    nonempty = [i for i, (mul, ir) in enumerate(irreps) if mul * ir.dim]
    if order is None:
        return BlockOrder(1, nonempty)
    if torch.equal(order, component_major_order(irreps)):
        return BlockOrder(1, nonempty, component_major=True)
    blocks = ColumnPermutation(order).blocks
    if blocks is None:
        return None
    groups, sizes, target = blocks
    if sizes != [irreps[i].dim for i in nonempty] or any(irreps[i].mul % groups for i in nonempty):
        return None
    return BlockOrder(groups, [nonempty[k] for k in target])


class FusedEquivariantLinear(nn.Module):
    """Several equivariant linears of one input, computed as ONE ``EquivariantLinear`` to merged irreps.

    The merged output has, per irrep type, the summed multiplicities of all parts (a simplified
    irreps, one matrix product per type or one dense product); ``part_index[i]`` gathers part ``i``
    in its own e3nn layout. About 2x faster than separate layers for Q, K, V.
    """

    def __init__(
        self, irreps_in: o3.Irreps, parts: list[o3.Irreps], *, bias: bool = True, mode: str = "auto"
    ):
        super().__init__()
        self.irreps_in = o3.Irreps(irreps_in)
        self.parts = [o3.Irreps(p) for p in parts]
        order: list[o3.Irrep] = []
        mul_of: dict = {}
        for part in self.parts:
            for mul, ir in part:
                if ir not in mul_of:
                    order.append(ir)
                    mul_of[ir] = 0
                mul_of[ir] += mul
        order.sort()
        self.irreps_out = o3.Irreps([(mul_of[ir], ir) for ir in order])
        self.linear = EquivariantLinear(self.irreps_in, self.irreps_out, bias=bias, mode=mode)
        start_of, offset = {}, 0
        for mul, ir in self.irreps_out:
            start_of[ir] = offset
            offset += mul * ir.dim
        used = {ir: 0 for ir in order}
        for i, part in enumerate(self.parts):
            index = []
            for mul, ir in part:
                s = start_of[ir] + used[ir] * ir.dim
                index.extend(range(s, s + mul * ir.dim))
                used[ir] += mul
            self.register_buffer(f"part_index_{i}", torch.tensor(index, dtype=torch.long), persistent=False)

    def part_index(self, i: int) -> torch.Tensor:
        return getattr(self, f"part_index_{i}")

    def forward(self, x: torch.Tensor, layout: str = "e3nn") -> torch.Tensor:
        """``(..., irreps_in.dim) -> (..., irreps_out.dim)`` merged; split with ``part_index``."""
        return self.linear(x, layout)

// equiperceiver::linear and linear_backward: the equivariant linear, one matrix product per weight path
// (equiperceiver/nn/linear.py, "per type"), forward and backward in one C++ function each. A side (input or
// output) of rows is described per block by (offset, size) within one of `groups` equal groups of columns, its
// (mul, 2l+1), and whether the block is stored component-major ((2l+1, mul)) or channel-major ((mul / groups,
// 2l+1) per group).
// side: flattened [groups, component_major, then per block: offset, size, mul, d] (blocks in column order).
// paths: flattened [i_in, i_out, mul_in, mul_out, weight offset]; bias_blocks: flattened [i_out, bias offset].
// saved: per input block, 1 where its (rows (2l+1), mul) rows are a copy, kept for the weight gradient in the
// forward's second output (each 64-byte aligned, as a tensor of its own would be, so the products round the
// same), 0 where they are a view of x (read again in the backward).
#include "common.h"

namespace equiperceiver {
namespace {

constexpr int64_t kAlign = 16;  // elements: 64 bytes of float32 (128 of float64)

struct Side {
  int64_t groups = 1;
  bool component_major = false;
  std::vector<int64_t> offset, size, mul, d;  // per block, by block id (the position in `side`)
};

Side side_of(at::IntArrayRef v) {
  Side s;
  s.groups = v[0];
  s.component_major = v[1] != 0;
  for (size_t i = 2; i + 3 < v.size() + 1; i += 4) {
    s.offset.push_back(v[i]);
    s.size.push_back(v[i + 1]);
    s.mul.push_back(v[i + 2]);
    s.d.push_back(v[i + 3]);
  }
  return s;
}

// (rows, n) in the side's order -> block k as (rows, 2l+1, [groups,] mul / groups): (rows (2l+1), mul) reshaped
Tensor block_view(const Tensor& x, const Side& s, int64_t k) {
  const int64_t rows = x.size(0), n = x.size(1), mul = s.mul[k], d = s.d[k];
  if (s.component_major) return x.narrow(1, s.offset[k], s.size[k]).view({rows, d, mul});
  auto piece = x.view({rows, s.groups, n / s.groups}).narrow(2, s.offset[k], s.size[k]);
  return piece.view({rows, s.groups, mul / s.groups, d}).permute({0, 3, 1, 2});
}

// block k as (rows (2l+1), mul): a view of x where the layout allows, else a copy
Tensor block_rows(const Tensor& x, const Side& s, int64_t k) {
  return block_view(x, s, k).reshape({x.size(0) * s.d[k], s.mul[k]});
}

// blocks (rows (2l+1), mul) or undefined (zeros) -> (rows, n) in the side's order
Tensor assemble(const Tensors& blocks, const Side& s, int64_t rows, const at::TensorOptions& opts) {
  Tensors chunks;
  for (size_t k = 0; k < blocks.size(); ++k) {
    const int64_t mul = s.mul[k], d = s.d[k], per = mul / s.groups;
    if (!blocks[k].defined()) {
      chunks.push_back(at::zeros({rows, s.groups, per * d}, opts));
    } else if (s.component_major) {
      chunks.push_back(blocks[k].view({rows, 1, d * mul}));
    } else {
      chunks.push_back(blocks[k].view({rows, d, s.groups, per}).permute({0, 2, 3, 1}).reshape({rows, s.groups, per * d}));
    }
  }
  int64_t n = 0;
  for (size_t k = 0; k < blocks.size(); ++k) n += s.mul[k] * s.d[k];
  if (chunks.size() == 1) return chunks[0].reshape({rows, n});
  return at::cat(chunks, -1).view({rows, n});
}

// where each saved block's rows start in the saved buffer (-1: not saved), and the buffer's size
std::vector<int64_t> saved_offsets(const Side& in, at::IntArrayRef saved, int64_t rows, int64_t& total) {
  std::vector<int64_t> offsets(in.mul.size(), -1);
  total = 0;
  for (size_t k = 0; k < offsets.size(); ++k) {
    if (!saved[k]) continue;
    offsets[k] = total;
    total += (rows * in.mul[k] * in.d[k] + kAlign - 1) / kAlign * kAlign;
  }
  return offsets;
}

// -> y, the saved input rows
Tensor2 linear(const Tensor& x, const Tensor& weight, const std::optional<Tensor>& bias, const Tensor& w_scale,
               const Tensor& b_scale, at::IntArrayRef side_in, at::IntArrayRef side_out, at::IntArrayRef paths,
               at::IntArrayRef bias_blocks, at::IntArrayRef saved) {
  check_rows(x, "equivariant linear input");
  const Side in = side_of(side_in), out = side_of(side_out);
  const int64_t rows = x.size(0);
  int64_t total = 0;
  const auto offsets = saved_offsets(in, saved, rows, total);
  auto buffer = at::empty({total}, x.options());
  auto w = weight * w_scale;
  Tensors rows_in(in.mul.size()), outs(out.mul.size());
  Tensor b;
  if (present(bias)) b = *bias * b_scale;
  std::vector<int64_t> bias_offset(out.mul.size(), -1);
  for (size_t i = 0; i + 1 < bias_blocks.size(); i += 2) bias_offset[bias_blocks[i]] = bias_blocks[i + 1];
  for (size_t p = 0; p + 4 < paths.size(); p += 5) {
    const int64_t i_in = paths[p], i_out = paths[p + 1], mi = paths[p + 2], mo = paths[p + 3], off = paths[p + 4];
    if (!rows_in[i_in].defined()) {
      if (offsets[i_in] >= 0) {  // the copy that reshape makes, into the saved buffer
        auto view = block_view(x, in, i_in);
        const int64_t n = rows * in.d[i_in] * mi, padding = (kAlign - n % kAlign) % kAlign;
        rows_in[i_in] = buffer.narrow(0, offsets[i_in], n).view({rows * in.d[i_in], mi});
        rows_in[i_in].view(view.sizes()).copy_(view);
        if (padding) buffer.narrow(0, offsets[i_in] + n, padding).zero_();  // (a defined output)
      } else {
        rows_in[i_in] = block_rows(x, in, i_in);
      }
    }
    auto wp = w.narrow(0, off, mi * mo).view({mi, mo});
    if (outs[i_out].defined()) {
      outs[i_out] = outs[i_out] + at::mm(rows_in[i_in], wp);
    } else if (b.defined() && bias_offset[i_out] >= 0) {
      outs[i_out] = at::addmm(b.narrow(0, bias_offset[i_out], mo), rows_in[i_in], wp);
    } else {
      outs[i_out] = at::mm(rows_in[i_in], wp);
    }
  }
  for (size_t k = 0; k < outs.size(); ++k)  // a bias without a path
    if (!outs[k].defined() && b.defined() && bias_offset[k] >= 0)
      outs[k] = b.narrow(0, bias_offset[k], out.mul[k] * out.d[k]).expand({rows, out.mul[k] * out.d[k]}).contiguous();
  return {assemble(outs, out, rows, x.options()), buffer};
}

// -> grad x, grad weight, grad bias (0 entries without one)
Tensor3 linear_backward(const Tensor& grad, const Tensor& x, const Tensor& weight, const Tensor& w_scale,
                        const Tensor& b_scale, const Tensor& buffer, bool has_bias, at::IntArrayRef side_in,
                        at::IntArrayRef side_out, at::IntArrayRef paths, at::IntArrayRef bias_blocks,
                        at::IntArrayRef saved) {
  const Side in = side_of(side_in), out = side_of(side_out);
  const Tensor g = grad.contiguous();
  const int64_t rows = g.size(0);
  int64_t total = 0;
  const auto offsets = saved_offsets(in, saved, rows, total);
  const auto w = weight * w_scale;
  Tensors g_out(out.mul.size()), g_in(in.mul.size()), g_w, rows_in(in.mul.size());
  auto rows_of = [&](int64_t k) {
    if (!g_out[k].defined()) g_out[k] = block_rows(g, out, k);
    return g_out[k];
  };
  for (size_t p = 0; p + 4 < paths.size(); p += 5) {
    const int64_t i_in = paths[p], i_out = paths[p + 1], mi = paths[p + 2], mo = paths[p + 3], off = paths[p + 4];
    if (!rows_in[i_in].defined())
      rows_in[i_in] = offsets[i_in] >= 0
                          ? buffer.narrow(0, offsets[i_in], rows * in.d[i_in] * mi).view({rows * in.d[i_in], mi})
                          : block_rows(x, in, i_in);
    auto go = rows_of(i_out);
    auto wp = w.narrow(0, off, mi * mo).view({mi, mo});
    auto gi = at::mm(go, wp.t());
    g_in[i_in] = g_in[i_in].defined() ? g_in[i_in] + gi : gi;
    g_w.push_back(at::mm(rows_in[i_in].t(), go.to(rows_in[i_in].scalar_type())).flatten());
  }
  auto grad_x = assemble(g_in, in, rows, g.options());
  auto grad_w = (g_w.empty() ? at::zeros_like(w) : at::cat(g_w)).to(w.scalar_type()) * w_scale;
  Tensor grad_b = at::empty({0}, w.options());
  if (has_bias) {
    Tensors parts;
    for (size_t i = 0; i + 1 < bias_blocks.size(); i += 2) parts.push_back(rows_of(bias_blocks[i]).sum(0));
    grad_b = at::cat(parts).to(w.scalar_type()) * b_scale;
  }
  return {grad_x, grad_w, grad_b};
}

}  // namespace
}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("linear", &equiperceiver::linear);
  m.impl("linear_backward", &equiperceiver::linear_backward);
}

// equiperceiver::rotate_irreps and rotate_irreps_backward: rotation of irreps features by Wigner-D matrices built
// from R (the recurrence of equiperceiver/geometry/wigner.py: D^1 = F R T, D^l = C_l^T (D^a ⊗ D^b) C_l with a, b
// the halves of l), forward and backward with ATen operations: no autograd graph of about a hundred small nodes.
// blocks: (mul, l) per irreps block, in order; orders: every l > 0 to build, increasing (halves included);
// halves: (a, b) per order; couplings: every C_l (l > 1), flattened, C_l at coupling_offsets[k] (-1 for l = 1;
// 64-byte aligned, as a tensor of its own would be, so that the products round as they do on one).
#include "common.h"

namespace equiperceiver {
namespace {

Tensors coupling_views(const Tensor& couplings, at::IntArrayRef orders, at::IntArrayRef halves,
                       at::IntArrayRef offsets) {
  Tensors out(orders.size());
  for (size_t k = 0; k < orders.size(); ++k) {
    if (orders[k] == 1) continue;
    const int64_t rows = (2 * halves[2 * k] + 1) * (2 * halves[2 * k + 1] + 1), cols = 2 * orders[k] + 1;
    out[k] = couplings.narrow(0, offsets[k], rows * cols).view({rows, cols});
  }
  return out;
}

Tensors wigner_blocks(const Tensor& R, const Tensor& F, const Tensor& T, at::IntArrayRef orders,
                      at::IntArrayRef halves, const Tensors& couplings) {
  Tensors D(orders.size());
  const int64_t b = R.size(0);
  auto index = [&](int64_t l) {
    for (size_t k = 0; k < orders.size(); ++k)
      if (orders[k] == l) return static_cast<int64_t>(k);
    TORCH_CHECK(false, "rotate_irreps: order ", l, " was not planned");
    return int64_t(-1);
  };
  for (size_t k = 0; k < orders.size(); ++k) {
    if (orders[k] == 1) {
      D[k] = at::matmul(F, at::matmul(R, T));
      continue;
    }
    const auto& da = D[index(halves[2 * k])];
    const auto& db = D[index(halves[2 * k + 1])];
    const int64_t na = da.size(1), nb = db.size(1);
    auto kron = (da.view({b, na, 1, na, 1}) * db.view({b, 1, nb, 1, nb})).reshape({b, na * nb, na * nb});
    D[k] = at::matmul(couplings[k].t(), at::matmul(kron, couplings[k]));
  }
  return D;
}

struct RotatedBlock {
  int64_t offset, mul, d, order;  // order: the index of D^l in `orders`, -1 for l = 0
};

std::vector<RotatedBlock> rotated_blocks(at::IntArrayRef blocks, at::IntArrayRef orders) {
  std::vector<RotatedBlock> out;
  int64_t offset = 0;
  for (size_t i = 0; i + 1 < blocks.size(); i += 2) {
    const int64_t mul = blocks[i], l = blocks[i + 1];
    int64_t order = -1;
    for (size_t k = 0; k < orders.size() && l > 0; ++k)
      if (orders[k] == l) order = static_cast<int64_t>(k);
    TORCH_CHECK(l == 0 || order >= 0, "rotate_irreps: order ", l, " was not planned");
    out.push_back({offset, mul, 2 * l + 1, order});
    offset += mul * (2 * l + 1);
  }
  return out;
}

// x (B, M, dim) -> (B, M, dim): block (mul, l) of each row, as (mul, 2l+1), times D^l (transpose) or D^l^T;
// and every D^l built, flattened side by side (B, sum (2l+1)^2) for the backward
Tensor2 rotate_irreps(const Tensor& x, const Tensor& R, const Tensor& F, const Tensor& T, const Tensor& couplings,
                      at::IntArrayRef coupling_offsets, at::IntArrayRef blocks, at::IntArrayRef orders,
                      at::IntArrayRef halves, bool transpose) {
  TORCH_CHECK(x.dim() == 3 && R.dim() == 3, "rotate_irreps: expected x (B, M, dim) and R (B, 3, 3)");
  Tensors D = wigner_blocks(R, F, T, orders, halves, coupling_views(couplings, orders, halves, coupling_offsets));
  const int64_t b = x.size(0), m = x.size(1);
  Tensors out;
  for (const auto& blk : rotated_blocks(blocks, orders)) {
    auto chunk = x.narrow(-1, blk.offset, blk.mul * blk.d);
    if (blk.order < 0) {
      out.push_back(chunk);
      continue;
    }
    auto mat = transpose ? D[blk.order] : D[blk.order].transpose(1, 2);
    out.push_back(at::matmul(chunk.reshape({b, m * blk.mul, blk.d}), mat).view({b, m, blk.mul * blk.d}));
  }
  Tensors flat;
  for (const auto& d : D) flat.push_back(d.reshape({b, -1}));
  auto wigner = flat.empty() ? at::empty({b, 0}, R.options()) : at::cat(flat, 1);
  return {at::cat(out, -1), wigner};
}

// -> grad x, grad R
Tensor2 rotate_irreps_backward(const Tensor& g, const Tensor& x, const Tensor& R, const Tensor& F, const Tensor& T,
                               const Tensor& couplings, const Tensor& wigner, at::IntArrayRef coupling_offsets,
                               at::IntArrayRef blocks, at::IntArrayRef orders, at::IntArrayRef halves,
                               bool transpose) {
  const int64_t b = x.size(0), m = x.size(1);
  const Tensors C = coupling_views(couplings, orders, halves, coupling_offsets);
  Tensors D(orders.size());
  for (size_t k = 0, offset = 0; k < orders.size(); ++k) {
    const int64_t d = 2 * orders[k] + 1;
    D[k] = wigner.narrow(1, offset, d * d).view({b, d, d});
    offset += d * d;
  }
  Tensors gD(orders.size());
  Tensors gx;
  for (const auto& blk : rotated_blocks(blocks, orders)) {
    auto gchunk = g.narrow(-1, blk.offset, blk.mul * blk.d);
    if (blk.order < 0) {
      gx.push_back(gchunk);
      continue;
    }
    const int64_t k = blk.order, mul = blk.mul, d = blk.d;
    auto mat = transpose ? D[k] : D[k].transpose(1, 2);
    auto g_rows = gchunk.reshape({b, m * mul, d});
    gx.push_back(at::matmul(g_rows, mat.transpose(1, 2)).view({b, m, mul * d}));
    auto rows = x.narrow(-1, blk.offset, mul * d).reshape({b, m * mul, d});
    auto g_mat = at::matmul(rows.transpose(1, 2), g_rows);  // (B, d, d)
    g_mat = transpose ? g_mat : g_mat.transpose(1, 2);
    gD[k] = gD[k].defined() ? gD[k] + g_mat : g_mat;
  }
  auto grad_x = at::cat(gx, -1);
  for (int64_t k = static_cast<int64_t>(orders.size()) - 1; k >= 0; --k) {
    if (!gD[k].defined() || orders[k] == 1) continue;
    auto index = [&](int64_t l) {
      size_t j = 0;
      while (orders[j] != l) ++j;
      return j;
    };
    const size_t ia = index(halves[2 * k]), ib = index(halves[2 * k + 1]);
    const int64_t na = D[ia].size(1), nb = D[ib].size(1);
    auto gk = at::matmul(C[k], at::matmul(gD[k], C[k].t())).view({b, na, nb, na, nb});
    auto ga = (gk * D[ib].view({b, 1, nb, 1, nb})).sum({2, 4});
    auto gb = (gk * D[ia].view({b, na, 1, na, 1})).sum({1, 3});
    gD[ia] = gD[ia].defined() ? gD[ia] + ga : ga;
    gD[ib] = gD[ib].defined() ? gD[ib] + gb : gb;
  }
  Tensor grad_R;
  for (size_t k = 0; k < orders.size(); ++k)
    if (orders[k] == 1 && gD[k].defined()) grad_R = at::matmul(F.t(), at::matmul(gD[k], T.t()));
  if (!grad_R.defined()) grad_R = at::zeros_like(R);
  return {grad_x, grad_R.contiguous()};
}

}  // namespace
}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("rotate_irreps", &equiperceiver::rotate_irreps);
  m.impl("rotate_irreps_backward", &equiperceiver::rotate_irreps_backward);
}

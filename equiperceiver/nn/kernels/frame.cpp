// equiperceiver::canonical_frame and canonical_frame_backward: the canonical frame (equiperceiver/model/frame.py)
// with ATen operations and no autograd graph. Type-1 latents (B, N, mul 1o) in e3nn's layout become
// component-major rows (R = B N rows of (3, mul)); an equivariant MLP of single-path linears W1, then the
// vector-neuron layer (its direction Wd), then W2; the mean over latents; Wo to two vectors; e3nn basis ->
// Cartesian (A); Gram-Schmidt. weights: the four linears' weight vectors, path-normalised here (times scales)
// and viewed as (mul_in, mul_out) (shapes, flattened). si ... count: the vector-neuron layer's index arrays.
#include "common.h"

namespace equiperceiver {
namespace {

using Saved = std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor,
                         Tensor, Tensor>;

Tensors matrices(const Tensor& w1, const Tensor& wd, const Tensor& w2, const Tensor& wo, at::ArrayRef<double> scales,
                 at::IntArrayRef shapes) {
  TORCH_CHECK(scales.size() == 4 && shapes.size() == 8, "canonical_frame: expected 4 scales and 4 shapes");
  Tensors out;
  const Tensor* weights[] = {&w1, &wd, &w2, &wo};
  for (int k = 0; k < 4; ++k) out.push_back((*weights[k] * scales[k]).view({shapes[2 * k], shapes[2 * k + 1]}));
  return out;
}

Tensor to_component_rows(const Tensor& vectors) {  // (B, N, mul 3) e3nn -> (B N 3, mul)
  const int64_t mul = vectors.size(2) / 3;
  return vectors.reshape({-1, mul, 3}).transpose(1, 2).reshape({-1, mul});
}

// -> frame (B, 3, 3), then what the backward reads (x0, x1, d, x2, pooled, c, n1, e1, s, u2, n2, e2)
Saved canonical_frame(const Tensor& vectors, const Tensor& w1_, const Tensor& wd_, const Tensor& w2_,
                      const Tensor& wo_, at::ArrayRef<double> scales, at::IntArrayRef shapes, const Tensor& A,
                      const Tensor& si, const Tensor& vi, const Tensor& ch, const Tensor& grp, const Tensor& count,
                      double eps_vn, int64_t kind, bool unit, double eps_gs) {
  TORCH_CHECK(vectors.dim() == 3, "canonical_frame: expected vectors (B, N, mul 3), got ", vectors.sizes());
  const Tensors mats = matrices(w1_, wd_, w2_, wo_, scales, shapes);
  const Tensor &w1 = mats[0], &wd = mats[1], &w2 = mats[2], &wo = mats[3];
  const int64_t b = vectors.size(0), n = vectors.size(1);
  auto x0 = to_component_rows(vectors);  // (R 3, mul)
  if (x0.is_alias_of(vectors)) x0 = x0.clone();  // (one channel: a view) outputs may not alias inputs
  auto x1 = at::mm(x0, w1);
  auto d = at::mm(x1, wd);
  const int64_t h = x1.size(1), rows = x1.size(0) / 3;
  auto x2 = vector_neuron_forward(x1.view({rows, 3 * h}), d.view({rows, 3 * h}), si, vi, ch, grp, count, eps_vn, kind,
                                  unit);
  auto x3 = at::mm(x2.view({rows * 3, h}), w2);
  const int64_t h2 = x3.size(1);
  auto pooled = x3.view({b, n, 3, h2}).mean(1);                 // (B, 3, h2)
  auto v = at::matmul(pooled, wo);                                // (B, 3, 2) e3nn basis
  auto c = at::matmul(A, v);                                      // (B, 3, 2) Cartesian
  auto v1 = c.select(2, 0), v2 = c.select(2, 1);
  auto n1 = at::sqrt((v1 * v1).sum(-1, true) + eps_gs * eps_gs);
  auto e1 = v1 / n1;
  auto s = (v2 * e1).sum(-1, true);
  auto u2 = v2 - s * e1;
  auto n2 = at::sqrt((u2 * u2).sum(-1, true) + eps_gs * eps_gs);
  auto e2 = u2 / n2;
  auto e3 = at::linalg_cross(e1, e2, -1);
  auto frame = at::stack({e1, e2, e3}, -1);
  auto k = [](const Tensor& t) { return t.contiguous(); };  // the strides the fake implementation gives
  return {frame, k(x0), x1, d, x2, k(pooled), k(c), k(n1), k(e1), k(s), k(u2), k(n2), k(e2)};
}

// -> grad vectors, grads of the four weight vectors
std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor> canonical_frame_backward(
    const Tensor& grad, const Tensor& vectors, const Tensor& w1_, const Tensor& wd_, const Tensor& w2_,
    const Tensor& wo_, at::ArrayRef<double> scales, at::IntArrayRef shapes, const Tensor& A, const Tensor& si,
    const Tensor& vi, const Tensor& ch, const Tensor& grp, const Tensor& count, double eps_vn, int64_t kind,
    bool unit, const Tensor& x0, const Tensor& x1, const Tensor& d, const Tensor& x2, const Tensor& pooled,
    const Tensor& c, const Tensor& n1, const Tensor& e1, const Tensor& s, const Tensor& u2, const Tensor& n2,
    const Tensor& e2) {
  const Tensors mats = matrices(w1_, wd_, w2_, wo_, scales, shapes);
  const Tensor &w1 = mats[0], &wd = mats[1], &w2 = mats[2], &wo = mats[3];
  const Tensor g = grad.contiguous();
  const int64_t b = vectors.size(0), n = vectors.size(1), mul = vectors.size(2) / 3;
  auto g_e1 = g.select(2, 0).clone(), g_e2 = g.select(2, 1).clone(), g_e3 = g.select(2, 2);
  g_e1 += at::linalg_cross(e2, g_e3, -1);  // e3 = e1 x e2
  g_e2 += at::linalg_cross(g_e3, e1, -1);
  auto g_u2 = g_e2 / n2 - u2 * ((u2 * g_e2).sum(-1, true) / (n2 * n2 * n2));  // e2 = u2 / n2
  auto e1_gu2 = (e1 * g_u2).sum(-1, true);
  auto v2 = c.select(2, 1);
  auto g_v2 = g_u2 - e1 * e1_gu2;           // u2 = v2 - (v2 . e1) e1
  g_e1 = g_e1 - s * g_u2 - v2 * e1_gu2;
  auto v1 = c.select(2, 0);
  auto g_v1 = g_e1 / n1 - v1 * ((v1 * g_e1).sum(-1, true) / (n1 * n1 * n1));  // e1 = v1 / n1
  auto g_c = at::stack({g_v1, g_v2}, -1);   // (B, 3, 2)
  auto g_v = at::matmul(A.t(), g_c);
  auto g_wo = at::matmul(pooled.transpose(1, 2), g_v).sum(0);
  auto g_pooled = at::matmul(g_v, wo.t());  // (B, 3, h2)
  const int64_t h = x1.size(1), h2 = g_pooled.size(2), rows = x1.size(0) / 3;
  auto g_x3 = (g_pooled / double(n)).unsqueeze(1).expand({b, n, 3, h2}).reshape({rows * 3, h2});
  auto x2_rows = x2.view({rows * 3, h});
  auto g_w2 = at::mm(x2_rows.t(), g_x3);
  auto g_x2 = at::mm(g_x3, w2.t());
  auto vn = vector_neuron_backward(g_x2.view({rows, 3 * h}), x1.view({rows, 3 * h}), d.view({rows, 3 * h}), si, vi,
                                   ch, grp, count, eps_vn, kind, unit);
  auto g_d = std::get<1>(vn).view({rows * 3, h});
  auto g_wd = at::mm(x1.t(), g_d);
  auto g_x1 = std::get<0>(vn).view({rows * 3, h}) + at::mm(g_d, wd.t());
  auto g_w1 = at::mm(x0.t(), g_x1);
  auto g_x0 = at::mm(g_x1, w1.t());  // (R 3, mul) -> (B, N, mul 3) e3nn
  auto g_vectors = g_x0.view({-1, 3, mul}).transpose(1, 2).reshape({b, n, mul * 3});
  auto flat = [&](const Tensor& t, int k) { return (t * scales[k]).flatten(); };
  return {g_vectors, flat(g_w1, 0), flat(g_wd, 1), flat(g_w2, 2), flat(g_wo, 3)};
}

}  // namespace
}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("canonical_frame", &equiperceiver::canonical_frame);
  m.impl("canonical_frame_backward", &equiperceiver::canonical_frame_backward);
}

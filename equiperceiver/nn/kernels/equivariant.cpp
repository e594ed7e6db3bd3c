// Fused CPU kernels, forward and backward of each (float32 and float64): the equivariant layer norm and the
// vector-neuron nonlinearity (one pass over the rows each), the equivariant linear's per-type products (row loops
// or ATen products), the Wigner-D rotation of irreps features and the canonical frame (ATen operations with no
// autograd graph). The norm and the nonlinearity take the layout of a row as index arrays, so one kernel
// serves e3nn's layout and the component-major one:
//   scalar_index (n_s)      positions of the l = 0 entries
//   vector_index (n_v)      positions of the l > 0 entries
//   channel_of_entry (n_v)  channel of each vector entry, in [0, n_c)
//   group_of_channel (n_c)  type group of each channel, in [0, n_g); group_count (n_g) channels per group
// The Python modules (equiperceiver/nn/norm.py, activation.py, linear.py, geometry/wigner.py, model/frame.py)
// hold the reference implementations; tests/nn/test_fused_kernels.py checks these against them.

#include <torch/extension.h>
#include <ATen/Parallel.h>

#include <cmath>
#include <vector>

namespace {

constexpr int64_t kGrain = 16;  // rows per task

struct Layout {
  const int64_t* scalar;
  int64_t ns;
  const int64_t* vector;
  const int64_t* channel;
  int64_t nv;
  const int64_t* group;
  int64_t nc;
  int64_t ng;
};

Layout layout_of(const torch::Tensor& si, const torch::Tensor& vi, const torch::Tensor& ch, const torch::Tensor& grp,
                 const torch::Tensor& count) {
  return {si.data_ptr<int64_t>(), si.numel(), vi.data_ptr<int64_t>(), ch.data_ptr<int64_t>(), vi.numel(),
          grp.data_ptr<int64_t>(), grp.numel(), count.numel()};
}

template <typename T>
const T* ptr_or_null(const c10::optional<torch::Tensor>& t) {
  return t.has_value() && t->defined() ? t->data_ptr<T>() : nullptr;
}

void check_rows(const torch::Tensor& x, const char* name) {
  TORCH_CHECK(x.dim() == 2 && x.device().is_cpu(), name, ": expected a 2-D CPU tensor, got ", x.sizes());
}

// ---------------------------------------------------------------------------------------------------------
// Layer norm. mode 0 "layer": per group, the channel norms are centred and divided by their RMS;
// 1 "rms": divided by their RMS; 2 "none": only the per-channel weight. Norms are sqrt(|v|^2 + eps).
// Saved per row: the scalars' mean and 1/std, the channel norms n and normalised norms o, and each group's
// 1/RMS r.

template <typename T>
void norm_forward_rows(const T* x, T* y, int64_t rows, int64_t dim, const Layout& L, const T* count,
                       const T* sw, const T* sb, const T* vw, const T* vb, T eps, int64_t mode, T* s_mean, T* s_rstd,
                       T* n_all, T* o_all, T* r_all) {
  at::parallel_for(0, rows, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<T> factor(L.nc), group(L.ng);
    for (int64_t r = begin; r < end; ++r) {
      const T* xr = x + r * dim;
      T* yr = y + r * dim;
      if (L.ns) {
        T mean = 0, var = 0;
        for (int64_t i = 0; i < L.ns; ++i) mean += xr[L.scalar[i]];
        mean /= T(L.ns);
        for (int64_t i = 0; i < L.ns; ++i) {
          const T d = xr[L.scalar[i]] - mean;
          var += d * d;
        }
        const T rstd = T(1) / std::sqrt(var / T(L.ns) + eps);
        s_mean[r] = mean;
        s_rstd[r] = rstd;
        for (int64_t i = 0; i < L.ns; ++i) {
          const T v = (xr[L.scalar[i]] - mean) * rstd;
          yr[L.scalar[i]] = sw ? v * sw[i] + sb[i] : v;
        }
      }
      if (!L.nv) continue;
      if (mode == 2) {
        for (int64_t e = 0; e < L.nv; ++e) yr[L.vector[e]] = vw ? xr[L.vector[e]] * vw[L.channel[e]] : xr[L.vector[e]];
        continue;
      }
      T* n = n_all + r * L.nc;
      T* o = o_all + r * L.nc;
      T* rg = r_all + r * L.ng;
      for (int64_t c = 0; c < L.nc; ++c) factor[c] = 0;
      for (int64_t e = 0; e < L.nv; ++e) {
        const T v = xr[L.vector[e]];
        factor[L.channel[e]] += v * v;
      }
      for (int64_t c = 0; c < L.nc; ++c) n[c] = std::sqrt(factor[c] + eps);
      for (int64_t g = 0; g < L.ng; ++g) group[g] = 0;
      if (mode == 0) {
        for (int64_t c = 0; c < L.nc; ++c) group[L.group[c]] += n[c];
        for (int64_t g = 0; g < L.ng; ++g) group[g] /= count[g];
        for (int64_t c = 0; c < L.nc; ++c) o[c] = n[c] - group[L.group[c]];
      } else {
        for (int64_t c = 0; c < L.nc; ++c) o[c] = n[c];
      }
      for (int64_t g = 0; g < L.ng; ++g) group[g] = 0;
      for (int64_t c = 0; c < L.nc; ++c) group[L.group[c]] += o[c] * o[c];
      for (int64_t g = 0; g < L.ng; ++g) rg[g] = T(1) / std::sqrt(group[g] / count[g] + eps);
      for (int64_t c = 0; c < L.nc; ++c) {
        o[c] *= rg[L.group[c]];
        const T affine = vw ? o[c] * vw[c] + (vb ? vb[c] : T(0)) : o[c];
        factor[c] = affine / n[c];
      }
      for (int64_t e = 0; e < L.nv; ++e) yr[L.vector[e]] = xr[L.vector[e]] * factor[L.channel[e]];
    }
  });
}

template <typename T>
void norm_backward_rows(const T* g, const T* x, T* gx, int64_t rows, int64_t dim, const Layout& L, const T* count,
                        const T* sw, const T* vw, const T* vb, int64_t mode, const T* s_mean, const T* s_rstd,
                        const T* n_all, const T* o_all, const T* r_all, T* g_sw, T* g_sb, T* g_vw, T* g_vb) {
  // parameter gradients: one accumulator per task, summed at the end (deterministic for a thread count)
  const int64_t tasks = (rows + kGrain - 1) / kGrain;
  const int64_t width = 2 * L.ns + 2 * L.nc;
  std::vector<T> acc(std::max<int64_t>(tasks, 1) * width, T(0));
  at::parallel_for(0, tasks, 1, [&](int64_t task_begin, int64_t task_end) {
    std::vector<T> factor(L.nc), g_factor(L.nc), g_o(L.nc), mean_g(L.ng), mean_go(L.ng);
    for (int64_t task = task_begin; task < task_end; ++task) {
      T* a = acc.data() + task * width;
      T* a_vw = a + 2 * L.ns;
      T* a_vb = a_vw + L.nc;
      for (int64_t r = task * kGrain; r < std::min(rows, (task + 1) * kGrain); ++r) {
        const T* xr = x + r * dim;
        const T* gr = g + r * dim;
        T* gxr = gx + r * dim;
        if (L.ns) {
          const T mean = s_mean[r], rstd = s_rstd[r];
          T m1 = 0, m2 = 0;
          for (int64_t i = 0; i < L.ns; ++i) {
            const T xh = (xr[L.scalar[i]] - mean) * rstd, gy = gr[L.scalar[i]];
            const T gh = sw ? gy * sw[i] : gy;
            if (sw) {
              a[i] += gy * xh;
              a[L.ns + i] += gy;
            }
            m1 += gh;
            m2 += gh * xh;
          }
          m1 /= T(L.ns);
          m2 /= T(L.ns);
          for (int64_t i = 0; i < L.ns; ++i) {
            const T xh = (xr[L.scalar[i]] - mean) * rstd;
            const T gh = sw ? gr[L.scalar[i]] * sw[i] : gr[L.scalar[i]];
            gxr[L.scalar[i]] = rstd * (gh - m1 - xh * m2);
          }
        }
        if (!L.nv) continue;
        if (mode == 2) {
          for (int64_t e = 0; e < L.nv; ++e) {
            const int64_t k = L.vector[e];
            gxr[k] = vw ? gr[k] * vw[L.channel[e]] : gr[k];
            if (vw) a_vw[L.channel[e]] += gr[k] * xr[k];
          }
          continue;
        }
        const T* n = n_all + r * L.nc;
        const T* o = o_all + r * L.nc;
        const T* rg = r_all + r * L.ng;
        for (int64_t c = 0; c < L.nc; ++c) {
          factor[c] = (vw ? o[c] * vw[c] + (vb ? vb[c] : T(0)) : o[c]) / n[c];
          g_factor[c] = 0;
        }
        for (int64_t e = 0; e < L.nv; ++e) g_factor[L.channel[e]] += gr[L.vector[e]] * xr[L.vector[e]];
        for (int64_t c = 0; c < L.nc; ++c) {
          const T g_affine = g_factor[c] / n[c];
          if (vw) {
            a_vw[c] += g_affine * o[c];
            if (vb) a_vb[c] += g_affine;
          }
          g_o[c] = vw ? g_affine * vw[c] : g_affine;
        }
        for (int64_t k = 0; k < L.ng; ++k) mean_g[k] = mean_go[k] = 0;
        for (int64_t c = 0; c < L.nc; ++c) {
          mean_g[L.group[c]] += g_o[c];
          mean_go[L.group[c]] += g_o[c] * o[c];
        }
        for (int64_t k = 0; k < L.ng; ++k) {
          mean_g[k] /= count[k];
          mean_go[k] /= count[k];
        }
        for (int64_t c = 0; c < L.nc; ++c) {
          const int64_t k = L.group[c];
          // through the normalisation (a layer norm of the norms, or their RMS scaling) and the factor's 1/n
          T g_n = rg[k] * (g_o[c] - (mode == 0 ? mean_g[k] : T(0)) - o[c] * mean_go[k]);
          g_n -= g_factor[c] * factor[c] / n[c];
          g_factor[c] = g_n / n[c];  // d n / d x = x / n
        }
        for (int64_t e = 0; e < L.nv; ++e) {
          const int64_t k = L.vector[e];
          gxr[k] = gr[k] * factor[L.channel[e]] + xr[k] * g_factor[L.channel[e]];
        }
      }
    }
  });
  for (int64_t task = 0; task < tasks; ++task) {
    const T* a = acc.data() + task * width;
    for (int64_t i = 0; i < L.ns; ++i) {
      if (g_sw) g_sw[i] += a[i];
      if (g_sb) g_sb[i] += a[L.ns + i];
    }
    for (int64_t c = 0; c < L.nc; ++c) {
      if (g_vw) g_vw[c] += a[2 * L.ns + c];
      if (g_vb) g_vb[c] += a[2 * L.ns + L.nc + c];
    }
  }
}

std::vector<torch::Tensor> norm_forward(torch::Tensor x, torch::Tensor si, torch::Tensor vi, torch::Tensor ch,
                                        torch::Tensor grp, torch::Tensor count, c10::optional<torch::Tensor> sw,
                                        c10::optional<torch::Tensor> sb, c10::optional<torch::Tensor> vw,
                                        c10::optional<torch::Tensor> vb, double eps, int64_t mode) {
  check_rows(x, "equivariant layer norm input");
  x = x.contiguous();
  const Layout L = layout_of(si, vi, ch, grp, count);
  const int64_t rows = x.size(0), dim = x.size(1);
  auto y = torch::empty_like(x);
  auto opts = x.options();
  auto s_mean = torch::empty({rows}, opts), s_rstd = torch::empty({rows}, opts);
  auto n = torch::empty({rows, L.nc}, opts), o = torch::empty({rows, L.nc}, opts);
  auto r = torch::empty({rows, L.ng}, opts);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "equivariant_norm_forward", [&] {
    auto c = count.to(x.scalar_type()).contiguous();
    norm_forward_rows<scalar_t>(x.data_ptr<scalar_t>(), y.data_ptr<scalar_t>(), rows, dim, L, c.data_ptr<scalar_t>(),
                                ptr_or_null<scalar_t>(sw), ptr_or_null<scalar_t>(sb), ptr_or_null<scalar_t>(vw),
                                ptr_or_null<scalar_t>(vb), scalar_t(eps), mode, s_mean.data_ptr<scalar_t>(),
                                s_rstd.data_ptr<scalar_t>(), n.data_ptr<scalar_t>(), o.data_ptr<scalar_t>(),
                                r.data_ptr<scalar_t>());
  });
  return {y, s_mean, s_rstd, n, o, r};
}

std::vector<torch::Tensor> norm_backward(torch::Tensor g, torch::Tensor x, torch::Tensor si, torch::Tensor vi,
                                         torch::Tensor ch, torch::Tensor grp, torch::Tensor count,
                                         c10::optional<torch::Tensor> sw, c10::optional<torch::Tensor> vw,
                                         c10::optional<torch::Tensor> vb, int64_t mode, torch::Tensor s_mean,
                                         torch::Tensor s_rstd, torch::Tensor n, torch::Tensor o, torch::Tensor r) {
  g = g.contiguous().to(x.scalar_type());
  x = x.contiguous();
  const Layout L = layout_of(si, vi, ch, grp, count);
  const int64_t rows = x.size(0), dim = x.size(1);
  auto gx = torch::empty_like(x);
  auto opts = x.options();
  const bool has_sw = sw.has_value() && sw->defined(), has_vw = vw.has_value() && vw->defined();
  const bool has_vb = vb.has_value() && vb->defined();
  auto g_sw = torch::zeros({has_sw ? L.ns : 0}, opts), g_sb = torch::zeros({has_sw ? L.ns : 0}, opts);
  auto g_vw = torch::zeros({has_vw ? L.nc : 0}, opts), g_vb = torch::zeros({has_vb ? L.nc : 0}, opts);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "equivariant_norm_backward", [&] {
    auto c = count.to(x.scalar_type()).contiguous();
    auto out = [](torch::Tensor& t) -> scalar_t* { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    norm_backward_rows<scalar_t>(g.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(), gx.data_ptr<scalar_t>(), rows, dim, L,
                                 c.data_ptr<scalar_t>(), ptr_or_null<scalar_t>(sw), ptr_or_null<scalar_t>(vw),
                                 ptr_or_null<scalar_t>(vb), mode, s_mean.data_ptr<scalar_t>(),
                                 s_rstd.data_ptr<scalar_t>(), n.data_ptr<scalar_t>(), o.data_ptr<scalar_t>(),
                                 r.data_ptr<scalar_t>(), out(g_sw), out(g_sb), out(g_vw), out(g_vb));
  });
  return {gx, g_sw, g_sb, g_vw, g_vb};
}

// ---------------------------------------------------------------------------------------------------------
// Vector-neuron nonlinearity, given the learned directions d (n_v per row, in vector_index order):
// scalars -> a(s); per channel inv = 1/sqrt(<d,d> + eps), p = <v,d> (* inv with the unit projection),
// v -> v + (a(p) - p) inv d.

enum Activation : int64_t { kGelu = 0, kRelu = 1, kSilu = 2, kLeakyRelu = 3, kTanh = 4 };

template <typename T>
inline void activate(int64_t kind, T x, T& value, T& slope) {
  switch (kind) {
    case kGelu: {
      const T cdf = T(0.5) * (T(1) + std::erf(x * T(M_SQRT1_2)));
      value = x * cdf;
      slope = cdf + x * std::exp(T(-0.5) * x * x) * T(0.5 * M_2_SQRTPI * M_SQRT1_2);
      return;
    }
    case kRelu:
      value = x > T(0) ? x : T(0);
      slope = x > T(0) ? T(1) : T(0);
      return;
    case kSilu: {
      const T s = T(1) / (T(1) + std::exp(-x));
      value = x * s;
      slope = s * (T(1) + x * (T(1) - s));
      return;
    }
    case kLeakyRelu:
      value = x > T(0) ? x : T(0.01) * x;
      slope = x > T(0) ? T(1) : T(0.01);
      return;
    default: {
      const T t = std::tanh(x);
      value = t;
      slope = T(1) - t * t;
    }
  }
}

template <typename T>
void vector_neuron_rows(const T* x, const T* d, const T* g, T* y, T* gx, T* gd, int64_t rows, int64_t dim,
                        const Layout& L, T eps, int64_t kind, bool unit) {
  at::parallel_for(0, rows, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<T> dd(L.nc), pr(L.nc), coef(L.nc), g_coef(L.nc);
    for (int64_t r = begin; r < end; ++r) {
      const T* xr = x + r * dim;
      const T* dr = d + r * L.nv;
      const T* grow = g ? g + r * dim : nullptr;
      for (int64_t i = 0; i < L.ns; ++i) {
        const int64_t k = L.scalar[i];
        T value, slope;
        activate(kind, xr[k], value, slope);
        if (grow)
          gx[r * dim + k] = grow[k] * slope;
        else
          y[r * dim + k] = value;
      }
      if (!L.nv) continue;
      for (int64_t c = 0; c < L.nc; ++c) dd[c] = pr[c] = g_coef[c] = 0;
      for (int64_t e = 0; e < L.nv; ++e) {
        const int64_t c = L.channel[e];
        dd[c] += dr[e] * dr[e];
        pr[c] += xr[L.vector[e]] * dr[e];
      }
      if (grow)
        for (int64_t e = 0; e < L.nv; ++e) g_coef[L.channel[e]] += grow[L.vector[e]] * dr[e];
      for (int64_t c = 0; c < L.nc; ++c) {
        const T inv = T(1) / std::sqrt(dd[c] + eps);
        const T p = unit ? pr[c] * inv : pr[c];
        T a, slope;
        activate(kind, p, a, slope);
        coef[c] = (a - p) * inv;
        if (grow) {
          // reuse the per-channel buffers: pr <- dL/dp_raw, dd <- dL/d<d,d>
          const T g_p = g_coef[c] * (slope - T(1)) * inv;
          T g_inv = g_coef[c] * (a - p);
          if (unit) g_inv += g_p * pr[c];
          pr[c] = unit ? g_p * inv : g_p;
          dd[c] = T(-0.5) * g_inv * inv * inv * inv;
        }
      }
      for (int64_t e = 0; e < L.nv; ++e) {
        const int64_t k = L.vector[e], c = L.channel[e];
        if (grow) {
          gx[r * dim + k] = grow[k] + pr[c] * dr[e];
          gd[r * L.nv + e] = grow[k] * coef[c] + pr[c] * xr[k] + T(2) * dd[c] * dr[e];
        } else {
          y[r * dim + k] = xr[k] + coef[c] * dr[e];
        }
      }
    }
  });
}

torch::Tensor vector_neuron_forward(torch::Tensor x, torch::Tensor d, torch::Tensor si, torch::Tensor vi,
                                    torch::Tensor ch, torch::Tensor grp, torch::Tensor count, double eps, int64_t kind,
                                    bool unit) {
  check_rows(x, "vector-neuron input");
  check_rows(d, "vector-neuron directions");
  x = x.contiguous();
  d = d.contiguous().to(x.scalar_type());
  const Layout L = layout_of(si, vi, ch, grp, count);
  auto y = torch::empty_like(x);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "vector_neuron_forward", [&] {
    vector_neuron_rows<scalar_t>(x.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(), nullptr, y.data_ptr<scalar_t>(),
                                 nullptr, nullptr, x.size(0), x.size(1), L, scalar_t(eps), kind, unit);
  });
  return y;
}

std::vector<torch::Tensor> vector_neuron_backward(torch::Tensor g, torch::Tensor x, torch::Tensor d, torch::Tensor si,
                                                  torch::Tensor vi, torch::Tensor ch, torch::Tensor grp,
                                                  torch::Tensor count, double eps, int64_t kind, bool unit) {
  x = x.contiguous();
  d = d.contiguous().to(x.scalar_type());
  g = g.contiguous().to(x.scalar_type());
  const Layout L = layout_of(si, vi, ch, grp, count);
  auto gx = torch::empty_like(x);
  auto gd = torch::empty_like(d);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "vector_neuron_backward", [&] {
    vector_neuron_rows<scalar_t>(x.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(), g.data_ptr<scalar_t>(), nullptr,
                                 gx.data_ptr<scalar_t>(), gd.data_ptr<scalar_t>(), x.size(0), x.size(1), L,
                                 scalar_t(eps), kind, unit);
  });
  return {gx, gd};
}

// ---------------------------------------------------------------------------------------------------------
// Rotation of irreps features by Wigner-D matrices built from R (the recurrence of
// equiperceiver/geometry/wigner.py: D^1 = F R T, D^l = C_l^T (D^a ⊗ D^b) C_l with a, b the halves of l), forward
// and backward with ATen operations: no autograd graph of about a hundred small nodes.
// blocks: (mul, l) per irreps block, in order; orders: every l > 0 to build, increasing (halves included);
// couplings[k]: C for orders[k] (unused for l = 1); halves: (a, b) per order.

using Tensors = std::vector<torch::Tensor>;

Tensors wigner_blocks(const torch::Tensor& R, const torch::Tensor& F, const torch::Tensor& T,
                      const std::vector<int64_t>& orders, const std::vector<int64_t>& halves, const Tensors& couplings) {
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

std::vector<RotatedBlock> rotated_blocks(const std::vector<int64_t>& blocks, const std::vector<int64_t>& orders) {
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

// x (B, M, dim) -> (B, M, dim): block (mul, l) of each row, as (mul, 2l+1), times D^l (transpose) or D^l^T
Tensors rotate_irreps_forward(torch::Tensor x, torch::Tensor R, torch::Tensor F, torch::Tensor T,
                              std::vector<int64_t> blocks, std::vector<int64_t> orders, std::vector<int64_t> halves,
                              Tensors couplings, bool transpose) {
  Tensors D = wigner_blocks(R, F, T, orders, halves, couplings);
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
  Tensors result{at::cat(out, -1)};
  result.insert(result.end(), D.begin(), D.end());
  return result;
}

// -> (grad x, grad R)
Tensors rotate_irreps_backward(torch::Tensor g, torch::Tensor x, torch::Tensor R, torch::Tensor F, torch::Tensor T,
                               std::vector<int64_t> blocks, std::vector<int64_t> orders, std::vector<int64_t> halves,
                               Tensors couplings, Tensors D, bool transpose) {
  const int64_t b = x.size(0), m = x.size(1);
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
    auto gk = at::matmul(couplings[k], at::matmul(gD[k], couplings[k].t())).view({b, na, nb, na, nb});
    auto ga = (gk * D[ib].view({b, 1, nb, 1, nb})).sum({2, 4});
    auto gb = (gk * D[ia].view({b, na, 1, na, 1})).sum({1, 3});
    gD[ia] = gD[ia].defined() ? gD[ia] + ga : ga;
    gD[ib] = gD[ib].defined() ? gD[ib] + gb : gb;
  }
  torch::Tensor grad_R;
  for (size_t k = 0; k < orders.size(); ++k)
    if (orders[k] == 1 && gD[k].defined()) grad_R = at::matmul(F.t(), at::matmul(gD[k], T.t()));
  if (!grad_R.defined()) grad_R = at::zeros_like(R);
  return {grad_x, grad_R};
}

// ---------------------------------------------------------------------------------------------------------
// Equivariant linear, one matrix product per weight path (equiperceiver/nn/linear.py, "per type"), forward and
// backward in one C++ function each. A side (input or output) of rows is described per block by
// (offset, size) within one of `groups` equal groups of columns, its (mul, 2l+1), and whether the block is
// stored component-major ((2l+1, mul)) or channel-major ((mul / groups, 2l+1) per group).
// side: flattened [groups, component_major, then per block: offset, size, mul, d] (blocks in column order).
// paths: flattened [i_in, i_out, mul_in, mul_out, weight offset]; bias_blocks: flattened [i_out, bias offset].

struct Side {
  int64_t groups = 1;
  bool component_major = false;
  std::vector<int64_t> offset, size, mul, d;  // per block, by block id (the position in `side`)
};

Side side_of(const std::vector<int64_t>& v) {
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

// (rows, n) in the side's order -> block k as (rows (2l+1), mul)
torch::Tensor block_rows(const torch::Tensor& x, const Side& s, int64_t k) {
  const int64_t rows = x.size(0), n = x.size(1), mul = s.mul[k], d = s.d[k];
  if (s.component_major) return x.narrow(1, s.offset[k], s.size[k]).reshape({rows * d, mul});
  auto piece = x.view({rows, s.groups, n / s.groups}).narrow(2, s.offset[k], s.size[k]);
  return piece.view({rows, s.groups, mul / s.groups, d}).permute({0, 3, 1, 2}).reshape({rows * d, mul});
}

// blocks (rows (2l+1), mul) or undefined (zeros) -> (rows, n) in the side's order
torch::Tensor assemble(const Tensors& blocks, const Side& s, int64_t rows, const torch::TensorOptions& opts) {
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

// -> [y, scaled weight, the input blocks' rows (saved for the weight gradient)]
Tensors linear_forward(torch::Tensor x, torch::Tensor weight, c10::optional<torch::Tensor> bias, torch::Tensor w_scale,
                       torch::Tensor b_scale, std::vector<int64_t> side_in, std::vector<int64_t> side_out,
                       std::vector<int64_t> paths, std::vector<int64_t> bias_blocks) {
  const Side in = side_of(side_in), out = side_of(side_out);
  const int64_t rows = x.size(0);
  auto w = weight * w_scale;
  Tensors rows_in(in.mul.size()), outs(out.mul.size());
  torch::Tensor b;
  if (bias.has_value() && bias->defined()) b = *bias * b_scale;
  std::vector<int64_t> bias_offset(out.mul.size(), -1);
  for (size_t i = 0; i + 1 < bias_blocks.size(); i += 2) bias_offset[bias_blocks[i]] = bias_blocks[i + 1];
  for (size_t p = 0; p + 4 < paths.size(); p += 5) {
    const int64_t i_in = paths[p], i_out = paths[p + 1], mi = paths[p + 2], mo = paths[p + 3], off = paths[p + 4];
    if (!rows_in[i_in].defined()) rows_in[i_in] = block_rows(x, in, i_in);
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
  Tensors result{assemble(outs, out, rows, x.options()), w};
  result.insert(result.end(), rows_in.begin(), rows_in.end());  // undefined (None) for unused blocks
  return result;
}

// -> [grad x, grad weight, grad bias (undefined without one)]
Tensors linear_backward(torch::Tensor g, torch::Tensor w, Tensors rows_in, torch::Tensor w_scale, torch::Tensor b_scale,
                        bool has_bias, std::vector<int64_t> side_in, std::vector<int64_t> side_out,
                        std::vector<int64_t> paths, std::vector<int64_t> bias_blocks) {
  const Side in = side_of(side_in), out = side_of(side_out);
  g = g.contiguous();
  const int64_t rows = g.size(0);
  Tensors g_out(out.mul.size()), g_in(in.mul.size()), g_w;
  auto rows_of = [&](int64_t k) {
    if (!g_out[k].defined()) g_out[k] = block_rows(g, out, k);
    return g_out[k];
  };
  for (size_t p = 0; p + 4 < paths.size(); p += 5) {
    const int64_t i_in = paths[p], i_out = paths[p + 1], mi = paths[p + 2], mo = paths[p + 3], off = paths[p + 4];
    auto go = rows_of(i_out);
    auto wp = w.narrow(0, off, mi * mo).view({mi, mo});
    auto gi = at::mm(go, wp.t());
    g_in[i_in] = g_in[i_in].defined() ? g_in[i_in] + gi : gi;
    g_w.push_back(at::mm(rows_in[i_in].t(), go.to(rows_in[i_in].scalar_type())).flatten());
  }
  auto grad_x = assemble(g_in, in, rows, g.options());
  auto grad_w = (g_w.empty() ? at::zeros_like(w) : at::cat(g_w)).to(w.scalar_type()) * w_scale;
  torch::Tensor grad_b;
  if (has_bias) {
    Tensors parts;
    for (size_t i = 0; i + 1 < bias_blocks.size(); i += 2) parts.push_back(rows_of(bias_blocks[i]).sum(0));
    grad_b = at::cat(parts).to(w.scalar_type()) * b_scale;
  }
  return {grad_x, grad_w, grad_b};
}

// ---------------------------------------------------------------------------------------------------------
// The canonical frame (equiperceiver/model/frame.py): type-1 latents (B, N, mul 1o), component-major rows
// (R = B N rows of (3, mul)); an equivariant MLP of single-path linears W1, then the vector-neuron layer (its
// direction Wd), then W2; the mean over latents; Wo to two vectors; e3nn basis -> Cartesian (A); Gram-Schmidt.
// Weights are the path-normalised matrices (mul_in, mul_out). layout: the vector-neuron layer's index arrays.

torch::Tensor to_component_rows(const torch::Tensor& vectors) {  // (B, N, mul 3) e3nn -> (B N 3, mul)
  const int64_t mul = vectors.size(2) / 3;
  return vectors.reshape({-1, mul, 3}).transpose(1, 2).reshape({-1, mul});
}

// -> [frame (B, 3, 3), saved...]
Tensors frame_forward(torch::Tensor vectors, torch::Tensor w1, torch::Tensor wd, torch::Tensor w2, torch::Tensor wo,
                      torch::Tensor A, torch::Tensor si, torch::Tensor vi, torch::Tensor ch, torch::Tensor grp,
                      torch::Tensor count, double eps_vn, int64_t kind, bool unit, double eps_gs) {
  const int64_t b = vectors.size(0), n = vectors.size(1);
  auto x0 = to_component_rows(vectors);  // (R 3, mul)
  auto x1 = at::mm(x0, w1);
  auto d = at::mm(x1, wd);
  const int64_t h = x1.size(1), rows = x1.size(0) / 3;
  auto x2 = vector_neuron_forward(x1.view({rows, 3 * h}), d.view({rows, 3 * h}), si, vi, ch, grp, count, eps_vn, kind, unit);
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
  return {frame, x0, x1, d, x2, pooled, c, n1, e1, s, u2, n2, e2};
}

// -> [grad vectors, grad w1, grad wd, grad w2, grad wo]
Tensors frame_backward(torch::Tensor g, Tensors saved, torch::Tensor vectors, torch::Tensor w1, torch::Tensor wd,
                       torch::Tensor w2, torch::Tensor wo, torch::Tensor A, torch::Tensor si, torch::Tensor vi,
                       torch::Tensor ch, torch::Tensor grp, torch::Tensor count, double eps_vn, int64_t kind,
                       bool unit) {
  auto x0 = saved[0], x1 = saved[1], d = saved[2], x2 = saved[3], pooled = saved[4], c = saved[5];
  auto n1 = saved[6], e1 = saved[7], s = saved[8], u2 = saved[9], n2 = saved[10], e2 = saved[11];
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
  auto g_d = vn[1].view({rows * 3, h});
  auto g_wd = at::mm(x1.t(), g_d);
  auto g_x1 = vn[0].view({rows * 3, h}) + at::mm(g_d, wd.t());
  auto g_w1 = at::mm(x0.t(), g_x1);
  auto g_x0 = at::mm(g_x1, w1.t());  // (R 3, mul) -> (B, N, mul 3) e3nn
  auto g_vectors = g_x0.view({-1, 3, mul}).transpose(1, 2).reshape({b, n, mul * 3});
  return {g_vectors, g_w1, g_wd, g_w2, g_wo};
}

// ---------------------------------------------------------------------------------------------------------
// The same per-type products as plain loops over the rows, for layers too small for a matrix product to pay
// for its launch (the small presets' 128-row latents). Per path: positions of its (2l+1, mul_in) inputs and
// (2l+1, mul_out) outputs in a row (component-major order of the path), and its weight's offset.
// meta: per path [mul_in, mul_out, 2l+1, input position offset, output position offset, weight offset, whether
// each component's inputs and outputs are consecutive positions, unused].

template <typename T>
void small_linear_rows(const T* x, T* y, const T* w, const T* bias, const int64_t* bias_pos, int64_t nb,
                       const int64_t* in_pos, const int64_t* out_pos, const int64_t* meta, int64_t paths, int64_t rows,
                       int64_t n_in, int64_t n_out, int64_t max_out) {
  at::parallel_for(0, rows, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<T> acc(max_out);
    for (int64_t r = begin; r < end; ++r) {
      const T* xr = x + r * n_in;
      T* yr = y + r * n_out;
      for (int64_t k = 0; k < n_out; ++k) yr[k] = 0;
      for (int64_t j = 0; j < nb; ++j) yr[bias_pos[j]] = bias[j];
      for (int64_t p = 0; p < paths; ++p) {
        const int64_t* mp = meta + 8 * p;
        const int64_t mi = mp[0], mo = mp[1], d = mp[2];
        const int64_t* ip = in_pos + mp[3];
        const int64_t* op = out_pos + mp[4];
        const T* wp = w + mp[5];
        const bool contiguous = mp[6] != 0;  // each component's channels consecutive, inputs and outputs
        for (int64_t m = 0; m < d; ++m) {
          T* out = contiguous ? yr + op[m * mo] : acc.data();
          if (!contiguous)
            for (int64_t o = 0; o < mo; ++o) acc[o] = 0;
          for (int64_t u = 0; u < mi; ++u) {
            const T xv = contiguous ? xr[ip[m * mi] + u] : xr[ip[m * mi + u]];
            const T* wu = wp + u * mo;
#pragma omp simd
            for (int64_t o = 0; o < mo; ++o) out[o] += xv * wu[o];
          }
          if (!contiguous)
            for (int64_t o = 0; o < mo; ++o) yr[op[m * mo + o]] += acc[o];
        }
      }
    }
  });
}

template <typename T>
void small_linear_backward_rows(const T* g, const T* x, const T* w, T* gx, T* gw, T* gb, const int64_t* bias_pos,
                                int64_t nb, const int64_t* in_pos, const int64_t* out_pos, const int64_t* meta,
                                int64_t paths, int64_t rows, int64_t n_in, int64_t n_out, int64_t n_w,
                                int64_t max_out) {
  const int64_t tasks = (rows + kGrain - 1) / kGrain;
  std::vector<T> acc_w(std::max<int64_t>(tasks, 1) * (n_w + nb), T(0));
  at::parallel_for(0, tasks, 1, [&](int64_t task_begin, int64_t task_end) {
    std::vector<T> gout(max_out);
    for (int64_t task = task_begin; task < task_end; ++task) {
      T* aw = acc_w.data() + task * (n_w + nb);
      T* ab = aw + n_w;
      for (int64_t r = task * kGrain; r < std::min(rows, (task + 1) * kGrain); ++r) {
        const T* xr = x + r * n_in;
        const T* gr = g + r * n_out;
        T* gxr = gx + r * n_in;
        for (int64_t k = 0; k < n_in; ++k) gxr[k] = 0;
        for (int64_t j = 0; j < nb; ++j) ab[j] += gr[bias_pos[j]];
        for (int64_t p = 0; p < paths; ++p) {
          const int64_t* mp = meta + 8 * p;
          const int64_t mi = mp[0], mo = mp[1], d = mp[2];
          const int64_t* ip = in_pos + mp[3];
          const int64_t* op = out_pos + mp[4];
          const T* wp = w + mp[5];
          T* gwp = aw + mp[5];
          const bool contiguous = mp[6] != 0;
          for (int64_t m = 0; m < d; ++m) {
            const T* go = gout.data();
            if (contiguous) {
              go = gr + op[m * mo];
            } else {
              for (int64_t o = 0; o < mo; ++o) gout[o] = gr[op[m * mo + o]];
            }
            for (int64_t u = 0; u < mi; ++u) {
              const T* wu = wp + u * mo;
              T* gwu = gwp + u * mo;
              const int64_t k = contiguous ? ip[m * mi] + u : ip[m * mi + u];
              const T xv = xr[k];
              T dot = 0;
#pragma omp simd reduction(+ : dot)
              for (int64_t o = 0; o < mo; ++o) {
                dot += go[o] * wu[o];
                gwu[o] += xv * go[o];
              }
              gxr[k] += dot;
            }
          }
        }
      }
    }
  });
  for (int64_t task = 0; task < tasks; ++task) {
    const T* aw = acc_w.data() + task * (n_w + nb);
    for (int64_t k = 0; k < n_w; ++k) gw[k] += aw[k];
    for (int64_t j = 0; j < nb; ++j) gb[j] += aw[n_w + j];
  }
}

// -> y (rows, n_out); w and bias already path-normalised
torch::Tensor small_linear_forward(torch::Tensor x, torch::Tensor w, torch::Tensor bias, torch::Tensor bias_pos,
                                   torch::Tensor in_pos, torch::Tensor out_pos, torch::Tensor meta, int64_t n_out,
                                   int64_t max_out) {
  check_rows(x, "equivariant linear input");
  x = x.contiguous();
  auto y = torch::empty({x.size(0), n_out}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "small_linear_forward", [&] {
    small_linear_rows<scalar_t>(x.data_ptr<scalar_t>(), y.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(),
                                bias.data_ptr<scalar_t>(), bias_pos.data_ptr<int64_t>(), bias_pos.numel(),
                                in_pos.data_ptr<int64_t>(), out_pos.data_ptr<int64_t>(), meta.data_ptr<int64_t>(),
                                meta.numel() / 8, x.size(0), x.size(1), n_out, max_out);
  });
  return y;
}

// -> [grad x, grad w (path-normalised), grad bias]
Tensors small_linear_backward(torch::Tensor g, torch::Tensor x, torch::Tensor w, torch::Tensor bias_pos,
                              torch::Tensor in_pos, torch::Tensor out_pos, torch::Tensor meta, int64_t max_out) {
  g = g.contiguous().to(x.scalar_type());
  x = x.contiguous();
  auto gx = torch::empty_like(x);
  auto gw = torch::zeros_like(w);
  auto gb = torch::zeros({bias_pos.numel()}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "small_linear_backward", [&] {
    small_linear_backward_rows<scalar_t>(
        g.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(), gx.data_ptr<scalar_t>(),
        gw.data_ptr<scalar_t>(), gb.data_ptr<scalar_t>(), bias_pos.data_ptr<int64_t>(), bias_pos.numel(),
        in_pos.data_ptr<int64_t>(), out_pos.data_ptr<int64_t>(), meta.data_ptr<int64_t>(), meta.numel() / 8,
        x.size(0), x.size(1), g.size(1), w.numel(), max_out);
  });
  return {gx, gw, gb};
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("norm_forward", &norm_forward);
  m.def("norm_backward", &norm_backward);
  m.def("vector_neuron_forward", &vector_neuron_forward);
  m.def("vector_neuron_backward", &vector_neuron_backward);
  m.def("rotate_irreps_forward", &rotate_irreps_forward);
  m.def("rotate_irreps_backward", &rotate_irreps_backward);
  m.def("linear_forward", &linear_forward);
  m.def("linear_backward", &linear_backward);
  m.def("frame_forward", &frame_forward);
  m.def("small_linear_forward", &small_linear_forward);
  m.def("small_linear_backward", &small_linear_backward);
  m.def("frame_backward", &frame_backward);
}

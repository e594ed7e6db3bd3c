// equiperceiver::layer_norm and layer_norm_backward: the equivariant layer norm, one pass over the rows each way.
#include "common.h"

namespace equiperceiver {
namespace {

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
// -> y, then what the backward reads: the scalars' mean and 1/std (rows; 0 entries without scalars), the
// channel norms n and normalised norms o (rows, n_c) and each group's 1/RMS r (rows, n_g) (0 columns in mode
// "none" or without vectors)
std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor, Tensor> layer_norm(
    const Tensor& input, const Tensor& si, const Tensor& vi, const Tensor& ch, const Tensor& grp,
    const Tensor& count, const std::optional<Tensor>& sw, const std::optional<Tensor>& sb,
    const std::optional<Tensor>& vw, const std::optional<Tensor>& vb, double eps, int64_t mode) {
  check_rows(input, "equivariant layer norm input");
  const Tensor x = input.contiguous();
  const Layout L = layout_of(si, vi, ch, grp, count);
  const int64_t rows = x.size(0), dim = x.size(1);
  const bool norms = L.nv && mode != 2;
  auto y = at::empty_like(x);
  auto opts = x.options();
  auto s_mean = at::empty({L.ns ? rows : 0}, opts), s_rstd = at::empty({L.ns ? rows : 0}, opts);
  auto n = at::empty({rows, norms ? L.nc : 0}, opts), o = at::empty({rows, norms ? L.nc : 0}, opts);
  auto r = at::empty({rows, norms ? L.ng : 0}, opts);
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

// -> grad x, then the gradients of the scalar weight and bias, the vector weight and bias (0 entries where
// the parameter is absent)
std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor> layer_norm_backward(
    const Tensor& grad, const Tensor& input, const Tensor& si, const Tensor& vi, const Tensor& ch,
    const Tensor& grp, const Tensor& count, const std::optional<Tensor>& sw, const std::optional<Tensor>& vw,
    const std::optional<Tensor>& vb, int64_t mode, const Tensor& s_mean, const Tensor& s_rstd, const Tensor& n,
    const Tensor& o, const Tensor& r) {
  const Tensor g = grad.contiguous().to(input.scalar_type());
  const Tensor x = input.contiguous();
  const Layout L = layout_of(si, vi, ch, grp, count);
  const int64_t rows = x.size(0), dim = x.size(1);
  auto gx = at::empty_like(x);
  auto opts = x.options();
  auto g_sw = at::zeros({present(sw) ? L.ns : 0}, opts), g_sb = at::zeros({present(sw) ? L.ns : 0}, opts);
  auto g_vw = at::zeros({present(vw) ? L.nc : 0}, opts), g_vb = at::zeros({present(vb) ? L.nc : 0}, opts);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "equivariant_norm_backward", [&] {
    auto c = count.to(x.scalar_type()).contiguous();
    auto out = [](Tensor& t) -> scalar_t* { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    norm_backward_rows<scalar_t>(g.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(), gx.data_ptr<scalar_t>(), rows, dim, L,
                                 c.data_ptr<scalar_t>(), ptr_or_null<scalar_t>(sw), ptr_or_null<scalar_t>(vw),
                                 ptr_or_null<scalar_t>(vb), mode, s_mean.data_ptr<scalar_t>(),
                                 s_rstd.data_ptr<scalar_t>(), n.data_ptr<scalar_t>(), o.data_ptr<scalar_t>(),
                                 r.data_ptr<scalar_t>(), out(g_sw), out(g_sb), out(g_vw), out(g_vb));
  });
  return {gx, g_sw, g_sb, g_vw, g_vb};
}

}  // namespace
}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("layer_norm", &equiperceiver::layer_norm);
  m.impl("layer_norm_backward", &equiperceiver::layer_norm_backward);
}

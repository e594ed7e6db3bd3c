// equiperceiver::vector_neuron and vector_neuron_backward: the vector-neuron nonlinearity, one pass over the rows
// each way (also a step of the canonical frame, frame.cpp).
#include "common.h"

namespace equiperceiver {
namespace {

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
}  // namespace

Tensor vector_neuron_forward(const Tensor& input, const Tensor& direction, const Tensor& si, const Tensor& vi,
                             const Tensor& ch, const Tensor& grp, const Tensor& count, double eps, int64_t kind,
                             bool unit) {
  check_rows(input, "vector-neuron input");
  check_rows(direction, "vector-neuron directions");
  const Tensor x = input.contiguous();
  const Tensor d = direction.contiguous().to(x.scalar_type());
  const Layout L = layout_of(si, vi, ch, grp, count);
  auto y = at::empty_like(x);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "vector_neuron_forward", [&] {
    vector_neuron_rows<scalar_t>(x.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(), nullptr, y.data_ptr<scalar_t>(),
                                 nullptr, nullptr, x.size(0), x.size(1), L, scalar_t(eps), kind, unit);
  });
  return y;
}

// -> grad x, grad direction
Tensor2 vector_neuron_backward(const Tensor& grad, const Tensor& input, const Tensor& direction, const Tensor& si,
                               const Tensor& vi, const Tensor& ch, const Tensor& grp, const Tensor& count,
                               double eps, int64_t kind, bool unit) {
  const Tensor x = input.contiguous();
  const Tensor d = direction.contiguous().to(x.scalar_type());
  const Tensor g = grad.contiguous().to(x.scalar_type());
  const Layout L = layout_of(si, vi, ch, grp, count);
  auto gx = at::empty_like(x);
  auto gd = at::empty_like(d);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "vector_neuron_backward", [&] {
    vector_neuron_rows<scalar_t>(x.data_ptr<scalar_t>(), d.data_ptr<scalar_t>(), g.data_ptr<scalar_t>(), nullptr,
                                 gx.data_ptr<scalar_t>(), gd.data_ptr<scalar_t>(), x.size(0), x.size(1), L,
                                 scalar_t(eps), kind, unit);
  });
  return {gx, gd};
}

}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("vector_neuron", &equiperceiver::vector_neuron_forward);
  m.impl("vector_neuron_backward", &equiperceiver::vector_neuron_backward);
}

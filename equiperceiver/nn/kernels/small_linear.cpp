// equiperceiver::small_linear and small_linear_backward: the equivariant linear's per-type products (linear.cpp)
// as plain loops over the rows, for layers too small for a matrix product to pay for its launch (the small
// presets' 128-row latents). Per path: positions of its (2l+1, mul_in) inputs and (2l+1, mul_out) outputs in a
// row (component-major order of the path), and its weight's offset.
// meta: per path [mul_in, mul_out, 2l+1, input position offset, output position offset, weight offset, whether
// each component's inputs and outputs are consecutive positions, unused].
#include "common.h"

namespace equiperceiver {
namespace {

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

// -> y (rows, n_out); the weight and bias path-normalised here (times w_scale, b_scale)
Tensor small_linear(const Tensor& input, const Tensor& weight, const std::optional<Tensor>& bias,
                    const Tensor& w_scale, const Tensor& b_scale, const Tensor& bias_pos, const Tensor& in_pos,
                    const Tensor& out_pos, const Tensor& meta, int64_t n_out, int64_t max_out) {
  check_rows(input, "equivariant linear input");
  const Tensor x = input.contiguous();
  const Tensor w = weight * w_scale;
  const Tensor b = present(bias) ? *bias * b_scale : at::zeros({0}, x.options());
  auto y = at::empty({x.size(0), n_out}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "small_linear_forward", [&] {
    small_linear_rows<scalar_t>(x.data_ptr<scalar_t>(), y.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(),
                                b.data_ptr<scalar_t>(), bias_pos.data_ptr<int64_t>(), bias_pos.numel(),
                                in_pos.data_ptr<int64_t>(), out_pos.data_ptr<int64_t>(), meta.data_ptr<int64_t>(),
                                meta.numel() / 8, x.size(0), x.size(1), n_out, max_out);
  });
  return y;
}

// -> grad x, grad weight, grad bias (0 entries without one)
Tensor3 small_linear_backward(const Tensor& grad, const Tensor& input, const Tensor& weight, const Tensor& w_scale,
                              const Tensor& b_scale, const Tensor& bias_pos, const Tensor& in_pos,
                              const Tensor& out_pos, const Tensor& meta, int64_t max_out, bool has_bias) {
  const Tensor x = input.contiguous();
  const Tensor g = grad.contiguous().to(x.scalar_type());
  const Tensor w = weight * w_scale;
  auto gx = at::empty_like(x);
  auto gw = at::zeros_like(w);
  auto gb = at::zeros({bias_pos.numel()}, x.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "small_linear_backward", [&] {
    small_linear_backward_rows<scalar_t>(
        g.data_ptr<scalar_t>(), x.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(), gx.data_ptr<scalar_t>(),
        gw.data_ptr<scalar_t>(), gb.data_ptr<scalar_t>(), bias_pos.data_ptr<int64_t>(), bias_pos.numel(),
        in_pos.data_ptr<int64_t>(), out_pos.data_ptr<int64_t>(), meta.data_ptr<int64_t>(), meta.numel() / 8,
        x.size(0), x.size(1), g.size(1), w.numel(), max_out);
  });
  return {gx, gw * w_scale, has_bias ? gb * b_scale : at::empty({0}, x.options())};
}

}  // namespace
}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("small_linear", &equiperceiver::small_linear);
  m.impl("small_linear_backward", &equiperceiver::small_linear_backward);
}

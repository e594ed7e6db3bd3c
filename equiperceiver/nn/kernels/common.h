// Shared by the fused CPU kernels (one source file per op, each registering its CPU implementation of the
// equiperceiver:: ops whose schemas, fake implementations and autograd formulas equiperceiver/nn/kernels/ops.py
// defines). The norm and the nonlinearity take the layout of a row as index arrays, so one kernel serves
// e3nn's layout and the component-major one:
//   scalar_index (n_s)      positions of the l = 0 entries
//   vector_index (n_v)      positions of the l > 0 entries
//   channel_of_entry (n_v)  channel of each vector entry, in [0, n_c)
//   group_of_channel (n_c)  type group of each channel, in [0, n_g); group_count (n_g) channels per group
// The Python modules (equiperceiver/nn/norm.py, activation.py, linear.py, rotation.py, model/frame.py) hold
// the reference implementations; tests/nn/test_fused_kernels.py checks these against them.
#pragma once

// per-operator headers: only the ATen ops used here are parsed (a build of a few seconds a file, not a minute)
#ifndef AT_PER_OPERATOR_HEADERS
#define AT_PER_OPERATOR_HEADERS
#endif
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/TensorOperators.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/addmm.h>
#include <ATen/ops/cat.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <ATen/ops/linalg_cross.h>
#include <ATen/ops/matmul.h>
#include <ATen/ops/mm.h>
#include <ATen/ops/sqrt.h>
#include <ATen/ops/stack.h>
#include <ATen/ops/zeros.h>
#include <ATen/ops/zeros_like.h>
#include <torch/library.h>

#include <cmath>
#include <optional>
#include <tuple>
#include <vector>

namespace equiperceiver {

using at::Tensor;
using Tensors = std::vector<Tensor>;
using Tensor2 = std::tuple<Tensor, Tensor>;
using Tensor3 = std::tuple<Tensor, Tensor, Tensor>;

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

inline Layout layout_of(const Tensor& si, const Tensor& vi, const Tensor& ch, const Tensor& grp,
                        const Tensor& count) {
  return {si.data_ptr<int64_t>(), si.numel(), vi.data_ptr<int64_t>(), ch.data_ptr<int64_t>(), vi.numel(),
          grp.data_ptr<int64_t>(), grp.numel(), count.numel()};
}

template <typename T>
const T* ptr_or_null(const std::optional<Tensor>& t) {
  return t.has_value() && t->defined() ? t->data_ptr<T>() : nullptr;
}

inline bool present(const std::optional<Tensor>& t) { return t.has_value() && t->defined(); }

inline void check_rows(const Tensor& x, const char* name) {
  TORCH_CHECK(x.dim() == 2 && x.device().is_cpu(), name, ": expected a 2-D CPU tensor, got ", x.sizes());
}

// The vector-neuron nonlinearity (vector_neuron.cpp), also a step of the canonical frame (frame.cpp).
Tensor vector_neuron_forward(const Tensor& x, const Tensor& d, const Tensor& si, const Tensor& vi,
                             const Tensor& ch, const Tensor& grp, const Tensor& count, double eps, int64_t kind,
                             bool unit);
Tensor2 vector_neuron_backward(const Tensor& g, const Tensor& x, const Tensor& d, const Tensor& si,
                               const Tensor& vi, const Tensor& ch, const Tensor& grp, const Tensor& count,
                               double eps, int64_t kind, bool unit);

}  // namespace equiperceiver

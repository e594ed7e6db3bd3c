// Bilinear sampling on a pixel grid as grid_sample does it (zeros outside, align_corners=False, positions in
// pixel-index units: pixel i's centre at i), shared by the stereo and matching kernels.
#pragma once

#include <algorithm>
#include <cstdint>

namespace equiperceiver {

// The top-left pixel of the 2x2 block around (x, y) and the position's fractions within it.
struct Corners {
  int64_t x0, y0;
  float ax, ay;
};

inline Corners corners_of(float x, float y) {
  // floor without a libm call (the portable build has no SSE4.1 rounding instruction); the clamp keeps the
  // conversion defined for points far outside
  const float cx = std::min(std::max(x, -1e6f), 1e6f), cy = std::min(std::max(y, -1e6f), 1e6f);
  int64_t x0 = static_cast<int64_t>(cx), y0 = static_cast<int64_t>(cy);
  x0 -= cx < static_cast<float>(x0);
  y0 -= cy < static_cast<float>(y0);
  return {x0, y0, x - static_cast<float>(x0), y - static_cast<float>(y0)};
}

// corners_of for n positions (x[i] - shift, y[i] - shift) into arrays, in 32-bit indices so the loop
// vectorises (the positions are clamped to +-1e6, so the blocks are the same as corners_of's).
inline void corners_of_row(const float* __restrict__ x, const float* __restrict__ y, float shift, int64_t n,
                           int32_t* __restrict__ x0, int32_t* __restrict__ y0, float* __restrict__ ax,
                           float* __restrict__ ay) {
  for (int64_t i = 0; i < n; ++i) {
    const float gx = x[i] - shift, gy = y[i] - shift;
    const float cx = std::min(std::max(gx, -1e6f), 1e6f), cy = std::min(std::max(gy, -1e6f), 1e6f);
    int32_t bx = static_cast<int32_t>(cx), by = static_cast<int32_t>(cy);
    bx -= cx < static_cast<float>(bx);
    by -= cy < static_cast<float>(by);
    x0[i] = bx;
    y0[i] = by;
    ax[i] = gx - static_cast<float>(bx);
    ay[i] = gy - static_cast<float>(by);
  }
}

// add(offset, weight) for each of the four pixels of k's block inside an (h, w) grid (offset = row * w +
// column), rows then columns, with its bilinear weight.
template <typename Add>
inline void for_each_corner(const Corners& k, int64_t h, int64_t w, Add add) {
  const int64_t xs[2] = {k.x0, k.x0 + 1}, ys[2] = {k.y0, k.y0 + 1};
  const float wx[2] = {1.0f - k.ax, k.ax}, wy[2] = {1.0f - k.ay, k.ay};
  for (int j = 0; j < 2; ++j) {
    if (ys[j] < 0 || ys[j] >= h) continue;
    for (int i = 0; i < 2; ++i) {
      if (xs[i] < 0 || xs[i] >= w) continue;
      add(ys[j] * w + xs[i], wy[j] * wx[i]);
    }
  }
}

}  // namespace equiperceiver

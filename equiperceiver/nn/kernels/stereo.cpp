// Classical stereo at the photo's resolution (equiperceiver/stereo): the plane-sweep ZNCC cost volume and its
// semi-global aggregation, inference only (no backward). The PyTorch reference is
// equiperceiver/stereo/matching.py (zncc_costs_reference, aggregate_reference); tests/stereo compares them.
// Both ops take and return (H, W, D) volumes: a pixel's D costs are contiguous, as the paths read them.
#include "common.h"
#include "sampling.h"

#include <algorithm>
#include <limits>

namespace equiperceiver {
namespace {

// Window means of K (h, w) images over (2r+1)^2 windows clipped to the image (avg_pool2d with
// count_include_pad=False): window sums along each row, then a sliding sum down the rows (in double), so
// every pass reads memory in order.
template <int K>
void box_means(const float* const* in, float* const* out, std::vector<float>& rows, std::vector<double>& acc,
               int64_t h, int64_t w, int64_t r) {
  std::vector<double> prefix(w + 1);
  for (int k = 0; k < K; ++k) {
    float* hk = rows.data() + k * h * w;
    for (int64_t y = 0; y < h; ++y) {
      const float* row = in[k] + y * w;
      prefix[0] = 0.0;
      for (int64_t x = 0; x < w; ++x) prefix[x + 1] = prefix[x] + row[x];
      float* o = hk + y * w;
      for (int64_t x = 0; x < w; ++x) {
        const int64_t a = std::max<int64_t>(x - r, 0), b = std::min<int64_t>(x + r + 1, w);
        o[x] = static_cast<float>(prefix[b] - prefix[a]);
      }
    }
  }
  std::vector<double> inv_nx(w);
  for (int64_t x = 0; x < w; ++x)
    inv_nx[x] = 1.0 / static_cast<double>(std::min<int64_t>(x + r + 1, w) - std::max<int64_t>(x - r, 0));
  for (int k = 0; k < K; ++k) {
    const float* hk = rows.data() + k * h * w;
    double* a = acc.data();
    std::fill(a, a + w, 0.0);
    for (int64_t y = 0; y < std::min<int64_t>(r, h); ++y)
      for (int64_t x = 0; x < w; ++x) a[x] += hk[y * w + x];
    for (int64_t y = 0; y < h; ++y) {
      if (y + r < h)
        for (int64_t x = 0; x < w; ++x) a[x] += hk[(y + r) * w + x];
      if (y - r - 1 >= 0)
        for (int64_t x = 0; x < w; ++x) a[x] -= hk[(y - r - 1) * w + x];
      const double ny = static_cast<double>(std::min<int64_t>(y + r + 1, h) - std::max<int64_t>(y - r, 0));
      float* o = out[k] + y * w;
      for (int64_t x = 0; x < w; ++x) o[x] = static_cast<float>(a[x] * inv_nx[x] / ny);
    }
  }
}

// grid_sample(bilinear, zeros padding, align_corners=False) of a (hs, ws) image at the block k of a pixel
// position (corners_of(u - 0.5, v - 0.5), pixel centres at +0.5)
inline float bilinear_at(const float* src, int64_t hs, int64_t ws, const Corners& k) {
  const int64_t x0 = k.x0, y0 = k.y0;
  const float ax = k.ax, ay = k.ay;
  if (x0 >= 0 && y0 >= 0 && x0 + 1 < ws && y0 + 1 < hs) {  // inside: the four pixels, no checks
    const float* p = src + y0 * ws + x0;
    const float top = p[0] + ax * (p[1] - p[0]), bottom = p[ws] + ax * (p[ws + 1] - p[ws]);
    return (1.0f - ay) * top + ay * bottom;
  }
  float s = 0.0f;
  for_each_corner(k, hs, ws, [&](int64_t offset, float weight) { s += weight * src[offset]; });
  return s;
}

// The partner pixels (u, v) of one row of reference pixels at depth d (directions m0, m1, m2 and the
// translation t0, t1, t2: pixel = m d + t, homogeneous), and whether the partner sees them (in front, inside
// [0.5, size - 0.5]). A function of its own so that the loop vectorises (no store may alias w).
inline void project_row(const float* __restrict__ m0, const float* __restrict__ m1, const float* __restrict__ m2,
                        float d, float t0, float t1, float t2, float u_max, float v_max, int64_t w,
                        float* __restrict__ pu, float* __restrict__ pv, unsigned char* __restrict__ seen) {
  for (int64_t x = 0; x < w; ++x) {
    const float a = m0[x] * d + t0, b = m1[x] * d + t1, c = m2[x] * d + t2;
    const float cz = std::max(c, 1e-12f);
    const float u = a / cz, v = b / cz;
    pu[x] = u;
    pv[x] = v;
    seen[x] = (c > 1e-9f) & (u >= 0.5f) & (u <= u_max) & (v >= 0.5f) & (v <= v_max);
  }
}

// acc += row, w values.
inline void add_row(float* __restrict__ acc, const float* __restrict__ row, int64_t w) {
  for (int64_t x = 0; x < w; ++x) acc[x] += row[x];
}

// acc = the sums of rows ra..rb-1 of in (rows of w values), in double.
inline void column_sums(const float* in, int64_t ra, int64_t rb, double* __restrict__ acc, int64_t w) {
  std::fill(acc, acc + w, 0.0);
  for (int64_t r = ra; r < rb; ++r) {
    const float* __restrict__ row = in + r * w;
    for (int64_t x = 0; x < w; ++x) acc[x] += row[x];
  }
}

// acc += enter - leave (rows of w values; either may be null: none), in double.
inline void slide_column_sums(const float* __restrict__ enter, const float* __restrict__ leave,
                              double* __restrict__ acc, int64_t w) {
  if (enter != nullptr)
    for (int64_t x = 0; x < w; ++x) acc[x] += enter[x];
  if (leave != nullptr)
    for (int64_t x = 0; x < w; ++x) acc[x] -= leave[x];
}

// Window sums of one row over (2 R + 1) pixels clipped to the row; the interior with a fixed window.
template <int R>
inline void row_sums_fixed(const float* __restrict__ in, float* __restrict__ out, int64_t w) {
  for (int64_t x = 0; x < std::min<int64_t>(R, w); ++x) {
    float acc = 0.0f;
    for (int64_t e = 0; e <= std::min<int64_t>(x + R, w - 1); ++e) acc += in[e];
    out[x] = acc;
  }
  for (int64_t x = R; x < w - R; ++x) {
    float acc = 0.0f;
    for (int e = -R; e <= R; ++e) acc += in[x + e];
    out[x] = acc;
  }
  for (int64_t x = std::max<int64_t>(w - R, R); x < w; ++x) {
    float acc = 0.0f;
    for (int64_t e = std::max<int64_t>(x - R, 0); e < w; ++e) acc += in[e];
    out[x] = acc;
  }
}

inline void row_sums(const float* in, float* out, int64_t w, int64_t rad) {
  switch (rad) {
    case 1: return row_sums_fixed<1>(in, out, w);
    case 2: return row_sums_fixed<2>(in, out, w);
    case 3: return row_sums_fixed<3>(in, out, w);
    case 4: return row_sums_fixed<4>(in, out, w);
    case 5: return row_sums_fixed<5>(in, out, w);
    case 6: return row_sums_fixed<6>(in, out, w);
    case 7: return row_sums_fixed<7>(in, out, w);
    default:
      for (int64_t x = 0; x < w; ++x) {
        const int64_t a = std::max<int64_t>(x - rad, 0), b = std::min<int64_t>(x + rad + 1, w);
        float acc = 0.0f;
        for (int64_t e = a; e < b; ++e) acc += in[e];
        out[x] = acc;
      }
  }
}

}  // namespace

// costs (H, W, D): per reference pixel and plane, the mean of the keep lowest of the partners' costs, each
// (1 - ZNCC) / 2 of window x window patches of ref (H, W) and partner p's image srcs[p] (Hs, Ws) warped onto
// the planes of depth depths (D); a reference pixel at depth d lands at directions[p][:, pixel] * d +
// translations[p] (homogeneous partner pixel coordinates). A partner's cost is 0.5 where it does not see
// the point or either patch has a standard deviation below min_texture. The keep lowest are kept as
// equiperceiver/stereo/matching.py's reference keeps them (a sorted insertion, partner by partner) and
// summed in ascending order, so one partner gives its costs and several the reference's to the bit.
at::Tensor plane_sweep_zncc(const at::Tensor& ref, at::TensorList srcs, at::TensorList directions,
                            at::TensorList translations, const at::Tensor& depths, int64_t window,
                            double min_texture, int64_t keep) {
  const int64_t partners = static_cast<int64_t>(srcs.size());
  TORCH_CHECK(partners >= 1 && static_cast<int64_t>(directions.size()) == partners &&
                  static_cast<int64_t>(translations.size()) == partners,
              "plane_sweep_zncc: expected one or more partners, each with directions and a translation");
  TORCH_CHECK(keep >= 1, "plane_sweep_zncc: expected keep >= 1");
  TORCH_CHECK(ref.dim() == 2 && ref.scalar_type() == at::kFloat, "plane_sweep_zncc: expected a 2-D float32 ref");
  const int64_t h = ref.size(0), w = ref.size(1), n = h * w;
  std::vector<at::Tensor> held;  // contiguous copies, alive while the pointers are used
  std::vector<const float*> sp(partners), mp(partners);
  std::vector<int64_t> hs(partners), ws(partners);
  std::vector<float> t0(partners), t1(partners), t2(partners), u_max(partners), v_max(partners);
  for (int64_t p = 0; p < partners; ++p) {
    TORCH_CHECK(srcs[p].dim() == 2 && srcs[p].scalar_type() == at::kFloat,
                "plane_sweep_zncc: expected 2-D float32 partner images");
    TORCH_CHECK(directions[p].dim() == 2 && directions[p].size(0) == 3 && directions[p].size(1) == n &&
                    directions[p].scalar_type() == at::kFloat,
                "plane_sweep_zncc: expected float32 directions (3, H*W)");
    TORCH_CHECK(translations[p].numel() == 3 && translations[p].scalar_type() == at::kFloat,
                "plane_sweep_zncc: expected float32 translations (3,)");
    held.push_back(srcs[p].contiguous());
    sp[p] = held.back().data_ptr<float>();
    held.push_back(directions[p].contiguous());
    mp[p] = held.back().data_ptr<float>();
    const at::Tensor t = translations[p].contiguous();
    const float* tp = t.data_ptr<float>();
    t0[p] = tp[0], t1[p] = tp[1], t2[p] = tp[2];
    hs[p] = srcs[p].size(0), ws[p] = srcs[p].size(1);
    u_max[p] = static_cast<float>(ws[p]) - 0.5f, v_max[p] = static_cast<float>(hs[p]) - 0.5f;
  }
  TORCH_CHECK(depths.scalar_type() == at::kFloat, "plane_sweep_zncc: expected float32 depths");
  const at::Tensor r = ref.contiguous(), dep = depths.contiguous();
  const int64_t planes = dep.size(0), rad = window / 2, kept = std::min(keep, partners);
  const float* rp = r.data_ptr<float>();
  const float* dp = dep.data_ptr<float>();
  const float tex2 = static_cast<float>(min_texture * min_texture);

  std::vector<float> mu_r(n), var_r(n), sq(n);
  {
    std::vector<float> rows(2 * n);
    std::vector<double> acc(w);
    for (int64_t i = 0; i < n; ++i) sq[i] = rp[i] * rp[i];
    const float* in[2] = {rp, sq.data()};
    float* out[2] = {mu_r.data(), var_r.data()};
    box_means<2>(in, out, rows, acc, h, w, rad);
    for (int64_t i = 0; i < n; ++i) var_r[i] = std::max(var_r[i] - mu_r[i] * mu_r[i], 0.0f);
  }
  at::Tensor out = at::empty({h, w, planes}, ref.options());
  float* op = out.data_ptr<float>();
  // inverse window pixel counts along a row (windows clipped to the image, as count_include_pad=False)
  std::vector<float> inv_nx(w);
  for (int64_t x = 0; x < w; ++x)
    inv_nx[x] = 1.0f / static_cast<float>(std::min<int64_t>(x + rad + 1, w) - std::max<int64_t>(x - rad, 0));
  // Tiles of rows, each with every plane: the warped rows a tile needs are its own plus rad on each side.
  // Its costs are kept for a block of planes at a time (block, plane-major), then written out a pixel's
  // block at a time into the plane-minor volume.
  const int64_t tile = 32, tiles = (h + tile - 1) / tile, block = 8;
  at::parallel_for(0, tiles, 1, [&](int64_t begin, int64_t end) {
    const int64_t rows_max = tile + 2 * rad, stride = 3 * rows_max * w;
    // per partner: warped, warped^2, warped * ref (3, rows, w), their window sums along each row, the
    // running window sums down the columns (3, w; double, so sliding adds no drift), and which of the
    // tile's pixels it sees
    std::vector<float> warped(partners * stride), sums(partners * stride);
    std::vector<double> columns(partners * 3 * w);
    std::vector<unsigned char> seen(partners * tile * w);
    std::vector<unsigned char> halo(w);
    std::vector<float> col(3 * w), us(w), vs(w);
    std::vector<int32_t> ix(w), iy(w);
    std::vector<float> fx(w), fy(w), cost_row(w), lowest(kept * w), costs(tile * block * w);
    for (int64_t t = begin; t < end; ++t) {
      const int64_t y0 = t * tile, y1 = std::min(y0 + tile, h);
      const int64_t ya = std::max<int64_t>(y0 - rad, 0), yb = std::min(y1 + rad, h), rows = yb - ya;
      const int64_t m = rows * w;
      for (int64_t k = 0; k < planes; ++k) {
        const float d = dp[k];
        for (int64_t p = 0; p < partners; ++p) {
          float* wv = warped.data() + p * stride;
          for (int64_t y = ya; y < yb; ++y) {
            const float* __restrict__ m0 = mp[p] + y * w;
            const float* __restrict__ m1 = mp[p] + n + y * w;
            const float* __restrict__ m2 = mp[p] + 2 * n + y * w;
            float *pu = us.data(), *pv = vs.data();
            // where the tile's rows are seen (the halo rows' is not needed)
            unsigned char* ps = y >= y0 && y < y1 ? seen.data() + (p * tile + y - y0) * w : halo.data();
            project_row(m0, m1, m2, d, t0[p], t1[p], t2[p], u_max[p], v_max[p], w, pu, pv, ps);
            corners_of_row(pu, pv, 0.5f, w, ix.data(), iy.data(), fx.data(), fy.data());  // their 2x2 blocks
            const int32_t *px0 = ix.data(), *py0 = iy.data();
            const float *pax = fx.data(), *pay = fy.data();
            const int64_t j = (y - ya) * w;
            const float* rr = rp + y * w;
            for (int64_t x = 0; x < w; ++x) {
              const float s = bilinear_at(sp[p], hs[p], ws[p], Corners{px0[x], py0[x], pax[x], pay[x]});
              wv[j + x] = s;
              wv[m + j + x] = s * s;
              wv[2 * m + j + x] = s * rr[x];
            }
          }
          float* sv = sums.data() + p * stride;
          for (int64_t r = 0; r < 3 * rows; ++r) row_sums(wv + r * w, sv + r * w, w, rad);
        }
        for (int64_t y = y0; y < y1; ++y) {
          const int64_t ra = std::max<int64_t>(y - rad, 0) - ya, rb = std::min<int64_t>(y + rad + 1, h) - ya;
          const float inv_ny = 1.0f / static_cast<float>(rb - ra);
          const float* mr = mu_r.data() + y * w;
          const float* vr = var_r.data() + y * w;
          int64_t count = 0;  // levels of lowest filled (ascending per pixel)
          for (int64_t p = 0; p < partners; ++p) {
            const float* sv = sums.data() + p * stride;
            double* cp = columns.data() + p * 3 * w;
            for (int64_t c = 0; c < 3; ++c) {  // the window's rows ra..rb-1: all of them, or one in, one out
              const float* in = sv + c * m;
              if (y == y0) {
                column_sums(in, ra, rb, cp + c * w, w);
              } else {
                const float* enter = y + rad < h ? in + (rb - 1) * w : nullptr;
                const float* leave = y - rad - 1 >= 0 ? in + (ra - 1) * w : nullptr;
                slide_column_sums(enter, leave, cp + c * w, w);
              }
              float* __restrict__ cc = col.data() + c * w;
              const double* __restrict__ cd = cp + c * w;
              for (int64_t x = 0; x < w; ++x) cc[x] = static_cast<float>(cd[x]);
            }
            const float* __restrict__ c0 = col.data();
            const float* __restrict__ c1 = c0 + w;
            const float* __restrict__ c2 = c1 + w;
            const unsigned char* sn = seen.data() + (p * tile + (y - y0)) * w;
            float* __restrict__ cr = cost_row.data();
            for (int64_t x = 0; x < w; ++x) {  // the partner's costs of the row (vectorised)
              const float scale = inv_nx[x] * inv_ny;
              const float mu_w = c0[x] * scale, m2 = c1[x] * scale, mc = c2[x] * scale;
              const float var_w = std::max(m2 - mu_w * mu_w, 0.0f);
              const float cov = mc - mu_w * mr[x];
              const float zncc = cov / std::sqrt(vr[x] * var_w + 1e-12f);
              const float cost = std::min(std::max((1.0f - zncc) * 0.5f, 0.0f), 1.0f);
              const bool ok = (sn[x] != 0) & (vr[x] > tex2) & (var_w > tex2);
              cr[x] = ok ? cost : 0.5f;
            }
            for (int64_t level = 0; level < count; ++level) {  // each level keeps the lower, passes on the higher
              float* __restrict__ lv = lowest.data() + level * w;
              for (int64_t x = 0; x < w; ++x) {
                const float higher = std::max(lv[x], cr[x]);
                lv[x] = std::min(lv[x], cr[x]);
                cr[x] = higher;
              }
            }
            if (count < kept) std::copy(cr, cr + w, lowest.data() + (count++) * w);
          }
          float* __restrict__ total = lowest.data();
          for (int64_t level = 1; level < count; ++level) add_row(total, lowest.data() + level * w, w);
          if (count > 1) {
            const float c = static_cast<float>(count);
            for (int64_t x = 0; x < w; ++x) total[x] /= c;
          }
          std::copy(total, total + w, costs.data() + ((y - y0) * block + k % block) * w);
        }
        if (k % block == block - 1 || k == planes - 1) {  // the block's planes into the plane-minor volume
          const int64_t first = k - k % block, count = k % block + 1;
          for (int64_t y = y0; y < y1; ++y) {
            const float* c = costs.data() + (y - y0) * block * w;
            float* o = op + y * w * planes + first;
            for (int64_t x = 0; x < w; ++x)
              for (int64_t j = 0; j < count; ++j) o[x * planes + j] = c[j * w + x];
          }
        }
      }
    }
  });
  return out;
}

namespace {

// The smallest of n values, in four running minima (so the loop vectorises).
inline float min_of(const float* __restrict__ x, int64_t n) {
  const float inf = std::numeric_limits<float>::infinity();
  float m[4] = {inf, inf, inf, inf};
  int64_t d = 0;
  for (; d + 4 <= n; d += 4)
    for (int j = 0; j < 4; ++j) m[j] = x[d + j] < m[j] ? x[d + j] : m[j];
  for (; d < n; ++d) m[0] = x[d] < m[0] ? x[d] : m[0];
  return std::min(std::min(m[0], m[1]), std::min(m[2], m[3]));
}

// One semi-global path over `length` pixels at `stride` (in pixels) from `first`, added to `total`. prev and
// cur hold planes + 2 values: the path costs with +inf on either side, so every plane has two neighbours.
void path(const float* costs, float* total, int64_t first, int64_t stride, int64_t length, int64_t planes,
          float p1, float p2, std::vector<float>& prev_buf, std::vector<float>& cur_buf) {
  const float inf = std::numeric_limits<float>::infinity();
  prev_buf[0] = prev_buf[planes + 1] = cur_buf[0] = cur_buf[planes + 1] = inf;
  for (int64_t step = 0; step < length; ++step) {
    const int64_t pixel = first + step * stride;
    const float* __restrict__ c = costs + pixel * planes;
    float* __restrict__ cur = cur_buf.data() + 1;
    const float* __restrict__ prev = prev_buf.data() + 1;
    if (step == 0) {
      for (int64_t d = 0; d < planes; ++d) cur[d] = c[d];
    } else {
      const float best = min_of(prev, planes), jump = best + p2;
      for (int64_t d = 0; d < planes; ++d) {
        const float near = std::min(prev[d - 1], prev[d + 1]) + p1;
        const float m = std::min(std::min(prev[d], near), jump);
        cur[d] = (c[d] + m) - best;
      }
    }
    float* __restrict__ tot = total + pixel * planes;
    for (int64_t d = 0; d < planes; ++d) tot[d] += cur[d];
    std::swap(prev_buf, cur_buf);
  }
}

}  // namespace

// The sum of 4 semi-global paths (down + up, then right + left, as the reference adds them) of costs
// (H, W, D): a change of one plane between neighbours costs p1, a larger one p2.
at::Tensor sgm_aggregate(const at::Tensor& costs, double p1, double p2) {
  TORCH_CHECK(costs.dim() == 3 && costs.scalar_type() == at::kFloat,
              "sgm_aggregate: expected float32 costs (H, W, D)");
  const at::Tensor c = costs.contiguous();
  const int64_t h = c.size(0), w = c.size(1), planes = c.size(2);
  at::Tensor rows = at::zeros({h, w, planes}, c.options());
  at::Tensor cols = at::zeros({h, w, planes}, c.options());
  const float* cp = c.data_ptr<float>();
  float* rp = rows.data_ptr<float>();
  float* kp = cols.data_ptr<float>();
  const float a = static_cast<float>(p1), b = static_cast<float>(p2);
  at::parallel_for(0, w, 1, [&](int64_t begin, int64_t end) {  // down and up each column
    std::vector<float> prev(planes + 2), cur(planes + 2);
    for (int64_t x = begin; x < end; ++x) {
      path(cp, rp, x, w, h, planes, a, b, prev, cur);
      path(cp, rp, (h - 1) * w + x, -w, h, planes, a, b, prev, cur);
    }
  });
  at::parallel_for(0, h, 1, [&](int64_t begin, int64_t end) {  // right and left each row
    std::vector<float> prev(planes + 2), cur(planes + 2);
    for (int64_t y = begin; y < end; ++y) {
      path(cp, kp, y * w, 1, w, planes, a, b, prev, cur);
      path(cp, kp, y * w + w - 1, -1, w, planes, a, b, prev, cur);
    }
  });
  rows += cols;
  return rows;
}

// The best plane of each pixel of total (H, W, D), refined by the vertex of the parabola through its
// neighbours' costs (uniform in inverse depth: inverse (D,) the planes' inverse depths; its curvature taken as
// at least min_curvature, so a flat minimum's vertex does not swing with rounding), and the ratio of the
// best cost to the best cost more than one plane away (1 when there is none). Returns depth (H, W) and that
// ratio (H, W).
std::tuple<at::Tensor, at::Tensor> sgm_winner(const at::Tensor& total, const at::Tensor& inverse,
                                              double min_curvature) {
  TORCH_CHECK(total.dim() == 3 && total.scalar_type() == at::kFloat && inverse.scalar_type() == at::kFloat,
              "sgm_winner: expected float32 total (H, W, D) and inverse (D,)");
  const at::Tensor t = total.contiguous(), inv = inverse.contiguous();
  const int64_t h = t.size(0), w = t.size(1), planes = t.size(2), n = h * w;
  at::Tensor depth = at::empty({h, w}, t.options()), unique = at::empty({h, w}, t.options());
  const float* tp = t.data_ptr<float>();
  const float* ip = inv.data_ptr<float>();
  float* dp = depth.data_ptr<float>();
  float* up = unique.data_ptr<float>();
  const float step = (ip[planes - 1] - ip[0]) / static_cast<float>(std::max<int64_t>(planes - 1, 1));
  at::parallel_for(0, n, 4096, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const float* c = tp + i * planes;
      int64_t k = 0;
      for (int64_t d = 1; d < planes; ++d)
        if (c[d] < c[k]) k = d;
      const float best = c[k];
      float offset = 0.0f;
      if (k > 0 && k < planes - 1) {
        const float c0 = c[k - 1], c2 = c[k + 1];
        const float denom = std::max(c0 - 2 * best + c2, static_cast<float>(min_curvature));
        offset = std::min(std::max(0.5f * (c0 - c2) / denom, -0.5f), 0.5f);
      }
      float second = std::numeric_limits<float>::infinity();
      for (int64_t d = 0; d < planes; ++d)
        if (d < k - 1 || d > k + 1) second = std::min(second, c[d]);
      dp[i] = 1.0f / (ip[k] + offset * step);
      up[i] = second > 0.0f && second < std::numeric_limits<float>::infinity() ? best / second : 1.0f;
    }
  });
  return {depth, unique};
}

}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("plane_sweep_zncc", &equiperceiver::plane_sweep_zncc);
  m.impl("sgm_aggregate", &equiperceiver::sgm_aggregate);
  m.impl("sgm_winner", &equiperceiver::sgm_winner);
}

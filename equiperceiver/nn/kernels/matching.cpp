// The model's plane-sweep matching costs at the query rays (equiperceiver/model/matching.py,
// PlaneSweepCost._costs is the PyTorch reference), inference only (no backward): per ray and depth the point
// is projected into every input view, the unit features are sampled there (bilinear, zeros outside, as
// grid_sample with align_corners=False) and their pairwise dot products over the pairs' visibility products
// (each view's bilinear weight on its map, so the costs fade out continuously at the image border) are the
// cost. One pass over the rays, nothing of the (B, V, C, Q, K) samples the reference materialises.
#include "common.h"
#include "sampling.h"

#include <algorithm>

namespace equiperceiver {
namespace {

// The bilinear sample of channel-last features (hf, wf, C) at feature-pixel position (x, y) (pixel centres at
// integers, as grid_sample after unnormalising), added into out (C), zeros outside.
inline void sample_channels(const float* feats, int64_t hf, int64_t wf, int64_t c, float x, float y,
                            float* out) {
  for_each_corner(corners_of(x, y), hf, wf, [&](int64_t offset, float weight) {
    const float* p = feats + offset * c;
    for (int64_t ch = 0; ch < c; ++ch) out[ch] += weight * p[ch];
  });
}

}  // namespace

// features (B, V, hf, wf, C) channel-last unit features; intrinsics (B, V, 3, 3); cam_from_world
// (B, V, 4, 4); origins, directions (B, Q, 3); depths (K) -> (B, Q, 2K): K costs, then K fractions of the
// views that see each point. image_height/width: the pixel size the intrinsics are of.
at::Tensor plane_sweep_features(const at::Tensor& features, const at::Tensor& intrinsics,
                                const at::Tensor& cam_from_world, const at::Tensor& origins,
                                const at::Tensor& directions, const at::Tensor& depths, int64_t image_height,
                                int64_t image_width) {
  TORCH_CHECK(features.dim() == 5, "plane_sweep_features: expected features (B, V, h, w, C)");
  for (const at::Tensor* x : {&features, &intrinsics, &cam_from_world, &origins, &directions, &depths})
    TORCH_CHECK(x->scalar_type() == at::kFloat, "plane_sweep_features: expected float32 inputs");
  const int64_t b = features.size(0), v = features.size(1), hf = features.size(2), wf = features.size(3),
                c = features.size(4), q = origins.size(1), k = depths.size(0);
  TORCH_CHECK(origins.dim() == 3 && origins.size(0) == b && origins.size(2) == 3 &&
                  directions.sizes() == origins.sizes(),
              "plane_sweep_features: expected origins and directions (B, Q, 3)");
  TORCH_CHECK(intrinsics.dim() == 4 && intrinsics.size(0) == b && intrinsics.size(1) == v &&
                  cam_from_world.dim() == 4 && cam_from_world.size(0) == b && cam_from_world.size(1) == v,
              "plane_sweep_features: expected intrinsics (B, V, 3, 3) and cam_from_world (B, V, 4, 4)");
  const at::Tensor f = features.contiguous(), kk = intrinsics.contiguous(), pose = cam_from_world.contiguous();
  const at::Tensor o = origins.contiguous(), d = directions.contiguous(), dep = depths.contiguous();
  const float* fp = f.data_ptr<float>();
  const float* kp = kk.data_ptr<float>();
  const float* pp = pose.data_ptr<float>();
  const float* op = o.data_ptr<float>();
  const float* dp = d.data_ptr<float>();
  const float* tp = dep.data_ptr<float>();
  at::Tensor out = at::empty({b, q, 2 * k}, origins.options());
  float* outp = out.data_ptr<float>();
  const float sx = 2.0f / static_cast<float>(image_width), sy = 2.0f / static_cast<float>(image_height);
  const float inv_v = 1.0f / static_cast<float>(v);
  at::parallel_for(0, b * q, 64, [&](int64_t begin, int64_t end) {
    std::vector<float> samples(v * c);
    std::vector<float> seen(v);
    for (int64_t row = begin; row < end; ++row) {
      const int64_t bi = row / q;
      const float* orig = op + row * 3;
      const float* dir = dp + row * 3;
      float* res = outp + row * 2 * k;
      for (int64_t h = 0; h < k; ++h) {
        const float t = tp[h];
        const float px = orig[0] + t * dir[0], py = orig[1] + t * dir[1], pz = orig[2] + t * dir[2];
        std::fill(samples.begin(), samples.end(), 0.0f);
        float count = 0.0f;
        for (int64_t vi = 0; vi < v; ++vi) {
          seen[vi] = 0.0f;
          const float* rt = pp + (bi * v + vi) * 16;  // row-major 4x4
          const float* km = kp + (bi * v + vi) * 9;
          const float cx = px * rt[0] + py * rt[1] + pz * rt[2] + rt[3];
          const float cy = px * rt[4] + py * rt[5] + pz * rt[6] + rt[7];
          const float cz = px * rt[8] + py * rt[9] + pz * rt[10] + rt[11];
          if (!(cz > 1e-6f)) continue;
          const float u = cx * km[0] + cy * km[1] + cz * km[2];
          const float w = cx * km[3] + cy * km[4] + cz * km[5];
          const float gx = u / cz * sx - 1.0f, gy = w / cz * sy - 1.0f;
          // grid_sample's unnormalisation (align_corners=False): ((g + 1) * size - 1) / 2
          const float x = ((gx + 1.0f) * static_cast<float>(wf) - 1.0f) * 0.5f;
          const float y = ((gy + 1.0f) * static_cast<float>(hf) - 1.0f) * 0.5f;
          // the bilinear weight on the map (model/matching.py, visibility)
          const float ax = std::min(std::max(std::min(x + 1.0f, static_cast<float>(wf) - x), 0.0f), 1.0f);
          const float ay = std::min(std::max(std::min(y + 1.0f, static_cast<float>(hf) - y), 0.0f), 1.0f);
          seen[vi] = ax * ay;
          if (!(seen[vi] > 0.0f)) continue;
          count += seen[vi];
          sample_channels(fp + (bi * v + vi) * hf * wf * c, hf, wf, c, x, y, samples.data() + vi * c);
        }
        float dots = 0.0f, weight = 0.0f;
        for (int64_t i = 0; i < v; ++i) {
          if (!(seen[i] > 0.0f)) continue;
          for (int64_t j = i + 1; j < v; ++j) {
            if (!(seen[j] > 0.0f)) continue;
            const float* a = samples.data() + i * c;
            const float* s = samples.data() + j * c;
            float acc = 0.0f;
            for (int64_t ch = 0; ch < c; ++ch) acc += a[ch] * s[ch];
            dots += acc;
            weight += seen[i] * seen[j];
          }
        }
        res[h] = dots / std::max(weight, 1.0f);
        res[k + h] = count * inv_v;
      }
    }
  });
  return out;
}

}  // namespace equiperceiver

TORCH_LIBRARY_IMPL(equiperceiver, CPU, m) {
  m.impl("plane_sweep_features", &equiperceiver::plane_sweep_features);
}

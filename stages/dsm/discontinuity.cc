// Disparity clean-up at height discontinuities (discontinuity.h).
#include "stages/dsm/discontinuity.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace sat2dsm::stages::dsm {

void RemoveFatteningBand(core::Raster<float>& disparity, const FatteningOptions& o) {
  if (o.band <= 0 || disparity.empty()) return;
  const int64_t w = disparity.width(), h = disparity.height();
  const float sign = o.higher_is_larger ? 1.0f : -1.0f;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<int64_t> valid;  // x of the valid pixels of the row, before any removal
  std::vector<uint8_t> drop(static_cast<size_t>(w));
  for (int64_t y = 0; y < h; ++y) {
    float* row = disparity.row(y);
    valid.clear();
    for (int64_t x = 0; x < w; ++x)
      if (std::isfinite(row[x])) valid.push_back(x);
    std::fill(drop.begin(), drop.end(), 0);
    for (size_t i = 1; i < valid.size(); ++i) {
      const int64_t a = valid[i - 1], b = valid[i];
      if (b - a - 1 > o.max_gap) continue;
      const float up = sign * (row[b] - row[a]);  // > 0: b is the higher side
      if (std::abs(up) <= o.step_px) continue;
      const bool high_right = up > 0;
      // The right view's occlusions lie on the left of a higher surface (when higher means
      // larger disparities): its left end is the one fattened over them.
      if (o.occluded_side_only && high_right != o.higher_is_larger) continue;
      if (high_right) {
        for (size_t j = i; j < valid.size() && valid[j] < b + o.band; ++j) drop[valid[j]] = 1;
      } else {
        for (size_t j = i; j-- > 0 && valid[j] > a - o.band;) drop[valid[j]] = 1;
      }
    }
    for (int64_t x = 0; x < w; ++x)
      if (drop[x]) row[x] = nan;
  }
}

void RemoveSteepDisparities(core::Raster<float>& disparity, int radius, float max_slope_px) {
  if (radius <= 0 || disparity.empty()) return;
  const int64_t w = disparity.width(), h = disparity.height();
  const core::Raster<float> in = disparity;
  auto at = [&](int64_t x, int64_t y) {
    return x < 0 || y < 0 || x >= w || y >= h ? std::numeric_limits<float>::quiet_NaN() : in(x, y);
  };
  const float limit = max_slope_px * 2.0f * static_cast<float>(radius);
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      if (!std::isfinite(in(x, y))) continue;
      const float dx = at(x + radius, y) - at(x - radius, y);
      const float dy = at(x, y + radius) - at(x, y - radius);
      if (std::abs(dx) > limit || std::abs(dy) > limit)  // NaN compares false
        disparity(x, y) = std::numeric_limits<float>::quiet_NaN();
    }
}

namespace {

// Extremes of the valid disparities in the (2 radius + 1)^2 square around every pixel (separable:
// rows, then columns); +inf / -inf where the square holds none.
void LocalExtremes(const core::Raster<float>& disparity, int radius, std::vector<float>& lo,
                   std::vector<float>& hi) {
  const int64_t w = disparity.width(), h = disparity.height();
  const float inf = std::numeric_limits<float>::infinity();
  std::vector<float> lo_row(static_cast<size_t>(w * h)), hi_row(lo_row.size());
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      float l = inf, u = -inf;
      for (int64_t k = std::max<int64_t>(0, x - radius); k <= std::min(w - 1, x + radius); ++k) {
        const float d = disparity(k, y);
        if (!std::isfinite(d)) continue;
        l = std::min(l, d);
        u = std::max(u, d);
      }
      lo_row[y * w + x] = l;
      hi_row[y * w + x] = u;
    }
  lo.assign(lo_row.size(), inf);
  hi.assign(lo_row.size(), -inf);
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x)
      for (int64_t k = std::max<int64_t>(0, y - radius); k <= std::min(h - 1, y + radius); ++k) {
        lo[y * w + x] = std::min(lo[y * w + x], lo_row[k * w + x]);
        hi[y * w + x] = std::max(hi[y * w + x], hi_row[k * w + x]);
      }
}

}  // namespace

void RemoveRamps(core::Raster<float>& disparity, int radius, float step_px, float tolerance_px) {
  if (radius <= 0 || disparity.empty()) return;
  std::vector<float> lo, hi;
  LocalExtremes(disparity, radius, lo, hi);
  for (size_t i = 0; i < disparity.size(); ++i) {
    float& d = disparity.data()[i];
    if (std::isfinite(d) && hi[i] - lo[i] > step_px && d - lo[i] > tolerance_px &&
        hi[i] - d > tolerance_px)
      d = std::numeric_limits<float>::quiet_NaN();
  }
}

void RemoveUnconfident(core::Raster<float>& disparity, const core::Raster<float>& confidence,
                       float min_confidence, int radius, float step_px) {
  if (!(min_confidence > 0) || disparity.empty()) return;
  std::vector<float> lo, hi;
  if (radius > 0) LocalExtremes(disparity, radius, lo, hi);
  for (size_t i = 0; i < disparity.size(); ++i)
    if (confidence.data()[i] < min_confidence && (radius <= 0 || hi[i] - lo[i] > step_px))
      disparity.data()[i] = std::numeric_limits<float>::quiet_NaN();
}

void GuidedMedian(core::Raster<float>& disparity, const core::Raster<float>& guide, int radius,
                  float sigma_grey) {
  if (radius <= 0 || disparity.empty()) return;
  const core::Window& dw = disparity.window();
  const core::Window& gw = guide.window();
  const core::Raster<float> in = disparity;
  const int64_t w = dw.width, h = dw.height;
  std::vector<float> spatial;
  for (int dy = -radius; dy <= radius; ++dy)
    for (int dx = -radius; dx <= radius; ++dx)
      spatial.push_back(std::exp(-0.5f * static_cast<float>(dx * dx + dy * dy) /
                                 static_cast<float>(radius * radius)));
  auto grey = [&](int64_t x, int64_t y) {  // x, y in the disparity raster
    const int64_t gx = x + dw.x0 - gw.x0, gy = y + dw.y0 - gw.y0;
    return gx < 0 || gy < 0 || gx >= gw.width || gy >= gw.height ? 0.0f : guide(gx, gy);
  };
  const float inv = 1.0f / (sigma_grey * sigma_grey);
  std::vector<std::pair<float, float>> samples;  // disparity, weight
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      if (!std::isfinite(in(x, y))) continue;
      const float g0 = grey(x, y);
      samples.clear();
      float total = 0;
      int k = 0;
      for (int dy = -radius; dy <= radius; ++dy)
        for (int dx = -radius; dx <= radius; ++dx, ++k) {
          const int64_t qx = x + dx, qy = y + dy;
          if (qx < 0 || qy < 0 || qx >= w || qy >= h) continue;
          const float d = in(qx, qy);
          if (!std::isfinite(d)) continue;
          const float dg = grey(qx, qy) - g0;
          const float wt = spatial[k] * std::exp(-0.5f * dg * dg * inv);
          samples.emplace_back(d, wt);
          total += wt;
        }
      std::sort(samples.begin(), samples.end());
      float acc = 0;
      for (const auto& [d, wt] : samples) {
        acc += wt;
        if (acc >= 0.5f * total) {
          disparity(x, y) = d;
          break;
        }
      }
    }
}

}  // namespace sat2dsm::stages::dsm

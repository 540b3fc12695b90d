// The adaptive median kernel: the window cells are packed once per call (finite heights first,
// padded by the radius so no cell needs a bounds check), the spatial term is folded into a
// per-offset threshold on the squared guide difference, and the median runs on a reused buffer.
#include "stages/fusion/adaptive_median.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "stages/fusion/fusion.h"

namespace sat2dsm::stages::fusion {

namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();
constexpr int kMaxRadius = 10;  // cells: 441 window cells, K x 441 candidates at most

// One window offset that can be in AW: its index step in the packed grid, its spatial term of
// eq. 2 and the band of squared guide differences (c2) inside which the threshold test is
// ambiguous in floating point and eq. 2 is evaluated with exp as written.
struct Offset {
  int64_t step = 0;
  double spatial = 0;  // |x - x0|^2 / (2 sigma_s^2)
  double below = 0;    // c2 < below: in AW
  double above = 0;    // c2 > above (or NaN): not in AW
};

// Per-thread buffers, kept across calls (tiling::Scratch).
struct Buffers {
  size_t stride = 8;           // floats per packed cell: K rounded up to a multiple of 8
  std::vector<uint8_t> count;  // finite heights per packed cell
  std::vector<float> heights;  // `stride` per packed cell, the finite ones first
  std::vector<double> guide;   // C per packed cell (double: eq. 2's arithmetic), NaN outside L
  std::vector<float> candidates;
  std::vector<Offset> offsets;
};
const char kScratchOwner = 0;

// Offsets of the (2r+1)^2 window whose spatial term alone does not already exclude them, centre
// first. W > gamma <=> c2 < 2 sigma_c^2 (-ln gamma - spatial); the ambiguity band (1e-9 of the
// terms, in c2 units) is far wider than the rounding of either form.
void MakeOffsets(const AdaptiveMedianOptions& o, int64_t stride, std::vector<Offset>& out) {
  out.clear();
  const double two_c2 = 2 * o.sigma_c * o.sigma_c, budget = -std::log(o.gamma);
  const int r = o.radius;
  out.push_back({0, 0, 0, 0});  // x0: always in AW, never tested
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      if (dx == 0 && dy == 0) continue;
      Offset f;
      f.step = dy * stride + dx;
      f.spatial = static_cast<double>(dx * dx + dy * dy) / (2 * o.sigma_s * o.sigma_s);
      const double threshold = two_c2 * (budget - f.spatial);
      const double band = 1e-9 * two_c2 * std::max({1.0, f.spatial, std::fabs(budget)});
      if (threshold + band < 0) continue;  // exp(-spatial) <= gamma: never in AW
      f.below = threshold - band;
      f.above = threshold + band;
      out.push_back(f);
    }
}

// Packs the heights and the guide of `region` (L's cells; outside L: no heights, NaN guide).
void Pack(std::span<const core::Raster<float>> layers, std::span<const core::Raster<float>> guide,
          const core::Window& region, Buffers& b) {
  const size_t k_layers = layers.size(), c_bands = guide.size();
  const size_t cells = static_cast<size_t>(region.area());
  b.stride = (k_layers + 7) / 8 * 8;
  b.count.assign(cells, 0);
  // Slots past a cell's count are copied but never counted: no need to clear them.
  if (b.heights.size() < cells * b.stride) b.heights.resize(cells * b.stride);
  b.guide.assign(cells * c_bands, std::numeric_limits<double>::quiet_NaN());
  const core::Window& l = layers[0].window();
  const core::Window inside = region.Intersect(l);
  for (int64_t y = inside.y0; y < inside.y1(); ++y)
    for (int64_t x = inside.x0; x < inside.x1(); ++x) {
      const size_t j = static_cast<size_t>((y - region.y0) * region.width + (x - region.x0));
      const int64_t lx = x - l.x0, ly = y - l.y0;
      float* h = &b.heights[j * b.stride];
      uint8_t n = 0;
      for (size_t k = 0; k < k_layers; ++k) {
        const float v = layers[k](lx, ly);
        if (std::isfinite(v)) h[n++] = v;
      }
      b.count[j] = n;
      for (size_t c = 0; c < c_bands; ++c) b.guide[j * c_bands + c] = guide[c](lx, ly);
    }
}

// What FuseRows reads: the options, the packed buffers and their layout.
struct Kernel {
  const AdaptiveMedianOptions& o;
  Buffers& b;
  int64_t region_width;  // packed cells per row (the output window grown by the radius)
  size_t bands;
};

// Squared guide difference between packed cells a and b, summed over the bands in order.
template <int kBands>
double GuideDistance2(const double* a, const double* b, size_t bands) {
  const size_t c_bands = kBands > 0 ? static_cast<size_t>(kBands) : bands;
  double c2 = 0;
  for (size_t c = 0; c < c_bands; ++c) {
    const double d = a[c] - b[c];
    c2 += d * d;
  }
  return c2;
}

// The height guard (AdaptiveMedianOptions::height_guard_m): keeps, in place, the candidates within
// `guard` metres of the median of the first `own` ones (x0's heights; MedianOf reorders them
// among themselves, which changes neither that median nor the candidates' median after);
// returns how many are kept. None that close (two own heights farther apart than twice the
// guard, and nothing between them): nothing was moved, and all n are kept, the unguarded AW.
size_t GuardHeights(double guard, size_t own, size_t n, float* cand) {
  const double m0 = MedianOf(std::span<float>(cand, own));
  size_t kept = 0;
  for (size_t i = 0; i < n; ++i)
    if (std::abs(cand[i] - m0) <= guard) cand[kept++] = cand[i];
  return kept == 0 ? n : kept;
}

// The output window, row by row. kBands: the guide's band count when known at compile time
// (1, 3), else 0.
template <int kBands>
void FuseRows(const Kernel& k, core::Raster<float>& out, core::Raster<float>* count) {
  const AdaptiveMedianOptions& o = k.o;
  Buffers& b = k.b;
  const core::Window& w = out.window();
  const int64_t stride = static_cast<int64_t>(b.stride), bands = static_cast<int64_t>(k.bands);
  // `stride` slack: every window cell copies all its slots (whole 32-byte blocks, no branch) and
  // advances by its finite count only when it is in AW.
  b.candidates.resize(b.stride * (b.offsets.size() + 1));
  const double two_c2 = 2 * o.sigma_c * o.sigma_c;
  const float* heights = b.heights.data();
  const uint8_t* counts = b.count.data();
  const double* g = b.guide.data();
  float* cand = b.candidates.data();
  const std::span<const Offset> around = std::span<const Offset>(b.offsets).subspan(1);
  for (int64_t y = 0; y < w.height; ++y) {
    float* dst = out.row(y);
    float* cnt = count ? count->row(y) : nullptr;
    float hint = kNan;  // the previous cell's height: a good first pivot for the median
    for (int64_t x = 0; x < w.width; ++x) {
      const int64_t j0 = (y + o.radius) * k.region_width + (x + o.radius);
      if (cnt) cnt[x] = counts[j0];
      std::copy_n(heights + j0 * stride, stride, cand);
      size_t n = counts[j0];  // x0 is always in AW
      const double* g0 = g + j0 * bands;
      bool centre_guide = true;
      for (int64_t c = 0; c < bands; ++c) centre_guide = centre_guide && !std::isnan(g0[c]);
      // No guide at x0: AW = {x0}, the plain per-cell median.
      for (const Offset& f : centre_guide ? around : std::span<const Offset>()) {
        const int64_t j = j0 + f.step;
        const double c2 = GuideDistance2<kBands>(g + j * bands, g0, k.bands);
        bool in = c2 < f.below;
        // Within the rounding band of the threshold: eq. 2 as written (NaN guide: out).
        if (!in && c2 <= f.above) [[unlikely]]
          in = std::exp(-f.spatial - c2 / two_c2) > o.gamma;
        std::copy_n(heights + j * stride, stride, cand + n);
        n += in ? counts[j] : 0;
      }
      if (o.height_guard_m > 0 && counts[j0] >= 2)
        n = GuardHeights(o.height_guard_m, counts[j0], n, cand);
      const float z =
          static_cast<int>(n) >= o.min_count ? MedianOf(std::span<float>(cand, n), hint) : kNan;
      dst[x] = z;
      hint = z;
    }
  }
}

void CheckWindows(std::span<const core::Raster<float>> layers,
                  std::span<const core::Raster<float>> guide, const core::Raster<float>& out,
                  const core::Raster<float>* count) {
  if (layers.empty() || layers.size() > 255 || guide.empty())
    throw core::Error("internal: AdaptiveMedian needs 1 to 255 layers and >= 1 guide band (got " +
                      std::to_string(layers.size()) + " and " + std::to_string(guide.size()) + ")");
  const core::Window& l = layers[0].window();
  for (const auto& r : layers)
    if (r.window() != l) throw core::Error("internal: AdaptiveMedian layers on different windows");
  for (const auto& r : guide)
    if (r.window() != l)
      throw core::Error("internal: AdaptiveMedian guide not on the layers' window");
  if (!l.Contains(out.window()))
    throw core::Error("internal: AdaptiveMedian output window outside the layers' window");
  if (count != nullptr && count->window() != out.window())
    throw core::Error("internal: AdaptiveMedian count not on the output window");
}

}  // namespace

core::Status AdaptiveMedianOptions::Validate() const {
  if (radius < 0 || radius > kMaxRadius)
    return core::Status::Failure("--fusion-radius " + std::to_string(radius) +
                                 ": give a window half side from 0 to " +
                                 std::to_string(kMaxRadius) + " cells");
  if (!(sigma_s > 0) || !std::isfinite(sigma_s))
    return core::Status::Failure(
        fmt::format("--sigma-s {:g}: give a spatial sigma > 0 (cells)", sigma_s));
  if (!(sigma_c > 0) || !std::isfinite(sigma_c))
    return core::Status::Failure(fmt::format(
        "--sigma-c {:g}: give an intensity sigma > 0 (guide units, 0..255 scale)", sigma_c));
  if (!(gamma > 0) || !std::isfinite(gamma))
    return core::Status::Failure(fmt::format(
        "--gamma {:g}: give a weight threshold > 0 (the paper's 0.5; >= 1 keeps the centre cell "
        "only)",
        gamma));
  if (min_count < 1)
    return core::Status::Failure("--min-count " + std::to_string(min_count) +
                                 ": give at least 1 candidate height");
  if (!(height_guard_m >= 0) || !std::isfinite(height_guard_m))
    return core::Status::Failure(
        fmt::format("--height-guard {:g}: give metres >= 0 (0: off, the seed's window as written)",
                    height_guard_m));
  return core::Status::Ok();
}

size_t AdaptiveMedianScratchBytes(const core::Window& out, size_t layers, size_t bands,
                                  int radius) {
  const size_t stride = (layers + 7) / 8 * 8, side = 2 * static_cast<size_t>(radius) + 1;
  const size_t cells = static_cast<size_t>(out.Expanded(radius).area());
  // Per packed cell: the height slots, the count, the guide in double; then the candidates.
  return cells * (stride * sizeof(float) + 1 + bands * sizeof(double)) +
         stride * sizeof(float) * (side * side + 1) + side * side * sizeof(Offset);
}

void AdaptiveMedian(std::span<const core::Raster<float>> layers,
                    std::span<const core::Raster<float>> guide, const AdaptiveMedianOptions& o,
                    core::Raster<float>& out, core::Raster<float>* count,
                    tiling::Scratch& scratch) {
  CheckWindows(layers, guide, out, count);
  const core::Window& w = out.window();
  if (w.empty()) return;
  Buffers& b = scratch.Object<Buffers>(&kScratchOwner, [] { return std::make_unique<Buffers>(); });
  const core::Window region = w.Expanded(o.radius);
  Pack(layers, guide, region, b);
  MakeOffsets(o, region.width, b.offsets);
  const Kernel k{o, b, region.width, guide.size()};
  switch (guide.size()) {  // the band loop unrolled for the usual grey and RGB guides
    case 1:
      FuseRows<1>(k, out, count);
      break;
    case 3:
      FuseRows<3>(k, out, count);
      break;
    default:
      FuseRows<0>(k, out, count);
  }
}

}  // namespace sat2dsm::stages::fusion

// Adaptive median fusion kernel benchmark: cells per second per core of stages::fusion::
// AdaptiveMedian against the direct method (per cell: eq. 2 with std::exp at all (2r+1)^2 window
// cells, the heights of AW gathered, std::sort, the middle), on K noisy layers of a blocky
// surface with 5-15 % NaN and a guide whose edges are at the height steps. One thread; the two
// outputs must be bit-identical.
//
//   bench_adaptive [--size 1024] [--layers 5] [--radius 3] [--sigma-s 4] [--repeats 3]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "stages/fusion/adaptive_median.h"
#include "tiling/stage.h"

namespace sat2dsm {
namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

struct Scene {
  std::vector<core::Raster<float>> layers, guide;
};

// Blocks of 8 .. 40 cells with heights 0 .. 30 m (a city-like step surface); each layer adds
// 0.3 m noise, a few 5 m blunders and holes (5 .. 15 %, half scattered, half 6 x 6 blobs); the
// guide is a grey level per block (0..255) plus 4 levels of noise, so its edges are the steps.
Scene MakeScene(int64_t size, int k) {
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<float> noise(0, 1);
  const int64_t cell = 24, nb = size / cell + 2;
  std::vector<float> block_h, block_g;
  std::vector<int64_t> jitter_x, jitter_y;
  for (int64_t i = 0; i < nb * nb; ++i) {
    block_h.push_back(static_cast<float>(u(rng) < 0.4 ? 0 : 3 + 27 * u(rng)));
    block_g.push_back(static_cast<float>(40 + 180 * u(rng)));
  }
  for (int64_t i = 0; i < nb; ++i) {
    jitter_x.push_back(static_cast<int64_t>(16 * u(rng)) - 8);
    jitter_y.push_back(static_cast<int64_t>(16 * u(rng)) - 8);
  }
  const auto block = [&](int64_t x, int64_t y) {
    const int64_t by = std::clamp<int64_t>((y + 12) / cell, 0, nb - 1);
    const int64_t bx = std::clamp<int64_t>((x + 12 + jitter_x[by]) / cell, 0, nb - 1);
    return by * nb + bx;
  };
  Scene s;
  core::Raster<float> g(size, size);
  for (int64_t y = 0; y < size; ++y)
    for (int64_t x = 0; x < size; ++x) g(x, y) = block_g[block(x, y)] + 4 * noise(rng);
  s.guide.push_back(std::move(g));
  for (int i = 0; i < k; ++i) {
    const double holes = 0.05 + 0.10 * i / std::max(1, k - 1);
    core::Raster<float> h(size, size);
    for (int64_t y = 0; y < size; ++y)
      for (int64_t x = 0; x < size; ++x) {
        float z = block_h[block(x, y)] + 0.3f * noise(rng);
        if (u(rng) < 0.01) z += 5;
        if (u(rng) < holes / 2) z = kNan;
        h(x, y) = z;
      }
    const int64_t blobs = static_cast<int64_t>(holes / 2 * size * size / 36);
    for (int64_t b = 0; b < blobs; ++b) {
      const int64_t x0 = static_cast<int64_t>(u(rng) * (size - 6)),
                    y0 = static_cast<int64_t>(u(rng) * (size - 6));
      for (int64_t y = y0; y < y0 + 6; ++y)
        for (int64_t x = x0; x < x0 + 6; ++x) h(x, y) = kNan;
    }
    s.layers.push_back(std::move(h));
  }
  return s;
}

// The direct method, as the issue states it.
void Direct(const Scene& s, const stages::fusion::AdaptiveMedianOptions& o,
            core::Raster<float>& out) {
  const core::Window l = s.layers[0].window(), w = out.window();
  std::vector<float> v;
  for (int64_t y0 = w.y0; y0 < w.y1(); ++y0)
    for (int64_t x0 = w.x0; x0 < w.x1(); ++x0) {
      v.clear();
      for (int dy = -o.radius; dy <= o.radius; ++dy)
        for (int dx = -o.radius; dx <= o.radius; ++dx) {
          const int64_t x = x0 + dx, y = y0 + dy;
          if (!l.Contains(x, y)) continue;
          double c2 = 0;
          for (const auto& g : s.guide) {
            const double d = static_cast<double>(g(x, y)) - static_cast<double>(g(x0, y0));
            c2 += d * d;
          }
          const double weight =
              std::exp(-static_cast<double>(dx * dx + dy * dy) / (2 * o.sigma_s * o.sigma_s) -
                       c2 / (2 * o.sigma_c * o.sigma_c));
          if ((dx != 0 || dy != 0) && !(weight > o.gamma)) continue;
          for (const auto& h : s.layers)
            if (std::isfinite(h(x, y))) v.push_back(h(x, y));
        }
      float z = kNan;
      if (static_cast<int>(v.size()) >= o.min_count && !v.empty()) {
        std::sort(v.begin(), v.end());
        const size_t n = v.size();
        z = n % 2 ? v[n / 2]
                  : static_cast<float>(0.5 * (static_cast<double>(v[n / 2 - 1]) + v[n / 2]));
      }
      out(x0 - w.x0, y0 - w.y0) = z;
    }
}

double CpuSeconds(const auto& f) {
  const int64_t t0 = tiling::ThreadCpuNs();
  f();
  return 1e-9 * static_cast<double>(tiling::ThreadCpuNs() - t0);
}

}  // namespace
}  // namespace sat2dsm

int main(int argc, char** argv) {
  using namespace sat2dsm;
  int64_t size = 1024;
  int layers = 5, radius = 3, repeats = 3;
  stages::fusion::AdaptiveMedianOptions o;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--size") size = std::stoll(argv[i + 1]);
    if (a == "--layers") layers = std::stoi(argv[i + 1]);
    if (a == "--radius") radius = std::stoi(argv[i + 1]);
    if (a == "--repeats") repeats = std::stoi(argv[i + 1]);
    if (a == "--sigma-s") o.sigma_s = std::stod(argv[i + 1]);
  }
  const Scene s = MakeScene(size, layers);
  o.radius = radius;
  const core::Window out_w = s.layers[0].window().Expanded(-radius);
  core::Raster<float> fast(out_w), direct(out_w);
  tiling::Scratch scratch;
  double t_fast = 1e30, t_direct = 1e30;
  for (int r = 0; r < repeats; ++r) {
    t_fast =
        std::min(t_fast, CpuSeconds([&] {
                   stages::fusion::AdaptiveMedian(s.layers, s.guide, o, fast, nullptr, scratch);
                 }));
    t_direct = std::min(t_direct, CpuSeconds([&] { Direct(s, o, direct); }));
  }
  int64_t differing = 0, valid = 0;
  for (size_t i = 0; i < fast.size(); ++i) {
    const float a = fast.data()[i], b = direct.data()[i];
    differing += (std::isnan(a) && std::isnan(b)) || a == b ? 0 : 1;
    valid += std::isfinite(a) ? 1 : 0;
  }
  int64_t holes = 0, total = 0;
  for (const auto& h : s.layers)
    for (float z : h.values()) holes += std::isnan(z) ? 1 : 0, total += 1;
  const double cells = static_cast<double>(out_w.area());
  std::printf(
      "adaptive median, %lld x %lld cells, K = %d (%.1f %% NaN), %d x %d window, sigma_s %g, "
      "sigma_c %g, gamma %g; 1 thread, best of %d\n",
      static_cast<long long>(out_w.width), static_cast<long long>(out_w.height), layers,
      100.0 * static_cast<double>(holes) / static_cast<double>(total), 2 * radius + 1,
      2 * radius + 1, o.sigma_s, o.sigma_c, o.gamma, repeats);
  std::printf("| method | CPU s | cells/s per core |\n|---|---|---|\n");
  std::printf("| AdaptiveMedian | %.3f | %.3g |\n", t_fast, cells / t_fast);
  std::printf("| direct (exp x %d, std::sort) | %.3f | %.3g |\n",
              (2 * radius + 1) * (2 * radius + 1), t_direct, cells / t_direct);
  std::printf("ratio %.2f x; %lld cells differ, %lld valid\n", t_direct / t_fast,
              static_cast<long long>(differing), static_cast<long long>(valid));
  return differing == 0 ? 0 : 1;
}

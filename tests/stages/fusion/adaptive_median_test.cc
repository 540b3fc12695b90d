// The adaptive median kernel (eqs. 2-3) against a brute force written here (exp at every window
// cell, full sort), its analytic limits (square-window median, per-cell median), a block whose
// guide edges match its height steps, and AdaptiveFusionStage tiled == untiled with the halo's
// negative control.
#include "stages/fusion/adaptive_median.h"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <vector>

#include "stages/fusion/fusion.h"
#include "tests/stages/fusion/fusion_test_support.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"

namespace sat2dsm::stages::fusion {
namespace {

using namespace fixtures;  // NOLINT: the shared fusion test helpers

// Eq. 2 and 3 as written: W with std::exp at every cell of the (2r+1)^2 window inside L, AW =
// {W > gamma} plus x0, the finite heights of every layer over AW sorted, the middle one(s). With
// o.height_guard_m > 0 and 2 or more finite heights at x0: only the heights within the guard of
// the median of x0's own (all of them when none is). `aw_sizes` (optional) gets |AW| per cell.
core::Raster<float> BruteForce(const std::vector<core::Raster<float>>& layers,
                               const std::vector<core::Raster<float>>& guide,
                               const AdaptiveMedianOptions& o, const core::Window& out,
                               std::vector<int>* aw_sizes = nullptr) {
  const core::Window l = layers[0].window();
  core::Raster<float> r(out);
  for (int64_t y0 = out.y0; y0 < out.y1(); ++y0)
    for (int64_t x0 = out.x0; x0 < out.x1(); ++x0) {
      std::vector<float> v;
      int aw = 0;
      for (int dy = -o.radius; dy <= o.radius; ++dy)
        for (int dx = -o.radius; dx <= o.radius; ++dx) {
          const int64_t x = x0 + dx, y = y0 + dy;
          if (!l.Contains(x, y)) continue;
          double c2 = 0;
          for (const auto& g : guide) {
            const double d = static_cast<double>(g(x - l.x0, y - l.y0)) -
                             static_cast<double>(g(x0 - l.x0, y0 - l.y0));
            c2 += d * d;
          }
          const double weight =
              std::exp(-static_cast<double>(dx * dx + dy * dy) / (2 * o.sigma_s * o.sigma_s) -
                       c2 / (2 * o.sigma_c * o.sigma_c));
          if (!(dx == 0 && dy == 0) && !(weight > o.gamma)) continue;
          ++aw;
          for (const auto& h : layers) v.push_back(h(x - l.x0, y - l.y0));
        }
      if (aw_sizes) aw_sizes->push_back(aw);
      std::vector<float> own;
      for (const auto& h : layers)
        if (std::isfinite(h(x0 - l.x0, y0 - l.y0))) own.push_back(h(x0 - l.x0, y0 - l.y0));
      if (o.height_guard_m > 0 && own.size() >= 2) {
        const double m0 = ReferenceMedian(own, 1);
        std::vector<float> near;
        for (float h : v)
          if (std::isfinite(h) && std::abs(static_cast<double>(h) - m0) <= o.height_guard_m)
            near.push_back(h);
        if (!near.empty()) v = near;
      }
      r(x0 - out.x0, y0 - out.y0) = ReferenceMedian(v, o.min_count);
    }
  return r;
}

// A guide on 0..255: a smooth ramp, a few sharp-edged patches and noise; NaN at `holes` of cells.
core::Raster<float> Guide(const core::Window& l, uint32_t seed, double holes) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0, 6);
  std::uniform_real_distribution<double> u(0, 1);
  core::Raster<float> g(l);
  for (int64_t y = 0; y < l.height; ++y)
    for (int64_t x = 0; x < l.width; ++x) {
      const float patch = ((x / 9 + y / 7 + seed) % 3) * 40.0f;
      g(x, y) = 60 + 1.5f * static_cast<float>(x) + patch + noise(rng);
      if (u(rng) < holes) g(x, y) = std::numeric_limits<float>::quiet_NaN();
    }
  return g;
}

std::vector<core::Raster<float>> Layers(const core::Window& l, int k, uint32_t seed) {
  std::vector<core::Raster<float>> layers;
  for (int i = 0; i < k; ++i) {
    layers.push_back(Planted(l.width, l.height, seed + static_cast<uint32_t>(i), 0.15, false));
    layers.back().set_origin(l.x0, l.y0);
  }
  return layers;
}

int64_t Differing(const core::Raster<float>& a, const core::Raster<float>& b) {
  int64_t n = 0;
  for (size_t i = 0; i < a.size(); ++i) n += SameBits(a.data()[i], b.data()[i]) ? 0 : 1;
  return n;
}

core::Raster<float> Fuse(const std::vector<core::Raster<float>>& layers,
                         const std::vector<core::Raster<float>>& guide,
                         const AdaptiveMedianOptions& o, const core::Window& out,
                         core::Raster<float>* count = nullptr) {
  core::Raster<float> r(out);
  tiling::Scratch scratch;
  AdaptiveMedian(layers, guide, o, r, count, scratch);
  return r;
}

// Random layers (15 % NaN) and guides (C = 1 and 3, 3 % NaN) on a window L not at the origin;
// out = L shrunk by the radius and out = L itself (window cells outside L absent); radii 1-4,
// gammas 0.2 / 0.5 / 0.8, two sigma pairs, min_count 1 and 4.
TEST(AdaptiveMedian, BitEqualToBruteForce) {
  const core::Window l{13, 7, 41, 33};
  int64_t cells = 0, partial = 0, single = 0;
  for (int bands : {1, 3}) {
    std::vector<core::Raster<float>> guide;
    for (int c = 0; c < bands; ++c) guide.push_back(Guide(l, 20 + c, 0.03));
    const std::vector<core::Raster<float>> layers = Layers(l, 3 + bands / 2, 40 + bands);
    for (int radius : {1, 2, 3, 4})
      for (double gamma : {0.2, 0.5, 0.8})
        for (auto [ss, sc] : {std::pair{2.5, 12.0}, std::pair{4.0, 30.0}})
          for (int min_count : {1, 4}) {
            AdaptiveMedianOptions o;
            o.radius = radius;
            o.gamma = gamma;
            o.sigma_s = ss;
            o.sigma_c = sc;
            o.min_count = min_count;
            ASSERT_TRUE(o.Validate().ok());
            for (const core::Window& out : {l.Expanded(-radius), l}) {
              SCOPED_TRACE(fmt::format("C {} r {} gamma {} sigma {}/{} min {} out {}x{}", bands,
                                       radius, gamma, ss, sc, min_count, out.width, out.height));
              std::vector<int> aw;
              const core::Raster<float> want = BruteForce(layers, guide, o, out, &aw);
              core::Raster<float> count(out);
              const core::Raster<float> got = Fuse(layers, guide, o, out, &count);
              EXPECT_EQ(Differing(got, want), 0);
              int64_t bad_count = 0;
              for (int64_t y = out.y0; y < out.y1(); ++y)
                for (int64_t x = out.x0; x < out.x1(); ++x) {
                  int k = 0;
                  for (const auto& h : layers) k += std::isfinite(h(x - l.x0, y - l.y0)) ? 1 : 0;
                  bad_count += count(x - out.x0, y - out.y0) == k ? 0 : 1;
                }
              EXPECT_EQ(bad_count, 0);
              const int full = (2 * radius + 1) * (2 * radius + 1);
              for (int a : aw) {
                ++cells;
                partial += a > 1 && a < full ? 1 : 0;
                single += a == 1 ? 1 : 0;
              }
            }
          }
  }
  std::printf("%lld cells compared, |AW| strictly between 1 and the window %lld, |AW| = 1 %lld\n",
              static_cast<long long>(cells), static_cast<long long>(partial),
              static_cast<long long>(single));
  // The comparison exercises irregular windows, not only the two trivial limits.
  EXPECT_GT(partial, cells / 2);
  EXPECT_GT(single, 100);
}

// The height guard against the brute force: guards of 0.05 / 0.2 / 1 m over the random layers
// (heights spread over metres, 15 % NaN, so cells with 0, 1 and 2+ own heights all occur), radii
// 2 and 3, C = 1 and 3; and the guard changes a real share of the cells.
TEST(AdaptiveMedian, HeightGuardBitEqualToBruteForce) {
  const core::Window l{5, 9, 37, 31};
  int64_t cells = 0, changed = 0;
  for (int bands : {1, 3}) {
    std::vector<core::Raster<float>> guide;
    for (int c = 0; c < bands; ++c) guide.push_back(Guide(l, 60 + c, 0.03));
    const std::vector<core::Raster<float>> layers = Layers(l, 5, 80 + bands);
    for (int radius : {2, 3})
      for (double guard : {0.05, 0.2, 1.0})
        for (int min_count : {1, 3}) {
          AdaptiveMedianOptions o;
          o.radius = radius;
          o.min_count = min_count;
          AdaptiveMedianOptions plain = o;
          o.height_guard_m = guard;
          ASSERT_TRUE(o.Validate().ok());
          SCOPED_TRACE(fmt::format("C {} r {} guard {} min {}", bands, radius, guard, min_count));
          const core::Window out = l.Expanded(-radius);
          const core::Raster<float> got = Fuse(layers, guide, o, out);
          EXPECT_EQ(Differing(got, BruteForce(layers, guide, o, out)), 0);
          changed += Differing(got, Fuse(layers, guide, plain, out));
          cells += out.area();
        }
  }
  std::printf("%lld cells compared, %lld changed by the guard\n", static_cast<long long>(cells),
              static_cast<long long>(changed));
  EXPECT_GT(changed, cells / 2);  // measured 14679 of 19992
}

// A constant guide and a tiny gamma: every cell of the window is in AW (the corner's weight is
// exp(-18 / 32) = 0.57 with sigma_s 4), so the result is the plain median over the square window.
TEST(AdaptiveMedian, ConstantGuideAndTinyGammaIsTheSquareWindowMedian) {
  const core::Window l{0, 0, 30, 25};
  const std::vector<core::Raster<float>> layers = Layers(l, 5, 7);
  const std::vector<core::Raster<float>> guide = {core::Raster<float>(l, 100.0f)};
  AdaptiveMedianOptions o;
  o.gamma = 1e-12;
  const core::Raster<float> got = Fuse(layers, guide, o, l);
  core::Raster<float> want(l);
  for (int64_t y = 0; y < l.height; ++y)
    for (int64_t x = 0; x < l.width; ++x) {
      std::vector<float> v;
      for (int64_t yy = std::max<int64_t>(0, y - 3); yy <= std::min(l.height - 1, y + 3); ++yy)
        for (int64_t xx = std::max<int64_t>(0, x - 3); xx <= std::min(l.width - 1, x + 3); ++xx)
          for (const auto& h : layers) v.push_back(h(xx, yy));
      want(x, y) = ReferenceMedian(v, 1);
    }
  EXPECT_EQ(Differing(got, want), 0);
}

// gamma >= 1: AW = {x0}, the result is MedianFusionStage's per-cell median exactly (the guide
// does not matter, NaN at the centre included).
TEST(AdaptiveMedian, GammaOneIsThePerCellMedian) {
  const core::Window l{0, 0, 37, 29};
  const std::vector<core::Raster<float>> layers = Layers(l, 4, 70);
  const std::vector<core::Raster<float>> guide = {Guide(l, 5, 0.1)};
  core::Raster<float> want(l);
  tiling::Scratch scratch;
  MedianFusionStage({0, 1, 2, 3}, l, 1).Process(layers, want, scratch);
  for (double gamma : {1.0, 2.0}) {
    AdaptiveMedianOptions o;
    o.gamma = gamma;
    EXPECT_EQ(Differing(Fuse(layers, guide, o, l), want), 0) << "gamma " << gamma;
  }
  // And with a guide NaN at the centre, any gamma: the per-cell median there.
  const std::vector<core::Raster<float>> no_guide = {
      core::Raster<float>(l, std::numeric_limits<float>::quiet_NaN())};
  EXPECT_EQ(Differing(Fuse(layers, no_guide, AdaptiveMedianOptions{}, l), want), 0);
}

// A 12 x 12 block 20 m high on flat ground (3 layers, noise +-0.3 m, no holes), the guide 150 on
// the block and 50 around it: the adaptive median takes every cell's heights from its own side
// (0 cells off their side's range), while the 7 x 7 square median rounds the block's corners off:
// inside a corner, the cell at (a, b) from it sees (4 + a)(4 + b) block cells of 49, fewer than
// half for (a, b) = (0, 0), (0, 1), (1, 0), (0, 2), (2, 0): exactly 5 cells per corner, 20 in all.
TEST(AdaptiveMedian, GuideEdgesKeepHeightStepsSharp) {
  const core::Window l{0, 0, 40, 40}, block{14, 14, 12, 12};
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> noise(-0.3f, 0.3f);
  std::vector<core::Raster<float>> layers(3, core::Raster<float>(l));
  core::Raster<float> g(l);
  for (int64_t y = 0; y < l.height; ++y)
    for (int64_t x = 0; x < l.width; ++x) {
      const bool in = block.Contains(x, y);
      for (auto& h : layers) h(x, y) = (in ? 30.0f : 10.0f) + noise(rng);
      g(x, y) = in ? 150.0f : 50.0f;
    }
  const auto off_side = [&](const core::Raster<float>& r) {
    int64_t n = 0;
    for (int64_t y = 0; y < l.height; ++y)
      for (int64_t x = 0; x < l.width; ++x)
        n += std::fabs(r(x, y) - (block.Contains(x, y) ? 30.0f : 10.0f)) <= 0.3f ? 0 : 1;
    return n;
  };
  const core::Raster<float> adaptive = Fuse(layers, {g}, AdaptiveMedianOptions{}, l);
  AdaptiveMedianOptions square;
  square.gamma = 1e-12;
  const core::Raster<float> flat_guide(l, 50.0f);
  const core::Raster<float> blurred = Fuse(layers, {flat_guide}, square, l);
  EXPECT_EQ(off_side(adaptive), 0);
  EXPECT_EQ(off_side(blurred), 20);
  // The guide cannot tell the block from the ground (flat) and the window is the whole square:
  // the height guard (2 m) keeps every cell on its side where it has its 3 own heights. The block
  // corner cell left with one height of its own keeps the whole window (rounded off, 1 cell).
  AdaptiveMedianOptions guarded = square;
  guarded.height_guard_m = 2;
  EXPECT_EQ(off_side(Fuse(layers, {flat_guide}, guarded, l)), 0);
  layers[1](14, 14) = layers[2](14, 14) = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(off_side(Fuse(layers, {flat_guide}, guarded, l)), 1);
  EXPECT_EQ(off_side(Fuse(layers, {flat_guide}, square, l)), 20);
}

// AdaptiveFusionStage through PrepareFusion on 3 DSMs of 300 x 200 cells and a 3-band guide (a
// VRT of 3 single-band files): tiles of 64 / 97 / 256, 1 and 2 threads, a tiny cache and shuffled
// order give the one-tile output bit for bit; without the halo (drop_halo) the tiles' edge cells
// lose window cells and the output differs. Every run counts every cell once.
TEST(AdaptiveFusion, TiledEqualsUntiledAndTheHaloMatters) {
  ::sat2dsm::testing::TempDir dir;
  const int64_t w = 300, h = 200;
  const core::Window l{0, 0, w, h};
  FusionOptions o;
  o.method = FusionMethod::kAdaptive;
  for (uint32_t k = 0; k < 3; ++k) {
    o.inputs.push_back(dir / fmt::format("in{}.tif", k));
    core::WriteGeoTiff(o.inputs.back(), Planted(w, h, 10 + k, 0.15, false), GridOptions())
        .ThrowIfError();
  }
  std::string bands;
  for (uint32_t c = 0; c < 3; ++c) {
    bands += " " + (dir / fmt::format("g{}.tif", c));
    core::WriteGeoTiff(dir / fmt::format("g{}.tif", c), Guide(l, 30 + c, 0.02), GridOptions())
        .ThrowIfError();
  }
  o.guide = dir / "guide.vrt";
  const std::string cmd = "gdalbuildvrt -q -separate " + o.guide + bands;
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  o.out = dir / "unused.tif";
  std::vector<std::vector<int64_t>> histograms;
  const ::sat2dsm::testing::SeamRunner run =
      [&](const tiling::EngineOptions& e,
          const std::function<core::Status(const core::Raster<float>&)>& sink)
      -> core::Result<tiling::RunReport> {
    core::Result<FusionSetup> s = PrepareFusion(o, e);
    if (!s.ok()) return s.status();
    EXPECT_EQ(s->guide_bands, 3);
    core::Result<tiling::RunReport> r = s->engine->Run(s->pipeline(), s->grid, sink);
    histograms.push_back(s->counts->histogram());
    return r;
  };
  const auto results = ::sat2dsm::testing::RunSeamSuite(run, l, Quiet());
  ::sat2dsm::testing::ExpectSeamless(results);
  for (const auto& hist : histograms) {
    int64_t sum = 0;
    for (int64_t c : hist) sum += c;
    EXPECT_EQ(sum, w * h);
    EXPECT_EQ(hist, histograms[0]);
  }
  tiling::EngineOptions no_halo = Quiet();
  no_halo.drop_halo = true;
  const auto control = ::sat2dsm::testing::RunSeamSuite(run, l, no_halo);
  EXPECT_EQ(::sat2dsm::testing::CountDiffering(control), static_cast<int>(control.size()));
  int64_t worst = 0;
  for (const auto& c : control) worst = std::max(worst, c.differing);
  std::printf("without the halo: up to %lld of %lld cells differ\n", static_cast<long long>(worst),
              static_cast<long long>(w * h));
}

TEST(AdaptiveMedian, OptionErrorsNameTheOption) {
  const auto message = [](auto edit) {
    AdaptiveMedianOptions o;
    edit(o);
    return o.Validate().message();
  };
  EXPECT_EQ(message([](auto& o) { o.radius = 11; }),
            "--fusion-radius 11: give a window half side from 0 to 10 cells");
  EXPECT_EQ(message([](auto& o) { o.sigma_s = 0; }),
            "--sigma-s 0: give a spatial sigma > 0 (cells)");
  EXPECT_EQ(message([](auto& o) { o.sigma_c = -1; }),
            "--sigma-c -1: give an intensity sigma > 0 (guide units, 0..255 scale)");
  EXPECT_EQ(message([](auto& o) { o.gamma = 0; }),
            "--gamma 0: give a weight threshold > 0 (the paper's 0.5; >= 1 keeps the "
            "centre cell only)");
  EXPECT_EQ(message([](auto& o) { o.height_guard_m = -1; }),
            "--height-guard -1: give metres >= 0 (0: off, the seed's window as written)");
  EXPECT_TRUE(AdaptiveMedianOptions{}.Validate().ok());
}

}  // namespace
}  // namespace sat2dsm::stages::fusion

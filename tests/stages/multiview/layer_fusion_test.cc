// The fusion node of `run` on the tiny simulated scene: three noisy height layers of the truth
// (Gaussian noise, blunders, holes) fused by the median and by the adaptive median guided by a
// real view's intensity through its RPC. Against the truth the adaptive median removes the
// median's salt-and-pepper blunders; through the engine it is seamless (tiled == one tile, 1 and
// 2 threads, tiny cache, shuffled), and the negative control (no halo) is not.
#include "stages/multiview/layer_fusion.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <random>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/evaluation/dem_grid.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tiling/engine.h"
#include "tiling/raster_source.h"

namespace sat2dsm::stages::multiview {
namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

struct Fixture {
  const testing::TinyScene& scene = testing::Tiny();
  testing::TempDir dir;
  evaluation::DemGrid truth = evaluation::LoadDem(scene.truth()).value();
  tiling::OutputGrid grid;
  std::vector<std::string> layers;
  std::string image = scene.img(2);
  // `noise`: the layers' Gaussian noise, metres.
  explicit Fixture(float noise = 0.3f) {
    grid.transform = truth.transform;
    grid.width = truth.width();
    grid.height = truth.height();
    grid.wkt = truth.wkt;
    // Layer k: truth + N(0, 0.3 m), 4% blunders of +-4..8 m, 5% holes (each its own seed).
    for (int k = 0; k < 3; ++k) {
      std::mt19937 rng(100 + k);
      std::normal_distribution<float> gauss(0, noise);
      std::uniform_real_distribution<float> u(0, 1);
      core::Raster<float> z = truth.z;
      for (float& v : z.values()) {
        const float p = u(rng);
        v += gauss(rng);
        if (p < 0.04f) v += (u(rng) < 0.5f ? -1.0f : 1.0f) * (4 + 4 * u(rng));
        if (p > 0.95f) v = kNan;
      }
      core::GeoTiffOptions o;
      o.wkt = truth.wkt;
      o.transform = truth.transform;
      o.block_size = 64;
      layers.push_back(dir / ("layer" + std::to_string(k) + ".tif"));
      core::WriteGeoTiff(layers.back(), z, o).ThrowIfError();
    }
  }
  GuideView Guide(int source, double smooth_sigma) const {
    const core::Dataset ds = core::Dataset::Open(image).value();
    // The simulator's 11-bit grey levels to about 0..255.
    return {core::LoadRpcCamera(image).value(),
            source,
            ds.full_window(),
            0,
            255.0 / 2047.0,
            "img_02",
            smooth_sigma};
  }
  // Runs the fusion of the three layers through the engine into memory.
  core::Result<std::pair<core::Raster<float>, tiling::RunReport>> Run(
      fusion::FusionMethod method, const tiling::EngineOptions& eo, const SurfaceRules& rules = {},
      double guide_sigma = 0) const {
    auto fuse = [&](const tiling::EngineOptions& o, const auto& sink) {
      tiling::Engine engine(o);
      std::vector<std::unique_ptr<LayerSourceStage>> copies;
      tiling::Pipeline p;
      for (const std::string& l : layers) {
        const int id = engine.AddSource(tiling::RasterSource::Open(l, 1, o.block_size).value());
        copies.push_back(std::make_unique<LayerSourceStage>(id, grid.full_window()));
        p.branches.push_back(copies.back().get());
      }
      const int img = engine.AddSource(tiling::RasterSource::Open(image, 1, o.block_size).value());
      const LayerFusionStage f(method, {}, grid, Guide(img, guide_sigma), 250, 380, rules);
      p.fusion = &f;
      return engine.RunLayers(
          p, grid, [&](std::span<const core::Raster<float>> layers) { return sink(layers[0]); });
    };
    return testing::RunIntoRaster(fuse, eo, grid.full_window());
  }
};

tiling::EngineOptions Base() {
  tiling::EngineOptions o;
  o.memory_budget = size_t{256} << 20;
  o.progress = false;
  o.tile_size = 64;
  return o;
}

// Base() as the seam suite's variant `v` (tile size, threads, order, tiny cache).
tiling::EngineOptions Variant(const testing::SeamVariant& v) {
  tiling::EngineOptions o = Base();
  o.tile_size = v.tile_size;
  o.threads = v.threads;
  o.shuffle_seed = v.shuffle_seed;
  if (v.tiny_cache) o.cache_bytes = 6 * (size_t{256} * 256 * 4 + 256);
  return o;
}

// The node's rules as run sets them (fill 3 cells, 1 m; raised cells 2 m, 2 cells, 2 heights;
// step guard 5 m, 2 cells), one at a time.
SurfaceRules Fill() { return {3, 1.0}; }
SurfaceRules Raised() { return {0, 0, 2.0, 2, 2}; }
SurfaceRules Guard() { return {0, 0, 0, 2, 2, 5.0, 2}; }
SurfaceRules AllRules() { return {3, 1.0, 2.0, 2, 2, 5.0, 2}; }

// RMSE and NMAD (metres) of z - truth over the truth cells where z has a value; `nodata`: the
// fraction of truth cells without one.
struct Errors {
  double rmse = 0, nmad = 0, nodata = 0;
};
Errors Compare(const core::Raster<float>& z, const core::Raster<float>& truth) {
  std::vector<float> e;
  int64_t missing = 0;
  double s = 0;
  for (size_t i = 0; i < z.size(); ++i) {
    if (!std::isfinite(truth.data()[i])) continue;
    if (!std::isfinite(z.data()[i])) {
      ++missing;
      continue;
    }
    e.push_back(z.data()[i] - truth.data()[i]);
    s += double{e.back()} * e.back();
  }
  Errors r;
  r.rmse = std::sqrt(s / static_cast<double>(e.size()));
  r.nodata = static_cast<double>(missing) / static_cast<double>(e.size() + missing);
  auto median = [](std::vector<float> v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  const float m = median(e);
  for (float& x : e) x = std::abs(x - m);
  r.nmad = 1.4826 * median(e);
  return r;
}

TEST(LayerFusion, AdaptiveMedianAgainstTheTruth) {
  // Three layers of truth + N(0, 0.3 m) with 4% blunders and 5% holes. Per cell, the median of
  // three values keeps about 0.8 x 0.3 m of noise (the median of 3 normals has sigma 0.67 x
  // 0.3 m); the adaptive window draws on up to 3 x 49 values, so on surfaces the guide shows as
  // uniform its noise falls several-fold. Where the guide does not separate a roof from the
  // ground beside it (shadows, equal grey levels), the window mixes them: the RMSE, which those
  // cells dominate, rises.
  Fixture f;
  auto med = f.Run(fusion::FusionMethod::kMedian, Base());
  auto ada = f.Run(fusion::FusionMethod::kAdaptive, Base());
  ASSERT_TRUE(med.ok()) << med.message();
  ASSERT_TRUE(ada.ok()) << ada.message();
  const Errors m = Compare(med->first, f.truth.z), a = Compare(ada->first, f.truth.z);
  std::printf(
      "median: rmse %.3f m, nmad %.3f m, no data %.2f%%; adaptive: rmse %.3f m, nmad "
      "%.3f m, no data %.2f%%\n",
      m.rmse, m.nmad, 100 * m.nodata, a.rmse, a.nmad, 100 * a.nodata);
  // Measured: median nmad 0.211 m (rmse 0.489 m), adaptive nmad 0.045 m (rmse 0.633 m).
  EXPECT_NEAR(m.nmad, 0.67 * 0.3, 0.03);  // the median of three normals, analytically
  EXPECT_LT(a.nmad, 0.06);                // 4.7x below the median's; margin 0.015 m
  EXPECT_GT(a.rmse, m.rmse);              // the mixing at unseparated edges (see above)
  EXPECT_LE(a.nodata, m.nodata);
  EXPECT_TRUE(ada->second.stage_seconds.count("fusion"));
}

TEST(LayerFusion, BothFusionsHaveTheMedianSurfacesCellsAndFill) {
  // Where there is a surface, and which holes the fill closes, is decided on the per-cell median
  // for both fusions: the adaptive median has exactly the median's cells, filled or not, and
  // its own heights on them. Planted: the layers' holes coincide on a 3 x 3 block every 25 cells
  // (besides their 5% random holes), which the fill (radius 3) closes where no step is beside it.
  Fixture f;
  int64_t planted = 0;
  for (std::string& l : f.layers) {
    core::Raster<float> z = evaluation::LoadDem(l).value().z;
    planted = 0;
    for (int64_t y = 10; y + 3 < z.window().height; y += 25)
      for (int64_t x = 10; x + 3 < z.window().width; x += 25, planted += 9)
        for (int64_t dy = 0; dy < 3; ++dy)
          for (int64_t dx = 0; dx < 3; ++dx) z(x + dx, y + dy) = kNan;
    core::GeoTiffOptions o;
    o.wkt = f.truth.wkt;
    o.transform = f.truth.transform;
    o.block_size = 64;
    core::WriteGeoTiff(l, z, o).ThrowIfError();
  }
  auto med0 = f.Run(fusion::FusionMethod::kMedian, Base());
  auto med = f.Run(fusion::FusionMethod::kMedian, Base(), Fill());
  auto ada0 = f.Run(fusion::FusionMethod::kAdaptive, Base());
  auto ada = f.Run(fusion::FusionMethod::kAdaptive, Base(), Fill());
  for (const auto* r : {&med0, &med, &ada0, &ada}) ASSERT_TRUE(r->ok()) << r->message();
  int64_t holes = 0, filled = 0, masks_differ = 0, kept_differ = 0;
  for (size_t i = 0; i < med->first.size(); ++i) {
    const bool hole = std::isnan(med0->first.data()[i]);
    holes += hole;
    filled += hole && std::isfinite(med->first.data()[i]);
    masks_differ += std::isnan(med->first.data()[i]) != std::isnan(ada->first.data()[i]);
    masks_differ += std::isnan(med0->first.data()[i]) != std::isnan(ada0->first.data()[i]);
    // The fill leaves every cell that has a height as the fusion made it.
    if (!hole) kept_differ += ada->first.data()[i] != ada0->first.data()[i];
  }
  std::printf("planted %lld, holes %lld, filled %lld\n", static_cast<long long>(planted),
              static_cast<long long>(holes), static_cast<long long>(filled));
  EXPECT_EQ(masks_differ, 0);
  EXPECT_EQ(kept_differ, 0);
  // The planted blocks plus the few cells all three layers miss by chance; most closed.
  EXPECT_GE(holes, planted);
  EXPECT_GT(filled, holes / 2);
  // The filled cells against the truth: the interpolation of the adaptive heights beside a hole
  // against that of the median's (same cells, same directions).
  auto filled_rmse = [&](const core::Raster<float>& z) {
    double s = 0;
    int64_t n = 0;
    for (size_t i = 0; i < z.size(); ++i)
      if (std::isnan(med0->first.data()[i]) && std::isfinite(z.data()[i]) &&
          std::isfinite(f.truth.z.data()[i])) {
        const double e = z.data()[i] - f.truth.z.data()[i];
        s += e * e;
        ++n;
      }
    return std::sqrt(s / static_cast<double>(n));
  };
  const double fa = filled_rmse(ada->first), fm = filled_rmse(med->first);
  std::printf("filled cells: adaptive rmse %.3f m, median %.3f m\n", fa, fm);
  // Measured 0.773 / 0.654 m (the layers' noise and the fixture's roof edges; the adaptive
  // heights are higher beside unseparated edges, as in AdaptiveMedianAgainstTheTruth): margin
  // 10%. A fill across the fixture's roof edges would reach metres.
  EXPECT_LT(fa, 0.85);
  EXPECT_LT(fm, 0.72);
}

// Writes layer `k` of the fixture back after `edit` changed it.
template <typename Edit>
void EditLayers(Fixture& f, Edit edit) {
  for (size_t k = 0; k < f.layers.size(); ++k) {
    core::Raster<float> z = evaluation::LoadDem(f.layers[k]).value().z;
    edit(k, z);
    core::GeoTiffOptions o;
    o.wkt = f.truth.wkt;
    o.transform = f.truth.transform;
    o.block_size = 64;
    core::WriteGeoTiff(f.layers[k], z, o).ThrowIfError();
  }
}

TEST(LayerFusion, UnconfirmedRaisedCellsAreNoData) {
  // Planted fattening: every ground cell beside a wall (a 4-neighbour 3 m or more above it in the
  // truth) gets that roof's height in layer 0 and no height in layers 1 and 2, as when one pair
  // spreads the roof over the strip the other pairs cannot see. The rule (2 m above the lowest
  // median height within 2 cells, fewer than 2 heights) turns those cells into no data, the
  // median's other cells keep their values bit for bit, and the adaptive median's RMSE against
  // the truth falls with them.
  Fixture f;
  const core::Raster<float>& t = f.truth.z;
  const int64_t W = t.window().width, H = t.window().height;
  std::vector<float> roof(t.size(), kNan);
  int64_t planted = 0;
  for (int64_t y = 1; y + 1 < H; ++y)
    for (int64_t x = 1; x + 1 < W; ++x) {
      const int64_t n[4][2] = {{x - 1, y}, {x + 1, y}, {x, y - 1}, {x, y + 1}};
      for (const auto& q : n)
        if (t(q[0], q[1]) - t(x, y) >= 3) roof[static_cast<size_t>(y * W + x)] = t(q[0], q[1]);
      planted += std::isfinite(roof[static_cast<size_t>(y * W + x)]);
    }
  EditLayers(f, [&](size_t k, core::Raster<float>& z) {
    for (size_t i = 0; i < z.size(); ++i)
      if (std::isfinite(roof[i])) z.data()[i] = k == 0 ? roof[i] : kNan;
  });
  auto med_off = f.Run(fusion::FusionMethod::kMedian, Base());
  auto med_on = f.Run(fusion::FusionMethod::kMedian, Base(), Raised());
  auto ada_off = f.Run(fusion::FusionMethod::kAdaptive, Base());
  auto ada_on = f.Run(fusion::FusionMethod::kAdaptive, Base(), Raised());
  for (const auto* r : {&med_off, &med_on, &ada_off, &ada_on}) ASSERT_TRUE(r->ok()) << r->message();
  int64_t planted_dropped = 0, other_dropped = 0, other_changed = 0;
  for (size_t i = 0; i < t.size(); ++i) {
    const float off = med_off->first.data()[i], on = med_on->first.data()[i];
    if (std::isfinite(roof[i])) {
      planted_dropped += std::isnan(on);
    } else if (std::isfinite(off)) {
      other_dropped += std::isnan(on);
      other_changed += std::isfinite(on) && on != off;
    }
  }
  const Errors mo = Compare(med_off->first, t), mn = Compare(med_on->first, t);
  const Errors ao = Compare(ada_off->first, t), an = Compare(ada_on->first, t);
  std::printf(
      "planted %lld, dropped %lld; other cells dropped %lld, changed %lld; median rmse %.3f -> "
      "%.3f m (no data %.2f%% -> %.2f%%), adaptive %.3f -> %.3f m\n",
      static_cast<long long>(planted), static_cast<long long>(planted_dropped),
      static_cast<long long>(other_dropped), static_cast<long long>(other_changed), mo.rmse,
      mn.rmse, 100 * mo.nodata, 100 * mn.nodata, ao.rmse, an.rmse);
  // Measured: 1270 planted, all dropped; 64 other cells dropped, none changed; median RMSE
  // 1.605 -> 0.479 m (no data 0.01% -> 3.35%), adaptive 1.248 -> 0.401 m.
  ASSERT_GT(planted, 500);              // the fixture's roofs have that much wall
  EXPECT_EQ(planted_dropped, planted);  // the ground beyond each strip is within 2 cells
  EXPECT_EQ(other_changed, 0);          // the per-cell median of a kept cell is its own
  // Cells with one height (one layer's, the other two in random holes: 0.7% of the cells) that
  // stand above a lower cell: true roof edges the rule cannot tell from a fattened strip.
  // Measured 5% of the planted count; bound 7%.
  EXPECT_LT(other_dropped, planted * 7 / 100);
  EXPECT_LT(mn.rmse, mo.rmse - 1.0);   // measured -1.126 m
  EXPECT_LT(an.rmse, ao.rmse - 0.75);  // measured -0.847 m
  // Both fusions have the same cells.
  for (size_t i = 0; i < t.size(); ++i)
    ASSERT_EQ(std::isnan(med_on->first.data()[i]), std::isnan(ada_on->first.data()[i])) << i;
}

TEST(LayerFusion, TheStepGuardKeepsTheWindowOffSteps) {
  // The fixture's adaptive median is above the median in RMSE where the guide does not separate
  // a roof from the ground beside it (AdaptiveMedianAgainstTheTruth). With the step guard the
  // cells whose median surface spans more than 5 m within 2 cells take the median's value (bit
  // for bit: both are the median of the cell's own heights), the others keep the adaptive
  // median's; against the truth the RMSE falls below the median's and the NMAD stays the
  // adaptive median's.
  Fixture f;
  auto med = f.Run(fusion::FusionMethod::kMedian, Base());
  auto ada = f.Run(fusion::FusionMethod::kAdaptive, Base());
  auto grd = f.Run(fusion::FusionMethod::kAdaptive, Base(), Guard());
  for (const auto* r : {&med, &ada, &grd}) ASSERT_TRUE(r->ok()) << r->message();
  const core::Raster<float>& m = med->first;
  int64_t guarded = 0, wrong = 0;
  for (int64_t y = 0; y < m.window().height; ++y)
    for (int64_t x = 0; x < m.window().width; ++x) {
      float lo = std::numeric_limits<float>::infinity(), hi = -lo;
      for (int64_t v = std::max<int64_t>(0, y - 2); v <= std::min(m.window().height - 1, y + 2);
           ++v)
        for (int64_t u = std::max<int64_t>(0, x - 2); u <= std::min(m.window().width - 1, x + 2);
             ++u)
          if (std::isfinite(m(u, v))) lo = std::min(lo, m(u, v)), hi = std::max(hi, m(u, v));
      const bool step = hi - lo > 5;
      guarded += step;
      const float want = step ? m(x, y) : ada->first(x, y);
      wrong += !(want == grd->first(x, y) || (std::isnan(want) && std::isnan(grd->first(x, y))));
    }
  const Errors em = Compare(m, f.truth.z), ea = Compare(ada->first, f.truth.z),
               eg = Compare(grd->first, f.truth.z);
  std::printf(
      "guarded %lld cells; rmse median %.3f, adaptive %.3f, guarded %.3f m; nmad %.3f / "
      "%.3f / %.3f m\n",
      static_cast<long long>(guarded), em.rmse, ea.rmse, eg.rmse, em.nmad, ea.nmad, eg.nmad);
  // Measured: 8473 cells guarded; RMSE 0.489 / 0.633 / 0.372 m, NMAD 0.211 / 0.045 / 0.048 m.
  EXPECT_EQ(wrong, 0);
  EXPECT_GT(guarded, 8000);
  EXPECT_LT(eg.rmse, em.rmse - 0.09);  // measured 0.117 m below
  EXPECT_LT(eg.nmad, 0.055);
}

// A copy of `image` (its RPC sidecar too) with N(0, sigma_dn) noise on every pixel.
std::string NoisyCopy(const std::string& image, double sigma_dn, const std::string& dir) {
  const core::Dataset ds = core::Dataset::Open(image).value();
  core::Raster<float> v = ds.ReadFloat(ds.full_window(), 1);
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0, static_cast<float>(sigma_dn));
  for (float& x : v.values()) x += noise(rng);
  const std::string out = dir + "/noisy.tif";
  core::WriteGeoTiff(out, v, {}).ThrowIfError();
  std::filesystem::copy_file(std::filesystem::path(image).replace_extension(".RPB"),
                             dir + "/noisy.RPB");
  return out;
}

TEST(LayerFusion, ASmoothedGuideKeepsTheWindowOnANoisyImage) {
  // Each grey-level difference counts in eq. 2, so the noise of a guide splits the adaptive
  // window on uniform surfaces and the fused heights keep more of the layers' noise. With 10
  // grey levels of noise on the view (80 of its 11-bit DN; sigma_c is 12) the window shrinks; the
  // guide smoothed by a Gaussian of 3 cells loses most of that noise and keeps the steps between
  // surfaces (the step guard on, as run has it).
  Fixture f(1.0f);  // 1 m of noise per layer: the fused noise is the window's size
  auto clean = f.Run(fusion::FusionMethod::kAdaptive, Base(), Guard());
  f.image = NoisyCopy(f.image, 80, f.dir.path());
  auto noisy = f.Run(fusion::FusionMethod::kAdaptive, Base(), Guard());
  auto smooth = f.Run(fusion::FusionMethod::kAdaptive, Base(), Guard(), 3);
  for (const auto* r : {&clean, &noisy, &smooth}) ASSERT_TRUE(r->ok()) << r->message();
  const Errors c = Compare(clean->first, f.truth.z), n = Compare(noisy->first, f.truth.z),
               s = Compare(smooth->first, f.truth.z);
  std::printf(
      "nmad (rmse): clean guide %.4f (%.3f) m, noisy %.4f (%.3f) m, noisy smoothed %.4f (%.3f) "
      "m\n",
      c.nmad, c.rmse, n.nmad, n.rmse, s.nmad, s.rmse);
  // Measured: NMAD 0.1756 m with the clean guide, 0.1970 m with the noisy one (+12%), 0.1684 m
  // with it smoothed (-15%, and below the clean guide's: its texture goes too); RMSE 0.573-0.578
  // m, the edges'. Margins: a third of each change.
  EXPECT_GT(n.nmad, c.nmad * 1.08);
  EXPECT_LT(s.nmad, n.nmad * 0.9);
  EXPECT_LT(s.nmad, c.nmad);
  EXPECT_LT(s.rmse, n.rmse);
  // Tiled equals one tile: the halo holds the smoothing's reach beyond the adaptive window.
  tiling::EngineOptions one = Base();
  one.tile_size = 4096;
  auto ref = f.Run(fusion::FusionMethod::kAdaptive, one, AllRules(), 3);
  ASSERT_TRUE(ref.ok()) << ref.message();
  for (const testing::SeamVariant& v : testing::DefaultSeamVariants()) {
    auto got = f.Run(fusion::FusionMethod::kAdaptive, Variant(v), AllRules(), 3);
    ASSERT_TRUE(got.ok()) << got.message();
    const testing::SeamComparison cmp = testing::CompareRasters(ref->first, got->first);
    EXPECT_TRUE(cmp.identical()) << v.name() << ": " << cmp.differing << " cells differ";
  }
}

TEST(LayerFusion, AdaptiveFusionIsSeamlessAndTheNegativeControlIsNot) {
  Fixture f;
  // The seam suite's variants, each against one big tile.
  // With every rule of the node: the halo holds the adaptive window, the fill's reach, the
  // raised-cell rule's and the step guard's.
  const auto ref = f.Run(
      fusion::FusionMethod::kAdaptive,
      [] {
        tiling::EngineOptions o = Base();
        o.tile_size = 4096;
        return o;
      }(),
      AllRules());
  ASSERT_TRUE(ref.ok()) << ref.message();
  for (const testing::SeamVariant& v : testing::DefaultSeamVariants()) {
    const tiling::EngineOptions o = Variant(v);
    auto got = f.Run(fusion::FusionMethod::kAdaptive, o, AllRules());
    ASSERT_TRUE(got.ok()) << got.message();
    testing::SeamComparison c = testing::CompareRasters(ref->first, got->first);
    c.variant = v.name();
    EXPECT_TRUE(c.identical()) << c.variant << ": " << c.differing << " cells differ";
    if (v.tile_size >= f.grid.width) continue;  // one tile: no halo to drop
    tiling::EngineOptions no_halo = o;
    no_halo.drop_halo = true;
    auto cut = f.Run(fusion::FusionMethod::kAdaptive, no_halo, AllRules());
    ASSERT_TRUE(cut.ok()) << cut.message();
    EXPECT_GT(testing::CompareRasters(ref->first, cut->first).differing, 100) << v.name();
  }
}

}  // namespace
}  // namespace sat2dsm::stages::multiview

// The fusion node of `run` on the tiny simulated scene: three noisy height layers of the truth
// (Gaussian noise, blunders, holes) fused by the median and by the adaptive median guided by a
// real view's intensity through its RPC. Against the truth the adaptive median removes the
// median's salt-and-pepper blunders; through the engine it is seamless (tiled == one tile, 1 and
// 2 threads, tiny cache, shuffled), and the negative control (no halo) is not.
#include "stages/multiview/layer_fusion.h"

#include <gtest/gtest.h>

#include <cmath>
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
  Fixture() {
    grid.transform = truth.transform;
    grid.width = truth.width();
    grid.height = truth.height();
    grid.wkt = truth.wkt;
    // Layer k: truth + N(0, 0.3 m), 4% blunders of +-4..8 m, 5% holes (each its own seed).
    for (int k = 0; k < 3; ++k) {
      std::mt19937 rng(100 + k);
      std::normal_distribution<float> noise(0, 0.3f);
      std::uniform_real_distribution<float> u(0, 1);
      core::Raster<float> z = truth.z;
      for (float& v : z.values()) {
        const float p = u(rng);
        v += noise(rng);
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
  GuideView Guide(int source) const {
    const core::Dataset ds = core::Dataset::Open(image).value();
    // The simulator's 11-bit grey levels to about 0..255.
    return {
        core::LoadRpcCamera(image).value(), source, ds.full_window(), 0, 255.0 / 2047.0, "img_02"};
  }
  // Runs the fusion of the three layers through the engine into memory.
  core::Result<std::pair<core::Raster<float>, tiling::RunReport>> Run(
      fusion::FusionMethod method, const tiling::EngineOptions& eo) const {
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
      const LayerFusionStage f(method, {}, grid, Guide(img), 250, 380);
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

TEST(LayerFusion, AdaptiveFusionIsSeamlessAndTheNegativeControlIsNot) {
  Fixture f;
  // The seam suite's variants, each against one big tile.
  const auto ref = f.Run(fusion::FusionMethod::kAdaptive, [] {
    tiling::EngineOptions o = Base();
    o.tile_size = 4096;
    return o;
  }());
  ASSERT_TRUE(ref.ok()) << ref.message();
  for (const testing::SeamVariant& v : testing::DefaultSeamVariants()) {
    tiling::EngineOptions o = Base();
    o.tile_size = v.tile_size;
    o.threads = v.threads;
    o.shuffle_seed = v.shuffle_seed;
    if (v.tiny_cache) o.cache_bytes = 6 * (size_t{256} * 256 * 4 + 256);
    auto got = f.Run(fusion::FusionMethod::kAdaptive, o);
    ASSERT_TRUE(got.ok()) << got.message();
    testing::SeamComparison c = testing::CompareRasters(ref->first, got->first);
    c.variant = v.name();
    EXPECT_TRUE(c.identical()) << c.variant << ": " << c.differing << " cells differ";
    if (v.tile_size >= f.grid.width) continue;  // one tile: no halo to drop
    tiling::EngineOptions no_halo = o;
    no_halo.drop_halo = true;
    auto cut = f.Run(fusion::FusionMethod::kAdaptive, no_halo);
    ASSERT_TRUE(cut.ok()) << cut.message();
    EXPECT_GT(testing::CompareRasters(ref->first, cut->first).differing, 100) << v.name();
  }
}

}  // namespace
}  // namespace sat2dsm::stages::multiview

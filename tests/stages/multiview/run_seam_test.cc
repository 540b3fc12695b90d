// The halo-seam suite for `run` (issue 15): the whole pipeline (RunMultiView: orientation, the
// per-tile graph of per-pair branches, the fusion node, the hole fill) on the README's simulated
// scene (200 m, 4 views, biased RPCs, seed 2) gives bit-identical dsm.tif and count.tif tiled
// (tiles 64 and 97, 1 and 2 threads, a tiny block cache, a shuffled tile order) and as one tile,
// for the median and the adaptive median; the negative control drops only the fusion node's halo
// (its adaptive window) and must differ.
#include <gtest/gtest.h>

#include "core/gdal_io.h"
#include "stages/multiview/run.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"

namespace sat2dsm::stages::multiview {
namespace {

struct Scene {
  testing::TempDir dir;
  std::vector<std::string> images;
};

const Scene& Seed2() {
  static const Scene* s = [] {
    auto* sc = new Scene;
    testing::SimulateInto(sc->dir / "scene", "tiny", 2, 200);
    for (int i = 1; i <= 4; ++i)
      sc->images.push_back(sc->dir / ("scene/img_0" + std::to_string(i) + ".tif"));
    return sc;
  }();
  return *s;
}

// `run`'s options as the CLI's defaults give them (multi-view tracks), heuristic ranking (no
// sample: the registration is one shift of every RPC, the same for every variant), ORB tie points
// (5x faster than SIFT; the orientation is not tiled, the seams are the dense graph's).
RunOptions Options(const std::string& out, fusion::FusionMethod method) {
  RunOptions o;
  o.images = Seed2().images;
  o.out_dir = out;
  o.resolution = 0.5;
  o.fusion = method;
  o.orient.bundle.track_merge_px = 1.0;
  o.orient.tie_points.feature = orientation::FeatureType::kOrb;
  return o;
}

// dsm.tif and count.tif of one run, side by side in one raster (count below the DSM).
core::Raster<float> Products(const std::string& dir) {
  const core::Dataset d = core::Dataset::Open(dir + "/dsm.tif").value();
  const core::Dataset c = core::Dataset::Open(dir + "/count.tif").value();
  const core::Raster<float> z = d.ReadFloat(d.full_window(), 1, -1e9f);
  const core::Raster<float> k = c.ReadFloat(c.full_window(), 1, -1e9f);
  core::Raster<float> both(core::Window{0, 0, z.width(), 2 * z.height()});
  std::copy_n(z.data(), z.size(), both.data());
  std::copy_n(k.data(), k.size(), both.data() + z.size());
  return both;
}

tiling::EngineOptions Engine(const testing::SeamVariant& v) {
  tiling::EngineOptions e;
  e.memory_budget = size_t{1} << 30;
  e.progress = false;
  e.tile_size = v.tile_size;
  e.threads = v.threads;
  e.shuffle_seed = v.shuffle_seed;
  if (v.tiny_cache) {
    e.block_size = 32;
    e.cache_bytes =
        4 * (v.threads + 1) * (32 * 32 * sizeof(float) + tiling::BlockCache::kEntryOverhead);
  }
  return e;
}

struct Outcome {
  core::Raster<float> products;
  tiling::RunReport report;
};
Outcome Run(fusion::FusionMethod method, const tiling::EngineOptions& e) {
  testing::TempDir out;
  const core::Result<RunResult> r = RunMultiView(Options(out / "run", method), e);
  if (!r.ok()) throw std::runtime_error(r.message());
  return {Products(out / "run"), r->report};
}

// The reference (one tile of 1024 cells over the 557 x 488 grid, one thread) and the variants;
// with `negative`, the 64-cell tiles again without the fusion node's halo.
void Suite(fusion::FusionMethod method, bool negative) {
  const Outcome ref = Run(method, Engine({1024, 1, false, 0}));
  ASSERT_EQ(ref.report.tiles, 1);
  for (const testing::SeamVariant& v :
       {testing::SeamVariant{64, 2, false, 0x5eed0642u}, testing::SeamVariant{97, 1, true, 0}}) {
    const Outcome got = Run(method, Engine(v));
    testing::SeamComparison c = testing::CompareRasters(ref.products, got.products);
    c.variant = v.name();
    c.evictions = got.report.cache.evictions;
    EXPECT_GT(got.report.tiles, 1) << c.variant;
    testing::ExpectSeamless({c});
  }
  if (!negative) return;
  tiling::EngineOptions cut = Engine({64, 2, false, 0x5eed0642u});
  cut.drop_fusion_halo = true;
  const Outcome got = Run(method, cut);
  const testing::SeamComparison c = testing::CompareRasters(ref.products, got.products);
  std::printf("without the fusion halo: %lld of %lld cells differ (max |diff| %.3f)\n",
              static_cast<long long>(c.differing), static_cast<long long>(c.pixels),
              c.max_abs_diff);
  // Measured: 2612 of the 543632 dsm and count cells differ (max 3.74 m; 2632 before run's
  // confidence filter near steps); the bound leaves a factor 2.6.
  EXPECT_GT(c.differing, 1000);
}

TEST(RunSeams, MedianFusionTiledEqualsOneTile) { Suite(fusion::FusionMethod::kMedian, false); }

TEST(RunSeams, AdaptiveFusionTiledEqualsOneTileAndNeedsItsHalo) {
  Suite(fusion::FusionMethod::kAdaptive, true);
}

}  // namespace
}  // namespace sat2dsm::stages::multiview

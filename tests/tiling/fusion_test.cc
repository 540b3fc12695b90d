// Engine fusion path: three warp branches over three different sources fused by a per-cell
// median, then a grid filter. Tiled (in bands, shuffled, tiny cache) equals one big tile bit for
// bit; the fusion really is the median of the single-branch runs; an error in one branch is a
// per-tile error naming the tile and the branch under both policies.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>

#include "core/gdal_io.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tests/tiling/warp_stages.h"
#include "tiling/engine.h"
#include "tiling/footprint.h"

namespace sat2dsm::tiling {
namespace {

using testing_stages::AffineWarp;
using testing_stages::BoxSum;

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

// A 300 x 260 Float32 image; `k` changes its content (so the three views differ).
std::string MakeView(const testing::TempDir& dir, int k) {
  core::Raster<float> img(300, 260);
  for (int64_t y = 0; y < img.height(); ++y)
    for (int64_t x = 0; x < img.width(); ++x)
      img(x, y) =
          static_cast<float>(100 + 40 * k + 50 * std::sin(x * 0.07 + k) * std::cos(y * 0.05) +
                             ((x / (7 + k) + y / 9) % 2) * 30);
  // A hole of nodata in view 1, so the median sees 2 values there.
  if (k == 1)
    for (int64_t y = 100; y < 140; ++y)
      for (int64_t x = 120; x < 170; ++x) img(x, y) = kNan;
  const std::string path = dir / ("view" + std::to_string(k) + ".tif");
  core::GeoTiffOptions o;
  o.block_size = 64;
  core::WriteGeoTiff(path, img, o).ThrowIfError();
  return path;
}

// Median of the finite values of `v` (mean of the two middle ones for an even count); NaN when
// none is finite.
float MedianOfFinite(std::vector<float>& v) {
  v.erase(std::remove_if(v.begin(), v.end(), [](float x) { return !std::isfinite(x); }), v.end());
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n == 0       ? kNan
         : n % 2 == 1 ? v[n / 2]
                      : static_cast<float>(0.5 * (double{v[n / 2 - 1]} + v[n / 2]));
}

// Per-cell median of the branches over a (2 radius + 1)^2 window of the branch outputs (radius 0:
// the plain per-cell median), plus the value of source `guide` at the cell when guide >= 0 (a
// fusion that reads a source of its own, as the orthophoto guide does), with an extra layer: the
// number of branches with a value at the cell itself.
class WindowMedian : public FusionStage {
 public:
  WindowMedian(int radius, int guide, core::Window extent)
      : radius_(radius), guide_(guide), extent_(extent) {}
  std::string name() const override { return "median"; }
  SourceRequest BranchFootprint(const core::Window& out) const override {
    return {0, out, radius_, {}};
  }
  std::vector<SourceRequest> Footprint(const core::Window& out) const override {
    if (guide_ < 0) return {};
    return {{guide_, out.Intersect(extent_), 0, extent_}};
  }
  int extra_layers() const override { return 1; }
  void Process(std::span<const core::Raster<float>> branches,
               std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               std::span<core::Raster<float>> extra, Scratch&) const override {
    const core::Window& w = out.window();
    const core::Window& bw = branches[0].window();
    std::vector<float> v;
    for (int64_t y = w.y0; y < w.y1(); ++y)
      for (int64_t x = w.x0; x < w.x1(); ++x) {
        v.clear();
        float count = 0;
        for (const core::Raster<float>& b : branches) {
          count += std::isfinite(b(x - bw.x0, y - bw.y0)) ? 1.0f : 0.0f;
          for (int64_t dy = -radius_; dy <= radius_; ++dy)
            for (int64_t dx = -radius_; dx <= radius_; ++dx)
              if (bw.Contains(x + dx, y + dy)) v.push_back(b(x + dx - bw.x0, y + dy - bw.y0));
        }
        float value = MedianOfFinite(v);
        if (guide_ >= 0) {
          const core::Raster<float>& g = inputs[0];
          value += g.window().Contains(x, y) ? g(x - g.window().x0, y - g.window().y0) : kNan;
        }
        out(x - w.x0, y - w.y0) = value;
        extra[0](x - w.x0, y - w.y0) = count;
      }
  }

 private:
  int radius_, guide_;
  core::Window extent_;
};

struct FusionFixture {
  testing::TempDir dir;
  std::array<std::string, 3> views = {MakeView(dir, 0), MakeView(dir, 1), MakeView(dir, 2)};
  core::Window extent{0, 0, 300, 260};
  // Three "views": different sources, different (slightly rotated, scaled) geometries.
  AffineWarp a{"warp_a", 0, extent, {0.8, 0.1, 7.3, -0.05, 0.9, 4.6}};
  AffineWarp b{"warp_b", 1, extent, {0.85, -0.04, 3.1, 0.03, 0.88, 9.2}};
  AffineWarp c{"warp_c", 2, extent, {0.78, 0.06, 12.5, -0.02, 0.93, 1.7}};
  AffineWarp c_failing{"warp_c",
                       2,
                       extent,
                       {0.78, 0.06, 12.5, -0.02, 0.93, 1.7},
                       std::make_pair(int64_t{200}, int64_t{10})};
  BoxSum box{2};
  OutputGrid grid = testing_stages::TestGrid();
  WindowMedian median{0, -1, extent};
  WindowMedian window_median{3, 0, extent};  // a 7 x 7 window and source 0 as its guide

  Pipeline Fused(bool with_box, bool failing = false, bool windowed = false) const {
    Pipeline p;
    p.branches = {&a, &b, failing ? &c_failing : &c};
    p.fusion = windowed ? &window_median : &median;
    if (with_box) p.post = {&box};
    return p;
  }
  std::unique_ptr<Engine> MakeEngine(const EngineOptions& o) const {
    auto e = std::make_unique<Engine>(o);
    for (const std::string& v : views)
      e->AddSource(std::move(RasterSource::Open(v, 1, o.block_size)).value());
    return e;
  }
  testing::SeamRunner Runner(Pipeline p) const {
    // The seam suite compares the main layer; the count layer is checked separately.
    return [this, p](const EngineOptions& o, const auto& sink) {
      return MakeEngine(o)->RunLayers(
          p, grid, [&](std::span<const core::Raster<float>> layers) { return sink(layers[0]); });
    };
  }
};

EngineOptions Base() {
  EngineOptions o;
  o.memory_budget = size_t{256} << 20;
  o.band_width = 128;  // several bands even at 64 px tiles: the band order is exercised too
  o.progress = false;
  return o;
}

TEST(EngineFusion, ThreeBranchMedianPlusFilterIsSeamless) {
  FusionFixture f;
  const auto results = testing::RunSeamSuite(f.Runner(f.Fused(true)), f.grid.full_window(), Base());
  testing::ExpectSeamless(results);
  // Negative control: without halos the fused pipeline shows seams in every variant.
  EngineOptions no_halo = Base();
  no_halo.drop_halo = true;
  EXPECT_EQ(testing::CountDiffering(
                testing::RunSeamSuite(f.Runner(f.Fused(true)), f.grid.full_window(), no_halo)),
            12);
}

TEST(EngineFusion, WindowedFusionWithItsOwnSourceIsSeamless) {
  // The fusion's window (radius 3) and the box filter's (2) both grow the branch windows; the
  // fusion reads source 0 itself. Tiled equals one tile in every variant; without halos not.
  FusionFixture f;
  const Pipeline p = f.Fused(true, false, /*windowed=*/true);
  EngineOptions o = Base();
  o.tile_size = 64;
  EXPECT_EQ(f.MakeEngine(o)->BranchWindow(p, {64, 64, 64, 64}), (core::Window{59, 59, 74, 74}));
  testing::ExpectSeamless(testing::RunSeamSuite(f.Runner(p), f.grid.full_window(), Base()));
  EngineOptions no_halo = Base();
  no_halo.drop_halo = true;
  EXPECT_EQ(
      testing::CountDiffering(testing::RunSeamSuite(f.Runner(p), f.grid.full_window(), no_halo)),
      12);
}

TEST(EngineFusion, ExtraLayersReachTheSinkAndTheFiles) {
  // The count layer: 3 where all views see the cell, 2 in view 1's hole; written as a second
  // file by RunToFiles, equal to what the sink received.
  FusionFixture f;
  EngineOptions o = Base();
  o.tile_size = 97;
  o.threads = 2;
  const Pipeline p = f.Fused(false);
  core::Raster<float> count(f.grid.full_window(), kNan);
  ASSERT_TRUE(f.MakeEngine(o)
                  ->RunLayers(p, f.grid,
                              [&](std::span<const core::Raster<float>> layers) {
                                EXPECT_EQ(layers.size(), 2u);
                                const core::Window& w = layers[1].window();
                                for (int64_t y = 0; y < w.height; ++y)
                                  for (int64_t x = 0; x < w.width; ++x)
                                    count(w.x0 + x, w.y0 + y) = layers[1](x, y);
                                return core::Status::Ok();
                              })
                  .ok());
  int64_t hist[4] = {0, 0, 0, 0};
  for (float v : count.values()) hist[std::clamp(static_cast<int>(v), 0, 3)] += 1;
  EXPECT_GT(hist[3], 333 * 270 / 2);
  EXPECT_GT(hist[2], 1000);
  const std::string dsm = f.dir / "fused.tif", cnt = f.dir / "count.tif";
  WriterOptions wo;
  wo.nodata = kNan;
  ASSERT_TRUE(f.MakeEngine(o)->RunToFiles(p, f.grid, {dsm, cnt}, {wo, wo}).ok());
  const core::Raster<float> back =
      core::Dataset::Open(cnt).value().ReadFloat(f.grid.full_window(), 1, kNan);
  EXPECT_EQ(testing::CompareRasters(count, back).differing, 0);
  // One path per layer, or nothing is written.
  core::Result<RunReport> bad = f.MakeEngine(o)->RunToFiles(p, f.grid, {dsm}, {wo});
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.message(), "internal: 2 output layers need as many paths and writer options");
}

TEST(EngineFusion, FusedIsTheMedianOfTheSingleBranchRuns) {
  FusionFixture f;
  EngineOptions o = Base();
  o.tile_size = 97;
  o.threads = 2;
  std::vector<core::Raster<float>> single;
  for (const AffineWarp* s : {&f.a, &f.b, &f.c}) {
    Pipeline p;
    p.branches = {s};
    auto r = testing::RunIntoRaster(f.Runner(p), o, f.grid.full_window());
    ASSERT_TRUE(r.ok()) << r.message();
    single.push_back(std::move(r->first));
  }
  auto fused = testing::RunIntoRaster(f.Runner(f.Fused(false)), o, f.grid.full_window());
  ASSERT_TRUE(fused.ok()) << fused.message();
  core::Raster<float> want(f.grid.full_window());
  for (size_t i = 0; i < want.size(); ++i) {
    std::vector<float> v;
    for (const core::Raster<float>& s : single) v.push_back(s.data()[i]);
    want.data()[i] = MedianOfFinite(v);
  }
  EXPECT_EQ(testing::CompareRasters(want, fused->first).differing, 0);
  // The three views really differ and the hole of view 1 leaves two values: the median of two
  // is their mean, distinct from either.
  int64_t two_valued = 0, finite = 0;
  for (size_t i = 0; i < want.size(); ++i) {
    finite += std::isfinite(want.data()[i]);
    two_valued += std::isfinite(single[0].data()[i]) && std::isnan(single[1].data()[i]) &&
                  std::isfinite(single[2].data()[i]);
  }
  EXPECT_GT(two_valued, 1000);
  EXPECT_GT(finite, 333 * 270 / 2);
  EXPECT_GT(testing::CompareRasters(single[0], single[2]).differing, 333 * 270 / 2);
  // One read stage per branch in the report, and the fusion's own time.
  EXPECT_TRUE(fused->second.stage_seconds.count("warp_b"));
  EXPECT_TRUE(fused->second.stage_seconds.count("median"));
}

TEST(EngineFusion, ErrorInOneBranchStopsTheRunWithTheTileId) {
  FusionFixture f;
  EngineOptions o = Base();
  o.tile_size = 64;
  o.threads = 2;
  core::Result<RunReport> r = f.MakeEngine(o)->RunLayers(
      f.Fused(true, /*failing=*/true), f.grid, [](const auto&) { return core::Status::Ok(); });
  ASSERT_FALSE(r.ok());
  // Pixel (200, 10) is in tile column 3, row 0 of the 6-wide tile grid; with the box halo the
  // branch windows of tiles 2 and 4 do not reach it (their needed windows end at 194 / start at
  // 254), so tile 3 is the only failing tile.
  EXPECT_EQ(r.message(), "tile 3 [192,0 64x64] in stage warp_c: synthetic failure");
}

TEST(EngineFusion, ErrorInOneBranchAsNodataWritesThatTileOnly) {
  FusionFixture f;
  EngineOptions o = Base();
  o.tile_size = 64;
  o.threads = 2;
  o.on_error = TileErrorPolicy::kNodata;
  auto got =
      testing::RunIntoRaster(f.Runner(f.Fused(true, /*failing=*/true)), o, f.grid.full_window());
  ASSERT_TRUE(got.ok()) << got.message();
  const RunReport& rep = got->second;
  EXPECT_EQ(rep.tiles, 30);
  EXPECT_EQ(rep.tiles_failed, 1);
  ASSERT_EQ(rep.errors.size(), 1u);
  EXPECT_EQ(rep.errors[0].tile, 3);
  EXPECT_EQ(rep.errors[0].message, "tile 3 [192,0 64x64] in stage warp_c: synthetic failure");
  // Tile 3 is NaN; every other pixel equals the run without the failure.
  o.on_error = TileErrorPolicy::kStop;
  auto ref = testing::RunIntoRaster(f.Runner(f.Fused(true)), o, f.grid.full_window());
  ASSERT_TRUE(ref.ok()) << ref.message();
  const core::Window t3{192, 0, 64, 64};
  int64_t bad = 0, nan_in_t3 = 0;
  for (int64_t y = 0; y < 270; ++y)
    for (int64_t x = 0; x < 333; ++x) {
      const float g = got->first(x, y), w = ref->first(x, y);
      if (t3.Contains(x, y)) {
        nan_in_t3 += std::isnan(g);
      } else {
        bad += !((std::isnan(g) && std::isnan(w)) || g == w);
      }
    }
  EXPECT_EQ(nan_in_t3, 64 * 64);
  EXPECT_EQ(bad, 0);
}

}  // namespace
}  // namespace sat2dsm::tiling

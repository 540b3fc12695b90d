// Median fusion: every cell against a reference median computed here (odd and even counts,
// min_count 1 and 2, NaN and nodata-value holes, an Int16 input), tiled == untiled through the
// seam suite, and the exact error messages for inputs that are not on one grid.
#include "stages/fusion/fusion.h"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "core/gdal_io.h"
#include "tests/stages/fusion/fusion_test_support.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::fusion {
namespace {

using namespace fixtures;  // NOLINT: the shared fusion test helpers

// Sizes around the insertion-sort limit and up to 300 (the adaptive median's K x |AW|), distinct
// values, heavy ties (whole numbers 0..4) and all equal, each with no hint, a hint near the
// median, one below and one above every value: always the sorted reference, bit for bit.
TEST(MedianOf, MatchesSortedReferenceForAnySizeTiesAndHint) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> z(-50, 50);
  std::uniform_int_distribution<int> tie(0, 4);
  int64_t cases = 0, differing = 0;
  for (size_t n = 1; n <= 300; n += n < 40 ? 1 : 7)
    for (int kind = 0; kind < 3; ++kind) {
      std::vector<float> v(n);
      for (float& x : v) x = kind == 0 ? z(rng) : kind == 1 ? static_cast<float>(tie(rng)) : 2.5f;
      const float want = ReferenceMedian(v, 1);
      for (float hint : {kNan, want + 0.01f, -1000.0f, 1000.0f}) {
        std::vector<float> w = v;
        ++cases;
        differing += SameBits(MedianOf(w, hint), want) ? 0 : 1;
        std::sort(w.begin(), w.end());
        std::vector<float> sorted = v;
        std::sort(sorted.begin(), sorted.end());
        EXPECT_EQ(w, sorted) << "MedianOf must only reorder the values (" << n << ")";
      }
    }
  EXPECT_EQ(differing, 0) << "of " << cases;
  EXPECT_GT(cases, 900);
  std::vector<float> none;
  EXPECT_TRUE(std::isnan(MedianOf(none)));
}

// Three inputs (37 x 23 cells, tiles of 16 so cells meet tile edges): input 1 Float32 with NaN
// holes, input 2 Float32 with nodata -9999 holes, input 3 Int16 with nodata -32768 holes.
TEST(Fusion, EveryCellIsTheMedianOfTheInputsValues) {
  testing::TempDir dir;
  const int64_t w = 37, h = 23;
  std::vector<core::Raster<float>> in = {Planted(w, h, 1, 0.3, false), Planted(w, h, 2, 0.3, false),
                                         Planted(w, h, 3, 0.3, true)};
  std::vector<std::string> paths = {dir / "a.tif", dir / "b.tif", dir / "c.tif"};
  core::WriteGeoTiff(paths[0], in[0], GridOptions()).ThrowIfError();
  {
    core::Raster<float> b = in[1];
    for (float& v : b.values())
      if (std::isnan(v)) v = -9999.0f;
    core::GeoTiffOptions o = GridOptions();
    o.nodata = -9999.0;
    core::WriteGeoTiff(paths[1], b, o).ThrowIfError();
  }
  {
    core::Raster<float> c = in[2];
    for (float& v : c.values())
      if (std::isnan(v)) v = -32768.0f;
    core::GeoTiffOptions o = GridOptions();
    o.nodata = -32768.0;
    const std::string f32 = dir / "c_f32.tif";
    core::WriteGeoTiff(f32, c, o).ThrowIfError();
    const std::string cmd = "gdal_translate -q -ot Int16 " + f32 + " " + paths[2];
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    core::Dataset ds = std::move(core::Dataset::Open(paths[2])).value();
    ASSERT_EQ(ds.data_type(), "Int16");
  }
  for (int min_count : {1, 2}) {
    SCOPED_TRACE(fmt::format("min_count {}", min_count));
    FusionOptions o;
    o.inputs = paths;
    o.out = dir / fmt::format("fused_{}.tif", min_count);
    o.min_count = min_count;
    const FusionRun r = std::move(RunFusion(o, Quiet(16))).value();
    const core::Raster<float> got = ReadAll(o.out);
    ASSERT_EQ(got.width(), w);
    ASSERT_EQ(got.height(), h);
    std::vector<int64_t> hist(4, 0), per_input(3, 0);
    int64_t valid = 0, differing = 0, even = 0;
    for (int64_t y = 0; y < h; ++y)
      for (int64_t x = 0; x < w; ++x) {
        std::vector<float> v = {in[0](x, y), in[1](x, y), in[2](x, y)};
        int k = 0;
        for (size_t i = 0; i < 3; ++i)
          if (std::isfinite(v[i])) ++k, ++per_input[i];
        ++hist[static_cast<size_t>(k)];
        const float want = ReferenceMedian(v, min_count);
        if (std::isfinite(want)) ++valid;
        if (k == 2 && std::isfinite(want)) ++even;
        if (!SameBits(got(x, y), want)) ++differing;
      }
    std::printf("min_count %d: cells with 0/1/2/3 values %lld/%lld/%lld/%lld, %lld written\n",
                min_count, static_cast<long long>(hist[0]), static_cast<long long>(hist[1]),
                static_cast<long long>(hist[2]), static_cast<long long>(hist[3]),
                static_cast<long long>(valid));
    EXPECT_EQ(differing, 0);
    EXPECT_GT(even, 50);      // the even-count (mean of two) rule is exercised
    EXPECT_GT(hist[0], 0);    // ... and cells without any value
    EXPECT_GT(hist[3], 100);  // ... and odd counts
    EXPECT_EQ(r.cells, w * h);
    EXPECT_EQ(r.valid_cells, valid);
    EXPECT_EQ(r.count_histogram, hist);
    EXPECT_EQ(r.input_valid_cells, per_input);
    EXPECT_GT(r.report.tiles, 4);
    // The report file next to the output.
    std::ifstream f(std::filesystem::path(o.out).replace_extension(".report.json"));
    ASSERT_TRUE(f.good());
    const nlohmann::json j = nlohmann::json::parse(f);
    EXPECT_EQ(j["method"], "median");
    EXPECT_EQ(j["min_count"], min_count);
    EXPECT_EQ(j["valid_cells"], valid);
    EXPECT_EQ(j["cells"], w * h);
    EXPECT_EQ(j["count_histogram"].get<std::vector<int64_t>>(), hist);
    EXPECT_EQ(j["inputs"][1]["path"], paths[1]);
    EXPECT_EQ(j["inputs"][1]["valid_cells"], per_input[1]);
    EXPECT_EQ(j["tiles"], r.report.tiles);
    core::Dataset ds = std::move(core::Dataset::Open(o.out)).value();
    EXPECT_EQ(ds.epsg(), 32631);
    EXPECT_EQ(ds.geotransform().c, GridOptions().transform->c);
    EXPECT_EQ(ds.data_type(), "Float32");
  }
}

// 700 x 500 cells, 4 inputs (counts 0 .. 4, even and odd): tiles of 64 / 97 / 256, 1 and 2
// threads, a tiny cache and shuffled order give the one-big-tile output bit for bit, and every
// run counts every cell once. (The stage has no halo, so the suite's drop_halo negative control
// would change nothing and is not run.)
TEST(Fusion, TiledEqualsUntiled) {
  testing::TempDir dir;
  const int64_t w = 700, h = 500;
  FusionOptions o;
  for (uint32_t k = 0; k < 4; ++k) {
    o.inputs.push_back(dir / fmt::format("in{}.tif", k));
    core::WriteGeoTiff(o.inputs.back(), Planted(w, h, 10 + k, 0.25, false), GridOptions())
        .ThrowIfError();
  }
  o.out = dir / "unused.tif";
  std::vector<std::vector<int64_t>> histograms;
  const testing::SeamRunner run =
      [&](const tiling::EngineOptions& e,
          const std::function<core::Status(const core::Raster<float>&)>& sink)
      -> core::Result<tiling::RunReport> {
    core::Result<FusionSetup> s = PrepareFusion(o, e);
    if (!s.ok()) return s.status();
    core::Result<tiling::RunReport> r = s->engine->Run(s->pipeline(), s->grid, sink);
    histograms.push_back(s->counts->histogram());
    return r;
  };
  const auto results = testing::RunSeamSuite(run, {0, 0, w, h}, Quiet());
  testing::ExpectSeamless(results);
  ASSERT_EQ(histograms.size(), results.size() + 1);
  for (const auto& hist : histograms) {
    int64_t sum = 0;
    for (int64_t c : hist) sum += c;
    EXPECT_EQ(sum, w * h);
    EXPECT_EQ(hist, histograms[0]);
  }
  EXPECT_GT(histograms[0][2], 10000);  // even counts are common
  EXPECT_FALSE(std::filesystem::exists(o.out));
}

// The checks, all before anything is written: the full message of each.
class FusionErrors : public ::testing::Test {
 protected:
  void SetUp() override {
    a_ = dir_ / "a.tif";
    b_ = dir_ / "b.tif";
    core::WriteGeoTiff(a_, Planted(40, 30, 1, 0.1, false), GridOptions()).ThrowIfError();
    core::WriteGeoTiff(b_, Planted(40, 30, 2, 0.1, false), GridOptions()).ThrowIfError();
  }
  std::string Error(const std::vector<std::string>& inputs, int min_count = 1) {
    FusionOptions o;
    o.inputs = inputs;
    o.out = dir_ / "fused.tif";
    o.min_count = min_count;
    core::Result<FusionRun> r = RunFusion(o, Quiet());
    EXPECT_FALSE(std::filesystem::exists(o.out)) << "an output was left behind";
    EXPECT_FALSE(std::filesystem::exists(dir_ / "fused.report.json"));
    return r.ok() ? "(no error)" : r.message();
  }
  testing::TempDir dir_;
  std::string a_, b_;
};

const std::string kHint =
    "the DSMs to fuse must be on one grid: make them with the same `sat2dsm dsm --aoi-utm XMIN "
    "YMIN XMAX YMAX --epsg N --resolution M`";

TEST_F(FusionErrors, FewerThanTwoInputs) {
  EXPECT_EQ(Error({a_}), "fuse: give at least 2 input DSMs (got 1)");
}

TEST_F(FusionErrors, MinCountOutOfRange) {
  EXPECT_EQ(Error({a_, b_}, 0), "--min-count 0: give a number of inputs from 1 to 2");
  EXPECT_EQ(Error({a_, b_}, 3), "--min-count 3: give a number of inputs from 1 to 2");
}

TEST_F(FusionErrors, InputDoesNotOpen) {
  const std::string missing = dir_ / "missing.tif";
  EXPECT_EQ(Error({a_, missing}), missing + ": no such file (check the path)");
  const std::string text = dir_ / "notes.tif";
  std::ofstream(text) << "not a raster\n";
  const std::string msg = Error({a_, text});
  EXPECT_EQ(msg.rfind(text + ": cannot open as a raster (", 0), 0u) << msg;
}

TEST_F(FusionErrors, SizeDiffers) {
  const std::string c = dir_ / "c.tif";
  core::WriteGeoTiff(c, Planted(41, 30, 3, 0.1, false), GridOptions()).ThrowIfError();
  EXPECT_EQ(Error({a_, b_, c}), c + " is 41 x 30 cells but " + a_ + " is 40 x 30: " + kHint);
}

TEST_F(FusionErrors, GeotransformDiffers) {
  const std::string c = dir_ / "c.tif";
  core::WriteGeoTiff(c, Planted(40, 30, 3, 0.1, false), GridOptions(32631, kX0 + 0.25))
      .ThrowIfError();
  EXPECT_EQ(Error({a_, c}), c + " has the geotransform (500000.25, 0.5, 0, 4650000, 0, -0.5) but " +
                                a_ + " has (500000, 0.5, 0, 4650000, 0, -0.5): " + kHint);
  // Within 1e-9 relative (here 1e-7 m on 5e5 m) it is the same grid.
  const std::string d = dir_ / "d.tif";
  core::WriteGeoTiff(d, Planted(40, 30, 4, 0.1, false), GridOptions(32631, kX0 + 1e-7))
      .ThrowIfError();
  FusionOptions o;
  o.inputs = {a_, d};
  o.out = dir_ / "same_grid.tif";
  EXPECT_TRUE(RunFusion(o, Quiet()).ok());
}

TEST_F(FusionErrors, CrsDiffers) {
  const std::string c = dir_ / "c.tif";
  core::WriteGeoTiff(c, Planted(40, 30, 3, 0.1, false), GridOptions(32632)).ThrowIfError();
  EXPECT_EQ(Error({a_, c}), c + " is in EPSG:32632 but " + a_ + " is in EPSG:32631: " + kHint);
}

TEST_F(FusionErrors, InputWithoutCrs) {
  const std::string c = dir_ / "c.tif";
  core::GeoTiffOptions o = GridOptions();
  o.wkt.clear();
  core::WriteGeoTiff(c, Planted(40, 30, 3, 0.1, false), o).ThrowIfError();
  EXPECT_EQ(Error({a_, c}),
            c + ": the DSM has no CRS; assign its grid's (gdal_edit.py -a_srs EPSG:N " + c + ")");
}

TEST_F(FusionErrors, InputWithoutGeotransform) {
  const std::string c = dir_ / "c.tif";
  core::GeoTiffOptions o;
  core::WriteGeoTiff(c, Planted(40, 30, 3, 0.1, false), o).ThrowIfError();
  EXPECT_EQ(Error({a_, c}), c + ": the DSM has no geotransform (it must be georeferenced)");
}

TEST_F(FusionErrors, OutputIsAnInput) {
  FusionOptions o;
  o.inputs = {a_, b_};
  o.out = b_;
  EXPECT_EQ(RunFusion(o, Quiet()).message(),
            "fuse: --out " + b_ + " is also input 2; write the fused DSM to a new file");
  EXPECT_TRUE(std::filesystem::exists(b_));
}

}  // namespace
}  // namespace sat2dsm::stages::fusion

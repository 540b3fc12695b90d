// sat2dsm fuse: three per-pair DSMs of the tiny simulated scene (sat2dsm dsm with the simulator's
// exact cameras) fused by the CLI, against the truth; the CLI's errors (exit 1, no output left).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/gdal_io.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/evaluate.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"
#include "tiling/tile_grid.h"

namespace sat2dsm {
namespace {

// Accuracy as is (exact cameras: no alignment) against the truth.
evaluation::ErrorStats Accuracy(const std::string& dsm, const std::string& truth) {
  evaluation::EvaluateOptions eo;
  eo.align.method = evaluation::AlignMethod::kNone;
  return std::move(evaluation::Evaluate(evaluation::LoadDem(dsm).value(),
                                        evaluation::LoadDem(truth).value(), eo))
      .value()
      .accuracy.all;
}

TEST(FuseCli, FusedDsmOfThreePairsAgainstTruth) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  // Both DSMs on the truth grid (200 x 200 cells at 0.5 m), so they share one grid.
  const std::string grid =
      " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution "
      "0.5 --threads 2 --memory-budget 512M --no-progress";
  const std::vector<std::pair<int, int>> pairs = {{2, 3}, {3, 4}, {1, 3}};
  std::vector<std::string> dsms;
  std::vector<evaluation::ErrorStats> acc;
  for (const auto& [i, j] : pairs) {
    dsms.push_back(out / ("pair_" + std::to_string(i) + std::to_string(j) + ".tif"));
    const testing::CommandResult r =
        testing::RunCli("dsm " + s.img(i) + " " + s.img(j) + " --orientation " + s.orientation() +
                        " --out " + dsms.back() + grid);
    ASSERT_EQ(r.exit_code, 0) << r.out;
    acc.push_back(Accuracy(dsms.back(), s.truth()));
  }
  std::string all;
  for (const std::string& d : dsms) all += d + " ";
  const std::string fused = out / "fused.tif";
  const testing::CommandResult r =
      testing::RunCli("fuse " + all + " --out " + fused +
                      " --tile-size 64 --threads 2 --memory-budget 256M --no-progress");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find(fused + ": median of 3 DSMs, 40000 cells, "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("16 tiles (0 failed)"), std::string::npos) << r.out;
  const evaluation::ErrorStats f = Accuracy(fused, s.truth());
  for (size_t k = 0; k < pairs.size(); ++k)
    std::printf("img_0%d/img_0%d: nmad %.3f m, rmse %.3f m, |err| < 1 m %.1f%%, no data %.1f%%\n",
                pairs[k].first, pairs[k].second, acc[k].nmad, acc[k].rmse,
                100 * acc[k].completeness_1, 100 * acc[k].nodata_fraction);
  std::printf("fused: nmad %.3f m, rmse %.3f m, |err| < 1 m %.1f%%, no data %.1f%%\n", f.nmad,
              f.rmse, 100 * f.completeness_1, 100 * f.nodata_fraction);
  const auto best = [&](auto field, bool lower) {
    double b = field(acc[0]);
    for (const auto& a : acc) b = lower ? std::min(b, field(a)) : std::max(b, field(a));
    return b;
  };
  const double best_nmad = best([](const auto& a) { return a.nmad; }, true);
  const double best_rmse = best([](const auto& a) { return a.rmse; }, true);
  const double best_c1 = best([](const auto& a) { return a.completeness_1; }, false);
  const double least_nodata = best([](const auto& a) { return a.nodata_fraction; }, true);
  // Measured (seed 1): inputs nmad 0.310 / 0.370 / 0.251 m, rmse 2.135 / 2.344 / 2.043 m,
  // |err| < 1 m 73.4 / 70.3 / 70.9 %, no data 14.5 / 14.1 / 15.5 %; fused nmad 0.237 m, rmse
  // 2.283 m, |err| < 1 m 79.5 %, no data 3.5 %. The median beats the best pair in NMAD and
  // completeness; its RMSE is 0.24 m above the best pair's because min_count 1 also keeps the
  // cells only one pair saw (occlusion borders next to walls), which no input had all of.
  EXPECT_LE(f.nmad, best_nmad);
  EXPECT_LT(f.nmad, 0.245);
  EXPECT_LE(f.rmse, best_rmse + 0.30);
  EXPECT_GE(f.completeness_1, best_c1 + 0.05);
  EXPECT_LE(f.nodata_fraction, least_nodata);  // the union of the inputs' cells (min_count 1)
  EXPECT_LT(f.nodata_fraction, 0.04);

  // The report: per-input valid cells and the histogram add up.
  std::ifstream rf(out / "fused.report.json");
  ASSERT_TRUE(rf.good());
  const nlohmann::json j = nlohmann::json::parse(rf);
  EXPECT_EQ(j["command"], "fuse");
  EXPECT_EQ(j["method"], "median");
  EXPECT_EQ(j["cells"], 40000);
  const auto hist = j["count_histogram"].get<std::vector<int64_t>>();
  ASSERT_EQ(hist.size(), 4u);
  EXPECT_EQ(hist[0] + hist[1] + hist[2] + hist[3], 40000);
  EXPECT_EQ(j["valid_cells"].get<int64_t>(), hist[1] + hist[2] + hist[3]);
  int64_t input_cells = 0;
  for (const auto& in : j["inputs"]) input_cells += in["valid_cells"].get<int64_t>();
  EXPECT_EQ(input_cells, hist[1] + 2 * hist[2] + 3 * hist[3]);
  EXPECT_NEAR(static_cast<double>(hist[0]) / 40000, f.nodata_fraction, 1e-12);
  core::Dataset d = std::move(core::Dataset::Open(fused)).value();
  EXPECT_EQ(d.metadata("IMAGE_STRUCTURE")["LAYOUT"], "COG");
  EXPECT_EQ(d.metadata()["SAT2DSM_PRODUCT"], "dsm");
  EXPECT_EQ(d.metadata()["SAT2DSM_HEIGHTS"], "metres above the WGS84 ellipsoid");
  EXPECT_EQ(d.epsg(), 32611);

  // min_count 2: the cells at least two pairs saw.
  const testing::CommandResult r2 = testing::RunCli("fuse " + all + " --out " + (out / "both.tif") +
                                                    " --min-count 2 --no-progress");
  ASSERT_EQ(r2.exit_code, 0) << r2.out;
  // Measured: nmad 0.219 m, rmse 1.955 m, |err| < 1 m 74.6 %, no data 12.3 %: better than the
  // best pair in all four.
  const evaluation::ErrorStats f2 = Accuracy(out / "both.tif", s.truth());
  std::printf("fused, min count 2: nmad %.3f m, rmse %.3f m, |err| < 1 m %.1f%%, no data %.1f%%\n",
              f2.nmad, f2.rmse, 100 * f2.completeness_1, 100 * f2.nodata_fraction);
  EXPECT_LE(f2.nmad, best_nmad - 0.02);
  EXPECT_LE(f2.rmse, best_rmse - 0.05);
  EXPECT_GE(f2.completeness_1, best_c1 + 0.005);
  EXPECT_LE(f2.nodata_fraction, least_nodata);
  std::ifstream rf2(out / "both.report.json");
  EXPECT_EQ(nlohmann::json::parse(rf2)["valid_cells"].get<int64_t>(), hist[2] + hist[3]);
}

TEST(FuseCli, ErrorsExitOneAndLeaveNoOutput) {
  testing::TempDir dir;
  core::GeoTiffOptions o;
  o.wkt = tiling::WktFromEpsg(32611).value();
  o.transform = core::GeoTransform::NorthUp(361950, 3796450, 0.5);
  const std::string a = dir / "a.tif", b = dir / "b.tif", out = dir / "fused.tif";
  core::WriteGeoTiff(a, core::Raster<float>(20, 10, 5.0f), o).ThrowIfError();
  o.transform = core::GeoTransform::NorthUp(361950, 3796450, 1.0);
  core::WriteGeoTiff(b, core::Raster<float>(20, 10, 6.0f), o).ThrowIfError();
  const std::string missing = dir / "missing.tif";
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"fuse " + a + " --out " + out, "error: fuse: give at least 2 input DSMs (got 1)\n"},
      {"fuse " + a + " " + missing + " --out " + out,
       "error: " + missing + ": no such file (check the path)\n"},
      {"fuse " + a + " " + a + " --min-count 3 --out " + out,
       "error: --min-count 3: give a number of inputs from 1 to 2\n"},
      {"fuse " + a + " " + b + " --out " + out,
       "error: " + b + " has the geotransform (361950, 1, 0, 3796450, 0, -1) but " + a +
           " has (361950, 0.5, 0, 3796450, 0, -0.5): the DSMs to fuse must be on one grid: make "
           "them with the same `sat2dsm dsm --aoi-utm XMIN YMIN XMAX YMAX --epsg N "
           "--resolution M`\n"},
  };
  for (const auto& [args, want] : cases) {
    const testing::CommandResult r = testing::RunCli(args + " --no-progress");
    EXPECT_EQ(r.exit_code, 1) << args;
    // The last line is the error (log lines may come before it).
    const size_t at = r.out.rfind("error: ");
    ASSERT_NE(at, std::string::npos) << r.out;
    EXPECT_EQ(r.out.substr(at), want) << args;
    EXPECT_FALSE(std::filesystem::exists(out)) << args;
    EXPECT_FALSE(std::filesystem::exists(dir / "fused.report.json")) << args;
  }
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()),
                          std::filesystem::directory_iterator()),
            2);  // a.tif and b.tif only: no partial files
}

}  // namespace
}  // namespace sat2dsm

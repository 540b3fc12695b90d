// sat2dsm fuse: three per-pair DSMs of the tiny simulated scene (sat2dsm dsm with the simulator's
// exact cameras) fused by the CLI against the truth, by the median and by the adaptive median
// guided by an orthophoto; the CLI's errors (exit 1, no output left).
#include <fmt/format.h>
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

// Both DSMs and the orthophotos on the truth grid (200 x 200 cells at 0.5 m), so they share one
// grid.
const char kGrid[] =
    " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 --threads 2 "
    "--memory-budget 512M --no-progress";

// The DSMs of three pairs of the tiny scene (exact cameras) and their accuracy, made once per test
// process (both tests fuse them).
struct PairDsms {
  testing::TempDir dir;
  std::vector<std::pair<int, int>> pairs = {{2, 3}, {3, 4}, {1, 3}};
  std::vector<std::string> dsms;
  std::vector<evaluation::ErrorStats> acc;
  std::string all;  // the DSM paths, space separated
};

const PairDsms& Pairs() {
  static const PairDsms* p = [] {
    const testing::TinyScene& s = testing::Tiny();
    auto* d = new PairDsms;
    for (const auto& [i, j] : d->pairs) {
      d->dsms.push_back(d->dir / ("pair_" + std::to_string(i) + std::to_string(j) + ".tif"));
      const testing::CommandResult r =
          testing::RunCli("dsm " + s.img(i) + " " + s.img(j) + " --orientation " + s.orientation() +
                          " --out " + d->dsms.back() + kGrid);
      if (r.exit_code != 0) throw core::Error("dsm failed: " + r.out);
      d->acc.push_back(Accuracy(d->dsms.back(), s.truth()));
      d->all += d->dsms.back() + " ";
    }
    return d;
  }();
  return *p;
}

// The best of the pairs in one figure (lower or higher is better).
double BestPair(double (*field)(const evaluation::ErrorStats&), bool lower) {
  const auto& acc = Pairs().acc;
  double b = field(acc[0]);
  for (const auto& a : acc) b = lower ? std::min(b, field(a)) : std::max(b, field(a));
  return b;
}

TEST(FuseCli, FusedDsmOfThreePairsAgainstTruth) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  const PairDsms& p = Pairs();
  const std::vector<std::pair<int, int>>& pairs = p.pairs;
  const std::vector<evaluation::ErrorStats>& acc = p.acc;
  const std::string& all = p.all;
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
  const double best_nmad = BestPair([](const evaluation::ErrorStats& a) { return a.nmad; }, true);
  const double best_rmse = BestPair([](const evaluation::ErrorStats& a) { return a.rmse; }, true);
  const double best_c1 =
      BestPair([](const evaluation::ErrorStats& a) { return a.completeness_1; }, false);
  const double least_nodata =
      BestPair([](const evaluation::ErrorStats& a) { return a.nodata_fraction; }, true);
  // Measured (seed 1, with the matcher knowing the epipolar no-data margins, sgm::MatchTile's
  // masks): inputs nmad 0.335 / 0.350 / 0.220 m, rmse 1.904 / 2.446 / 1.659 m, |err| < 1 m
  // 73.9 / 69.7 / 68.2 %, no data 15.3 / 16.6 / 23.9 %; fused nmad 0.229 m, rmse 2.060 m,
  // |err| < 1 m 80.1 %, no data 5.9 %. The median beats every pair in completeness (6.2 points
  // above the best under 1 m, a quarter of the no data); its NMAD is 0.009 m above that of
  // img_01/img_03, which leaves 24% of the cells empty, and its RMSE 0.40 m above it: min_count 1
  // keeps the cells only one pair saw (occlusion borders next to walls), which that pair drops.
  // (Before the masks: img_01/img_03 0.208 m, 1.496 m, 26.9 % no data; fused 0.224 m, 2.062 m.)
  EXPECT_LE(f.nmad, best_nmad + 0.025);
  EXPECT_LT(f.nmad, 0.235);
  EXPECT_LE(f.rmse, best_rmse + 0.45);
  EXPECT_GE(f.completeness_1, best_c1 + 0.05);
  EXPECT_LE(f.nodata_fraction, least_nodata);  // the union of the inputs' cells (min_count 1)
  EXPECT_LT(f.nodata_fraction, 0.065);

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
  // Measured: nmad 0.215 m, rmse 1.710 m, |err| < 1 m 74.3 %, no data 14.9 %: within 0.005 m of
  // the best pair's NMAD, above the best completeness at 0.62 of img_01/img_03's no data; RMSE
  // 0.05 m above img_01/img_03's (which keeps only its 76% most confident cells). Before the
  // matcher's masks: 0.209 m, 1.702 m, 73.7 %, 16.2 %.
  const evaluation::ErrorStats f2 = Accuracy(out / "both.tif", s.truth());
  std::printf("fused, min count 2: nmad %.3f m, rmse %.3f m, |err| < 1 m %.1f%%, no data %.1f%%\n",
              f2.nmad, f2.rmse, 100 * f2.completeness_1, 100 * f2.nodata_fraction);
  EXPECT_LE(f2.nmad, best_nmad + 0.01);
  EXPECT_LE(f2.rmse, best_rmse + 0.25);
  EXPECT_GE(f2.completeness_1, best_c1 - 0.01);
  EXPECT_LE(f2.nodata_fraction, 0.17);
  std::ifstream rf2(out / "both.report.json");
  EXPECT_EQ(nlohmann::json::parse(rf2)["valid_cells"].get<int64_t>(), hist[2] + hist[3]);
}

// The adaptive median on the same three pair DSMs, guided by the orthophoto of the most nadir view
// made on the median-fused DSM (on the same grid), against the median and the best pair; then a
// few sigma_s / sigma_c / gamma around the defaults.
TEST(FuseCli, AdaptiveFusionGuidedByAnOrthophoto) {
  const testing::TinyScene& s = testing::Tiny();
  const PairDsms& p = Pairs();
  testing::TempDir out;
  const std::string median = out / "median.tif", ortho = out / "ortho.tif";
  ASSERT_EQ(testing::RunCli("fuse " + p.all + " --out " + median + " --no-progress").exit_code, 0);
  size_t nadir = 0;
  for (size_t v = 0; v < s.plan.views.size(); ++v)
    if (s.plan.views[v].sat_elevation_deg > s.plan.views[nadir].sat_elevation_deg) nadir = v;
  const testing::CommandResult o =
      testing::RunCli("ortho " + s.img(static_cast<int>(nadir) + 1) + " --dem " + median +
                      " --orientation " + s.orientation() + " --out " + ortho + kGrid);
  ASSERT_EQ(o.exit_code, 0) << o.out;
  const auto fuse = [&](const std::string& name, const std::string& options) {
    const std::string path = out / name;
    const testing::CommandResult r =
        testing::RunCli("fuse " + p.all + " --fusion adaptive --guide " + ortho + " --out " + path +
                        options + " --tile-size 64 --threads 2 --no-progress");
    EXPECT_EQ(r.exit_code, 0) << r.out;
    EXPECT_NE(r.out.find(path + ": adaptive median of 3 DSMs, 40000 cells, "), std::string::npos)
        << r.out;
    return Accuracy(path, s.truth());
  };
  const auto line = [](const char* what, const evaluation::ErrorStats& e) {
    std::printf("%-34s rmse %.3f m, nmad %.3f m, |err| < 1 m %.1f%%, no data %.1f%%\n", what,
                e.rmse, e.nmad, 100 * e.completeness_1, 100 * e.nodata_fraction);
  };
  const evaluation::ErrorStats m = Accuracy(median, s.truth());
  const evaluation::ErrorStats a = fuse("adaptive.tif", "");
  std::printf("guide: img_0%zu (elevation %.1f deg)\n", nadir + 1,
              s.plan.views[nadir].sat_elevation_deg);
  for (size_t k = 0; k < p.pairs.size(); ++k)
    line(fmt::format("img_0{}/img_0{}", p.pairs[k].first, p.pairs[k].second).c_str(), p.acc[k]);
  line("median", m);
  line("adaptive (defaults)", a);
  // Measured (seed 1, guide img_01): median rmse 2.060 m, nmad 0.229 m, |err| < 1 m 80.1 %, no
  // data 5.9 %; adaptive rmse 2.036 m, nmad 0.133 m, 82.5 %, 5.9 % (before the matcher's masks of
  // no data: median 2.062 / 0.224 m, 80.4 %; adaptive 2.050 / 0.140 m, 82.5 %; before SGM gave
  // coarse holes the full range: median 2.283 / 0.237 m, 79.5 %; adaptive 2.294 / 0.155 m). The
  // adaptive median cuts the NMAD by a third and adds 2 points under 1 m; its RMSE stays within
  // 0.02 m of the median's (the RMSE is the few metres-large errors at walls and single-pair
  // occlusion borders that every pair shares, which no median over neighbours repairs). Margins:
  // about a quarter of each gap.
  EXPECT_LE(a.nmad, m.nmad - 0.06);
  EXPECT_LT(a.nmad, 0.17);
  EXPECT_GE(a.completeness_1, m.completeness_1 + 0.015);
  EXPECT_LE(a.rmse, m.rmse + 0.04);
  EXPECT_LE(a.nodata_fraction, m.nodata_fraction + 1e-3);  // the same cells get a height
  EXPECT_LE(a.nmad, BestPair([](const evaluation::ErrorStats& e) { return e.nmad; }, true) - 0.05);
  EXPECT_GE(
      a.completeness_1,
      BestPair([](const evaluation::ErrorStats& e) { return e.completeness_1; }, false) + 0.07);
  // Around the defaults (measured: nmad 0.119-0.161 m, rmse 2.013-2.054 m): the gain does not
  // hang on the tuning; the RMSE moves by a few centimetres either way, too little to choose
  // defaults by.
  for (const char* options :
       {" --sigma-s 2.5", " --sigma-s 1.5", " --sigma-c 6", " --sigma-c 24", " --gamma 0.3",
        " --gamma 0.7", " --gamma 0.1", " --fusion-radius 5 --sigma-s 6 --gamma 0.3"}) {
    const evaluation::ErrorStats e = fuse("sweep.tif", options);
    line(options, e);
    EXPECT_LE(e.nmad, m.nmad - 0.05) << options;
    EXPECT_LE(std::fabs(e.rmse - m.rmse), 0.05) << options;
  }

  // The report records the method and its options.
  std::ifstream rf(out / "adaptive.report.json");
  ASSERT_TRUE(rf.good());
  const nlohmann::json j = nlohmann::json::parse(rf);
  EXPECT_EQ(j["method"], "adaptive");
  EXPECT_EQ(j["adaptive"]["guide"], ortho);
  EXPECT_EQ(j["adaptive"]["guide_bands"], 1);
  EXPECT_EQ(j["adaptive"]["radius"], 3);
  EXPECT_EQ(j["adaptive"]["sigma_s"], 4.0);
  EXPECT_EQ(j["adaptive"]["sigma_c"], 12.0);
  EXPECT_EQ(j["adaptive"]["gamma"], 0.5);
  const auto range = j["adaptive"]["guide_range"].get<std::vector<double>>();
  ASSERT_EQ(range.size(), 2u);
  EXPECT_GT(range[1], range[0]);
  EXPECT_NEAR(j["adaptive"]["sigma_c_guide_units"].get<double>(),
              12.0 * (range[1] - range[0]) / 255, 1e-9);
  core::Dataset d = std::move(core::Dataset::Open(out / "adaptive.tif")).value();
  EXPECT_NE(d.metadata()["SAT2DSM_FUSION"].find("adaptive median of 3 DSMs guided by ortho.tif"),
            std::string::npos);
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
      {"fuse " + a + " " + a + " --fusion adaptive --out " + out,
       "error: fuse: --fusion adaptive needs --guide ORTHO.tif (an orthophoto on the DSMs' grid, "
       "e.g. `sat2dsm ortho IMAGE --dem DSM.tif` with the DSMs' --aoi-utm, --epsg and "
       "--resolution)\n"},
      {"fuse " + a + " " + a + " --guide " + b + " --out " + out,
       "error: fuse: --guide " + b +
           " is used only with --fusion adaptive (the median needs none)\n"},
      {"fuse " + a + " " + a + " --fusion adaptive --guide " + b + " --out " + out,
       "error: " + b + " has the geotransform (361950, 1, 0, 3796450, 0, -1) but " + a +
           " has (361950, 0.5, 0, 3796450, 0, -0.5): the guide must be on the DSMs' grid: make "
           "it with `sat2dsm ortho IMAGE --dem DSM.tif --aoi-utm XMIN YMIN XMAX YMAX --epsg N "
           "--resolution M` of the DSMs' grid\n"},
      {"fuse " + a + " " + a + " --fusion adaptive --guide " + a + " --out " + out,
       "error: " + a +
           ": the guide is flat (grey levels 5 .. 5): it cannot steer the adaptive "
           "median; use --fusion median\n"},
      {"fuse " + a + " " + a + " --fusion adaptive --guide " + a + " --gamma 0 --out " + out,
       "error: --gamma 0: give a weight threshold > 0 (the paper's 0.5; >= 1 keeps the centre "
       "cell only)\n"},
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

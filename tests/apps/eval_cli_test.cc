// sat2dsm eval: the JSON interface, pictures, exit codes and error lines, run as a user would.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <ogr_spatialref.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/gdal_io.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

using testing::DataPath;
using testing::RunCli;
using testing::TempDir;

std::string Utm31Wkt() {
  OGRSpatialReference s;
  s.importFromEPSG(32631);
  char* w = nullptr;
  s.exportToWkt(&w);
  std::string out = w;
  CPLFree(w);
  return out;
}

// A 2 m grid of a smooth hilly surface, origin (x0, y0), optionally lifted by dz metres and with
// the terrain shifted by (sx, sy) metres: value(q) = terrain(q + s) + dz.
void WriteSurface(const std::string& path, double x0, double y0, int w, int h, double sx, double sy,
                  double dz, const std::string& wkt, bool all_nodata = false) {
  core::Raster<float> r(w, h);
  const core::GeoTransform gt = core::GeoTransform::NorthUp(x0, y0, 2.0);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double gx, gy;
      gt.PixelToGeo(x + 0.5, y + 0.5, gx, gy);
      const double u = gx + sx - 500000, v = gy + sy - 4800000;
      r(x, y) = all_nodata ? -9999.0f
                           : static_cast<float>(100 + 20 * std::sin(u / 31.0) * std::cos(v / 43.0) +
                                                10 * std::sin((u + 2 * v) / 57.0) + dz);
    }
  core::GeoTiffOptions o;
  o.wkt = wkt;
  o.transform = gt;
  o.nodata = -9999.0;
  ASSERT_TRUE(core::WriteGeoTiff(path, r, o).ok());
}

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

TEST(EvalCli, SyntheticShiftToJsonFile) {
  TempDir d;
  WriteSurface(d / "truth.tif", 500000, 4800000, 160, 150, 0, 0, 0, Utm31Wkt());
  // The DSM's terrain is displaced: moved by (3 m, -5 m) and lowered 0.7 m it matches the truth.
  WriteSurface(d / "dsm.tif", 500010, 4799990, 140, 130, 3.0, -5.0, -0.7, Utm31Wkt());
  const auto r = RunCli("--log-level warn eval " + d / "dsm.tif" + " " + d / "truth.tif" +
                        " --json " + d / "report.json");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_THAT(r.out, ::testing::StartsWith("shift dx 1.49"));  // 1.5 px = 3 m
  EXPECT_THAT(r.out, ::testing::HasSubstr("; report " + d / "report.json"));
  const nlohmann::json j = ReadJson(d / "report.json");
  EXPECT_NEAR(j["dx"].get<double>(), 3.0, 0.03);  // metres: the truth CRS is UTM
  EXPECT_NEAR(j["dy"].get<double>(), -5.0, 0.03);
  EXPECT_NEAR(j["dx_px"].get<double>(), 1.5, 0.015);
  EXPECT_NEAR(j["dy_px"].get<double>(), 2.5, 0.015);
  EXPECT_NEAR(j["dz"].get<double>(), 0.7, 0.01);
  EXPECT_LT(j["rmse"].get<double>(), 0.05);
  EXPECT_EQ(j["xy_units"], "metre");
  EXPECT_EQ(j["method"], "lsq");
  EXPECT_EQ(j["blunder_m"], 6.0);
  for (const char* k : {"rmse", "mean", "median", "mae", "nmad", "p90", "p99", "completeness_0.5m",
                        "completeness_1m", "completeness_2m", "nodata_fraction", "count"}) {
    EXPECT_TRUE(j.contains(k)) << k;
    for (const auto& [cls, stats] : j["per_slope"].items()) EXPECT_TRUE(stats.contains(k)) << cls;
  }
  EXPECT_EQ(j["per_slope"].size(), 5u);
}

TEST(EvalCli, PrintsJsonWithoutJsonFile) {
  TempDir d;
  WriteSurface(d / "truth.tif", 500000, 4800000, 80, 80, 0, 0, 0, Utm31Wkt());
  WriteSurface(d / "dsm.tif", 500000, 4800000, 80, 80, 0, 0, 2.0, Utm31Wkt());
  const auto r =
      RunCli("--log-level off eval " + d / "dsm.tif" + " " + d / "truth.tif" + " --align none");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["dz"], 0.0);
  EXPECT_NEAR(j["mean"].get<double>(), 2.0, 1e-4);
  EXPECT_NEAR(j["rmse"].get<double>(), 2.0, 1e-4);
  // Errors are 2 m up to float rounding: almost none is strictly below 2 m.
  EXPECT_LT(j["completeness_2m"].get<double>(), 0.01);
  EXPECT_EQ(j["completeness_1m"], 0.0);
}

// --fill-holes scores every truth cell, as the seed's "RMSE of all the points": a flat site at
// 100 m with a 10 m building of 20 x 20 cells, whose cells the DSM lacks. Scored on its valid
// cells the DSM is exact; filled from the ground around the hole (inverse distance of 100 m
// values: 100 m), the building's 400 cells are 10 m low, so RMSE = 10 * sqrt(400 / 6400) = 2.5 m.
TEST(EvalCli, FillHolesScoresEveryTruthCell) {
  TempDir d;
  const core::GeoTransform gt = core::GeoTransform::NorthUp(500000, 4800000, 1.0);
  core::Raster<float> truth(80, 80), dsm(80, 80);
  for (int y = 0; y < 80; ++y)
    for (int x = 0; x < 80; ++x) {
      const bool building = x >= 30 && x < 50 && y >= 30 && y < 50;
      truth(x, y) = building ? 110.0f : 100.0f;
      dsm(x, y) = building ? -9999.0f : 100.0f;
    }
  core::GeoTiffOptions o;
  o.wkt = Utm31Wkt();
  o.transform = gt;
  o.nodata = -9999.0;
  ASSERT_TRUE(core::WriteGeoTiff(d / "truth.tif", truth, o).ok());
  ASSERT_TRUE(core::WriteGeoTiff(d / "dsm.tif", dsm, o).ok());
  const std::string base =
      "--log-level off eval " + d / "dsm.tif" + " " + d / "truth.tif" + " --align none";
  const auto holes = RunCli(base);
  ASSERT_EQ(holes.exit_code, 0) << holes.out;
  const nlohmann::json h = nlohmann::json::parse(holes.out);
  EXPECT_EQ(h["count"], 6000);
  EXPECT_DOUBLE_EQ(h["nodata_fraction"].get<double>(), 400.0 / 6400.0);
  EXPECT_EQ(h["rmse"], 0.0);
  EXPECT_FALSE(h.contains("filled_dsm_cells"));
  const auto filled = RunCli(base + " --fill-holes 20");
  ASSERT_EQ(filled.exit_code, 0) << filled.out;
  const nlohmann::json f = nlohmann::json::parse(filled.out);
  EXPECT_EQ(f["count"], 6400);
  EXPECT_EQ(f["nodata_fraction"], 0.0);
  EXPECT_EQ(f["filled_dsm_cells"], 400);
  EXPECT_NEAR(f["rmse"].get<double>(), 2.5, 1e-5);
  EXPECT_NEAR(f["mean"].get<double>(), -10.0 * 400 / 6400, 1e-5);
  // The search reaches 5 cells: the hole's centre (10 cells from its edge) stays empty.
  const auto part = RunCli(base + " --fill-holes 5");
  ASSERT_EQ(part.exit_code, 0) << part.out;
  const nlohmann::json q = nlohmann::json::parse(part.out);
  EXPECT_GT(q["filled_dsm_cells"].get<int>(), 0);
  EXPECT_LT(q["filled_dsm_cells"].get<int>(), 400);
  EXPECT_EQ(q["count"], 6000 + q["filled_dsm_cells"].get<int>());
}

TEST(EvalCli, SrtmPeerCaseWithPictures) {
  SAT2DSM_REQUIRE_FILE(DataPath("dem-coregistration/srtm_ref.tif"));
  TempDir d;
  const auto r = RunCli("--log-level warn eval " +
                        DataPath("dem-coregistration/srtm_blurred_and_shifted.tif") + " " +
                        DataPath("dem-coregistration/srtm_ref.tif") + " --outlier-sigma 3 --json " +
                        d / "r.json" + " --png " + d / "png");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = ReadJson(d / "r.json");
  EXPECT_NEAR(j["dx_px"].get<double>(), 3.0, 0.01);
  EXPECT_NEAR(j["dy_px"].get<double>(), 5.0, 0.01);
  EXPECT_NEAR(j["dx"].get<double>(), 0.0025, 1e-5);  // degrees
  EXPECT_EQ(j["xy_units"], "degree");
  EXPECT_NEAR(j["rmse"].get<double>(), 4.82, 0.05 * 4.82);  // the peer's, 3-sigma
  for (const char* f : {"error_map.png", "hillshade_truth.png", "hillshade_dsm.png", "error.tif"}) {
    auto ds = core::Dataset::Open(d / ("png/" + std::string(f)));
    ASSERT_TRUE(ds.ok()) << f;
    EXPECT_EQ(ds->width(), 1000);
    EXPECT_EQ(ds->height(), 1000);
  }
}

TEST(EvalCli, ErrorsExitOneWithAClearLine) {
  TempDir d;
  const std::string wkt = Utm31Wkt();
  WriteSurface(d / "truth.tif", 500000, 4800000, 40, 40, 0, 0, 0, wkt);
  WriteSurface(d / "far.tif", 600000, 4800000, 40, 40, 0, 0, 0, wkt);
  WriteSurface(d / "nocrs.tif", 500000, 4800000, 40, 40, 0, 0, 0, "");
  WriteSurface(d / "empty.tif", 500000, 4800000, 40, 40, 0, 0, 0, wkt, true);
  std::ofstream(d / "notes.txt") << "not a raster\n";
  const std::string truth = d / "truth.tif";

  auto r = RunCli("eval " + d / "notes.txt" + " " + truth);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: " + d / "notes.txt" +
                       ": cannot open as a raster (not a raster format GDAL can read); give a "
                       "GeoTIFF or another image GDAL reads (check it with gdalinfo)\n");

  r = RunCli("eval " + d / "far.tif" + " " + truth);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: " + d / "far.tif" + " does not overlap " + truth +
                       ": DSM extent [600000.000000, 600080.000000] x [4799920.000000, "
                       "4800000.000000] vs truth extent [500000.000000, 500080.000000] x "
                       "[4799920.000000, 4800000.000000] (in EPSG:32631); check that both cover "
                       "the same area and that their CRSs are right\n");

  r = RunCli("eval " + d / "nocrs.tif" + " " + truth);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: " + d / "nocrs.tif" + " has no CRS but " + truth +
                       " is in EPSG:32631: the two cannot be put on one grid; assign the missing "
                       "CRS (e.g. gdal_edit.py -a_srs EPSG:...)\n");

  r = RunCli("eval " + d / "empty.tif" + " " + truth);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: " + d / "empty.tif" +
                       ": the DSM has no valid height (every cell is nodata); check its nodata "
                       "value\n");

  r = RunCli("eval " + truth + " " + truth + " --align icp");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(
      r.out,
      "error: unknown alignment method 'icp' (--align): use lsq, nuth-kaab, vertical or none\n");

  r = RunCli("eval " + truth + " " + truth + " --blunder -1");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: the blunder threshold (--blunder) must be > 0 metres, got -1\n");
}

}  // namespace
}  // namespace sat2dsm

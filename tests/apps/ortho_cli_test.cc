// sat2dsm ortho: the CLI end to end on the real Pleiades pair (COG + report), and its errors.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/gdal_io.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

TEST(OrthoCli, WritesACogAndAReportOnTheS2pDsm) {
  const std::string image = testing::DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string dem = testing::DataPath("pleiades-s2p/pair/s2p_dsm.tif");
  SAT2DSM_REQUIRE_FILE(image);
  SAT2DSM_REQUIRE_FILE(dem);
  testing::TempDir dir;
  const std::string out = dir / "ortho.tif";
  const testing::CommandResult r =
      testing::RunCli("ortho " + image + " --dem " + dem + " --out " + out +
                      " --tile-size 128 --threads 2 --memory-budget 256M --no-progress");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find(out + ": 36 tiles (0 failed)"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(out + ".partial.tif"));
  core::Dataset o = std::move(core::Dataset::Open(out)).value();
  EXPECT_EQ(o.metadata("IMAGE_STRUCTURE")["LAYOUT"], "COG");
  core::Dataset d = std::move(core::Dataset::Open(dem)).value();
  ASSERT_EQ(o.width(), d.width());
  ASSERT_EQ(o.height(), d.height());
  EXPECT_EQ(o.epsg(), 32740);
  // Where the DEM has no height there is no ortho value; elsewhere nearly all pixels have one
  // (a pixel next to a hole loses its value when the hole has weight in the bilinear height).
  const core::Raster<float> a = o.ReadFloat(o.full_window());
  const core::Raster<float> h = d.ReadFloat(d.full_window());
  int64_t dem_holes_with_value = 0, valid = 0, dem_valid = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    const bool hv = std::isfinite(h.data()[i]);
    dem_valid += hv;
    valid += std::isfinite(a.data()[i]);
    dem_holes_with_value += !hv && std::isfinite(a.data()[i]);
  }
  EXPECT_EQ(dem_holes_with_value, 0);
  EXPECT_GT(valid, dem_valid * 9 / 10);
  std::ifstream f(dir / "ortho.report.json");
  const nlohmann::json j = nlohmann::json::parse(f);
  EXPECT_EQ(j["memory"]["budget_bytes"], size_t{256} << 20);
  EXPECT_EQ(j["tiles"], 36);
  EXPECT_EQ(j["threads"], 2);
  EXPECT_LE(j["cache"]["peak_bytes"].get<size_t>(), j["cache"]["budget_bytes"].get<size_t>());
  EXPECT_GT(j["peak_rss_bytes"].get<size_t>(), 0u);
}

TEST(OrthoCli, ClearErrors) {
  const std::string image = testing::DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string dem = testing::DataPath("pleiades-s2p/pair/s2p_dsm.tif");
  SAT2DSM_REQUIRE_FILE(image);
  testing::TempDir dir;
  const std::string base = "ortho " + image + " --dem " + dem + " --out " + (dir / "o.tif");
  testing::ExpectCliError(base + " --memory-budget lots",
                          "--memory-budget 'lots': expected a size such as 4G, 512M or "
                          "1073741824 (bytes)");
  testing::ExpectCliError(base + " --aoi-utm 359746 7651553 360106 7651923",
                          "--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32740)");
  testing::ExpectCliError(base + " --tile-size 8",
                          "ortho: --tile-size 8: must be between 16 and 16384 pixels");
  EXPECT_FALSE(std::filesystem::exists(dir / "o.tif"));
  EXPECT_FALSE(std::filesystem::exists(dir / "o.tif.partial.tif"));
  // A tile the budget cannot hold is not an error: the engine halves it until one fits, and says
  // so (measured: 16384 px needs 156.8 MiB at 0.1 m; 1024 px, 12.4 MiB, fits in 64M).
  const testing::CommandResult r =
      testing::RunCli("ortho " + image + " --dem " + dem + " --out " + (dir / "lowered.tif") +
                      " --memory-budget 64M --tile-size 16384 --resolution 0.1 --no-progress");
  EXPECT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("--tile-size 16384: --memory-budget 64.0 MiB is too small: one tile needs"),
            std::string::npos)
      << r.out;
  EXPECT_NE(r.out.find("tiles of 1024 px fit"), std::string::npos) << r.out;
  EXPECT_TRUE(std::filesystem::exists(dir / "lowered.tif"));
}

}  // namespace
}  // namespace sat2dsm

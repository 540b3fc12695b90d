// sat2dsm dsm: the CLI end to end on the tiny simulated scene (COG + report, corrected RPCs from
// an orientation folder, evaluation against the truth), defaults, and its errors.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/gdal_io.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

TEST(DsmCli, WritesACogAndAReport) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  const std::string dsm = out / "pair.tif";
  const testing::CommandResult r = testing::RunCli(
      "dsm " + s.img(2) + " " + s.img(3) + " --orientation " + s.orientation() + " --out " + dsm +
      " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 --tile-size 128 "
      "--threads 2 --memory-budget 512M --no-progress --reference " +
      s.truth());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find(dsm + ": 200 x 200 cells at 0.50 m"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("pair img_02 / img_03 at 26.6 deg"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("4 tiles (0 failed)"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(dsm + ".partial.tif"));
  core::Dataset d = std::move(core::Dataset::Open(dsm)).value();
  EXPECT_EQ(d.metadata("IMAGE_STRUCTURE")["LAYOUT"], "COG");
  EXPECT_EQ(d.data_type(), "Float32");
  EXPECT_EQ(d.epsg(), 32611);
  EXPECT_EQ(d.metadata()["SAT2DSM_PRODUCT"], "dsm");
  ASSERT_TRUE(d.nodata().has_value());
  EXPECT_TRUE(std::isnan(*d.nodata()));
  std::ifstream f(out / "pair.report.json");
  ASSERT_TRUE(f.good());
  const nlohmann::json j = nlohmann::json::parse(f);
  EXPECT_EQ(j["command"], "dsm");
  EXPECT_EQ(j["tiles"], 4);
  EXPECT_EQ(j["pair"]["dmin"], -40);
  EXPECT_EQ(j["pair"]["dmax"], 40);
  EXPECT_NEAR(j["pair"]["intersection_deg"].get<double>(), 26.6, 0.1);
  EXPECT_NE(j["pair"]["rpc1"].get<std::string>().find("orient/img_02.RPB"), std::string::npos);
  EXPECT_GT(j["dsm_step_cpu_seconds"]["match"].get<double>(), 0.0);
  // Resampling, matching and triangulation are nodes of their own, each with its CPU time.
  for (const char* step : {"pair_dsm/resample", "pair_dsm/match", "pair_dsm/triangulate"})
    EXPECT_GT(j["stage_seconds"].value(step, 0.0), 0.0) << step;
  EXPECT_GT(j["peak_rss_bytes"].get<double>(), 0.0);
  EXPECT_GT(j["valid_fraction"].get<double>(), 0.8);
  // The same accuracy as the stage test (measured nmad 0.27 m after alignment).
  EXPECT_LT(j["reference"]["nmad"].get<double>(), 0.35);

  // A confidence threshold near height steps: the same cells minus unconfident ones by walls.
  const std::string strict = out / "strict.tif";
  const testing::CommandResult r2 = testing::RunCli(
      "dsm " + s.img(2) + " " + s.img(3) + " --orientation " + s.orientation() + " --out " +
      strict +
      " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 --tile-size 128 "
      "--threads 2 --no-progress --min-confidence 0.45 --confidence-radius 4");
  ASSERT_EQ(r2.exit_code, 0) << r2.out;
  std::ifstream f2(out / "strict.report.json");
  const nlohmann::json j2 = nlohmann::json::parse(f2);
  EXPECT_EQ(j2["rasterization"]["min_confidence"].get<double>(), 0.45);
  EXPECT_EQ(j2["rasterization"]["confidence_radius_px"].get<int>(), 4);
  std::printf(
      "[measured] valid cells: %lld default, %lld with --min-confidence 0.45 "
      "--confidence-radius 4\n",
      j["valid_cells"].get<long long>(), j2["valid_cells"].get<long long>());
  EXPECT_LT(j2["valid_cells"].get<int64_t>(), j["valid_cells"].get<int64_t>());
  EXPECT_GT(j2["valid_cells"].get<int64_t>(), j["valid_cells"].get<int64_t>() / 2);
}

// The chain a user runs: orient the images (relative biases, img_01 held fixed), then the pair
// DSM on the corrected RPCs. The remaining absolute offset is img_01's own bias (unobservable
// without a reference), so the accuracy is taken after the least-squares shift.
TEST(DsmCli, AfterOrient) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  testing::CommandResult r =
      testing::RunCli("orient " + s.img(1) + " " + s.img(2) + " " + s.img(3) + " " + s.img(4) +
                      " --out " + (out / "orient"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const std::string dsm = out / "o.tif";
  r = testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --orientation " + (out / "orient") +
                      " --out " + dsm +
                      " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 "
                      "--no-progress --reference " +
                      s.truth());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = nlohmann::json::parse(std::ifstream(out / "o.report.json"));
  std::printf(
      "orient + dsm on tiny img_02/img_03: nmad %.3f m, rmse %.3f m, shift (%.2f, %.2f, "
      "%.2f) m\n",
      j["reference"]["nmad"].get<double>(), j["reference"]["rmse"].get<double>(),
      j["reference"]["dx"].get<double>(), j["reference"]["dy"].get<double>(),
      j["reference"]["dz"].get<double>());
  // Measured 0.31-0.33 m with the adjusted RPCs (0.27-0.29 m with the truth RPCs); 1.83-1.90 m
  // without.
  EXPECT_LT(j["reference"]["nmad"].get<double>(), 0.4);
  // Without the orientation the biased RPCs leave vertical parallax: far worse.
  r = testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --out " + (out / "raw.tif") +
                      " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 "
                      "--no-progress --reference " +
                      s.truth());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json raw = nlohmann::json::parse(std::ifstream(out / "raw.report.json"));
  std::printf("dsm on the biased RPCs: nmad %.3f m\n", raw["reference"]["nmad"].get<double>());
  EXPECT_GT(raw["reference"]["nmad"].get<double>(), 1.0);
}

TEST(DsmCli, DefaultsFromThePair) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  const std::string dsm = out / "d.tif";
  const testing::CommandResult r =
      testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --orientation " + s.orientation() +
                      " --out " + dsm + " --no-progress");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = nlohmann::json::parse(std::ifstream(out / "d.report.json"));
  // UTM zone of the scene, resolution = mean GSD of the two off-nadir views, heights from the
  // RPCs' validity range (the simulator fitted them over [297, 376] m).
  EXPECT_EQ(j["pair"]["grid"]["epsg"], 32611);
  EXPECT_NEAR(j["pair"]["grid"]["resolution_m"].get<double>(), 0.63, 0.011);
  EXPECT_NEAR(j["pair"]["height_range_m"][0].get<double>(), 297.0, 1e-6);
  EXPECT_NEAR(j["pair"]["height_range_m"][1].get<double>(), 376.0, 1e-6);
}

TEST(DsmCli, BadInputGivesClearErrors) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir out;
  const std::string dsm = out / "x.tif";
  auto expect_error = [](const std::string& args, const std::string& message) {
    testing::ExpectCliError("dsm " + args, message);
  };
  const std::string pair = s.img(2) + " " + s.img(3) + " --out " + dsm;
  expect_error(s.img(2) + " " + s.img(4) + " --orientation " + s.orientation() + " --out " + dsm,
               "pair img_02 / img_04: the lines of sight meet at 2.47 degrees at the scene "
               "centre, below the minimum 5 degrees (--min-intersection-deg)");
  testing::TempDir empty;
  expect_error(pair + " --orientation " + empty.path(),
               "--orientation " + empty.path() + ": no corrected RPC " + empty.path() +
                   "/img_02.RPB for image " + s.img(2) +
                   " (run 'sat2dsm orient' with this image and --out " + empty.path() +
                   ", or drop --orientation)");
  expect_error(pair + " --aoi-utm 0 0 1 1",
               "--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32611)");
  expect_error(pair + " --on-tile-error maybe", "--on-tile-error 'maybe': use stop or nodata");
  expect_error(pair + " --min-confidence 1.5",
               "--min-confidence 1.5: must be in [0, 1) (0 keeps every disparity the matcher "
               "passed)");
  expect_error(pair + " --confidence-radius 20",
               "--confidence-radius 20: must be 0..16 epipolar pixels (0 applies "
               "--min-confidence everywhere)");
  expect_error(s.img(2) + " " + s.img(2) + " --out " + dsm, "dsm: IMG1 and IMG2 are the same file");
  EXPECT_FALSE(std::filesystem::exists(dsm));
}

}  // namespace
}  // namespace sat2dsm

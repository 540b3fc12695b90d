// sat2dsm orient on the real Pleiades pair: exit code, printed summary, progress lines, .RPB per
// image and orientation.json; registration of a DSM made with an earlier orientation
// (--orientation, --dsm); usage errors with clear messages. Issue 7's end-to-end chains on
// simulated scenes: end_to_end_test.cc.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/evaluation/dem_grid.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

using testing::DataPath;
using testing::RunCli;

TEST(OrientCli, WritesRpbAndJsonForThePair) {
  const std::string a = DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string b = DataPath("pleiades-s2p/pair/img_02.tif");
  SAT2DSM_REQUIRE_FILE(a);
  testing::TempDir out;
  // ORB on 2 x 2 windows keeps the run to a few seconds; SIFT is covered by the stage tests.
  const testing::CommandResult r =
      RunCli("orient " + a + " " + b + " --out " + out.path() + " --features orb --grid 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("reference: img_01"), std::string::npos) << r.out;
  // Not a terminal: the tie points' progress as log lines, the last one with the total time.
  EXPECT_NE(r.out.find("orientation tie points: 1/1 pairs"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("done in"), std::string::npos) << r.out;
  EXPECT_TRUE(std::filesystem::exists(out / "img_01.RPB"));
  EXPECT_TRUE(std::filesystem::exists(out / "img_02.RPB"));
  std::ifstream f(out / "orientation.json");
  const nlohmann::json j = nlohmann::json::parse(f);
  ASSERT_EQ(j["pairs"].size(), 1u);
  EXPECT_GE(j["pairs"][0]["inliers"].get<int>(), 100);
  EXPECT_LT(j["pairs"][0]["parallax_after_px"]["median"].get<double>(), 0.4);
  EXPECT_EQ(j["parameters"]["tie_points"]["features"], "orb");
  EXPECT_EQ(j["images"][0]["correction"]["b"][0].get<double>(), 0.0);  // reference fixed
  EXPECT_EQ(j["parameters"]["pairs"], nlohmann::json::array());        // every pair
  // The same pair named by --pairs (either order): the same tie points.
  testing::TempDir out2;
  const testing::CommandResult p = RunCli("orient " + a + " " + b + " --out " + out2.path() +
                                          " --features orb --grid 2 --pairs 2-1 --no-progress");
  ASSERT_EQ(p.exit_code, 0) << p.out;
  EXPECT_EQ(p.out.find("orientation tie points"), std::string::npos) << p.out;
  std::ifstream f2(out2 / "orientation.json");
  const nlohmann::json j2 = nlohmann::json::parse(f2);
  EXPECT_EQ(j2["parameters"]["pairs"], nlohmann::json::parse("[[0, 1]]"));
  EXPECT_EQ(j2["pairs"][0]["inliers"], j["pairs"][0]["inliers"]);
}

// Determinism: the Pleiades triplet (3 pairs, matched in parallel with 2 threads) gives the same
// .RPB files byte for byte and the same orientation.json, its timings aside, with 1 and 2 threads.
TEST(OrientCli, ThreadsDoNotChangeTheResult) {
  const std::string dir = DataPath("pleiades-s2p/triplet/");
  SAT2DSM_REQUIRE_FILE(dir + "img_03.tif");
  testing::TempDir out1, out2;
  const std::string images = dir + "img_01.tif " + dir + "img_02.tif " + dir + "img_03.tif";
  for (const auto& [out, threads] : {std::pair{&out1, 1}, std::pair{&out2, 2}}) {
    const testing::CommandResult r =
        RunCli("orient " + images + " --out " + out->path() +
               " --features orb --grid 2 --threads " + std::to_string(threads));
    ASSERT_EQ(r.exit_code, 0) << r.out;
  }
  auto bytes = [](const std::filesystem::path& p) {
    std::ifstream f(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(f), {});
  };
  for (const char* stem : {"img_01", "img_02", "img_03"}) {
    const std::string a = bytes(out1 / (std::string(stem) + ".RPB"));
    EXPECT_FALSE(a.empty()) << stem;
    EXPECT_EQ(a, bytes(out2 / (std::string(stem) + ".RPB"))) << stem;
  }
  // Wall-clock seconds (per pair and per step) are the only fields that may differ.
  auto without_seconds = [&](const std::filesystem::path& p) {
    nlohmann::json j = nlohmann::json::parse(bytes(p));
    j.erase("seconds");
    for (nlohmann::json& pair : j["pairs"]) pair.erase("seconds");
    return j;
  };
  const nlohmann::json j1 = without_seconds(out1 / "orientation.json");
  EXPECT_EQ(j1["pairs"].size(), 3u);
  EXPECT_EQ(j1, without_seconds(out2 / "orientation.json"));
}

// Half-resolution features (--detect-downsample 2) on the triplet, registered to the peer's DSM
// by tie points: the Gauss-Newton shift wandered by 3-5 cm per step (its standard error about
// 8 cm) and was refused after 30 iterations ("did not converge"); a step below a tenth of the
// standard error now counts as settled. Measured 2026-12-24: converged, 2470 tie points over the
// reference, 2158 inliers, median parallax after adjustment 0.140 / 0.154 / 0.152 px (full
// resolution 0.094 / 0.113 / 0.101 px), 2.8 s against 12.9 s.
TEST(OrientCli, HalfResolutionFeaturesRegisterToThePeerDsm) {
  const std::string dir = DataPath("pleiades-s2p/triplet/");
  SAT2DSM_REQUIRE_FILE(dir + "s2p_dsm.tif");
  testing::TempDir out;
  const testing::CommandResult r =
      RunCli("orient " + dir + "img_01.tif " + dir + "img_02.tif " + dir + "img_03.tif --out " +
             out.path() + " --reference-dsm " + dir + "s2p_dsm.tif --detect-downsample 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  std::ifstream f(out / "orientation.json");
  const nlohmann::json j = nlohmann::json::parse(f);
  EXPECT_EQ(j["parameters"]["tie_points"]["detect_downsample"], 2);
  const nlohmann::json& reg = j["registration"];
  EXPECT_TRUE(reg["converged"].get<bool>());
  EXPECT_EQ(reg["method"], "tie_points");
  EXPECT_GT(reg["tie_points_over_reference"].get<int>(), 2000);
  ASSERT_EQ(j["pairs"].size(), 3u);
  for (const nlohmann::json& p : j["pairs"])
    EXPECT_LT(p["parallax_after_px"]["median"].get<double>(), 0.18) << p["image1"];
}

TEST(OrientCli, RegistersADsmMadeWithAnEarlierOrientation) {
  const std::string a = DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string b = DataPath("pleiades-s2p/pair/img_02.tif");
  const std::string ref = DataPath("pleiades-s2p/pair/s2p_dsm.tif");
  SAT2DSM_REQUIRE_FILE(ref);
  testing::TempDir out1, out2, tmp;
  testing::CommandResult r =
      RunCli("orient " + a + " " + b + " --out " + out1.path() + " --features orb --grid 2");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // The "DSM made with out1": the peer's DSM displaced by (0.7 m, -0.4 m) and +0.5 m; the
  // registration to the peer's DSM must move the block back by the opposite shift.
  core::InitGdal();
  evaluation::DemGrid dsm = evaluation::LoadDem(ref).value();
  for (size_t k = 0; k < dsm.z.size(); ++k) dsm.z.data()[k] += 0.5f;
  dsm.transform.c[0] += 0.7, dsm.transform.c[3] -= 0.4;
  const std::string planted = tmp / "planted.tif";
  core::GeoTiffOptions go;
  go.wkt = dsm.wkt;
  go.transform = dsm.transform;
  ASSERT_TRUE(core::WriteGeoTiff(planted, dsm.z, go).ok());
  r = RunCli("orient " + a + " " + b + " --out " + out2.path() + " --orientation " + out1.path() +
             " --reference-dsm " + ref + " --dsm " + planted);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("registration of " + planted + " to " + ref + ": shift east -0."),
            std::string::npos)
      << r.out;
  std::ifstream f1(out1 / "orientation.json"), f2(out2 / "orientation.json");
  const nlohmann::json j1 = nlohmann::json::parse(f1), j2 = nlohmann::json::parse(f2);
  const nlohmann::json& g = j2["registration"];
  EXPECT_EQ(g["method"], "dsm");
  EXPECT_EQ(g["dsm"], planted);
  EXPECT_EQ(j2["parameters"]["orientation_from"], out1.path());
  EXPECT_NEAR(g["shift_crs"][0].get<double>(), -0.7, 0.05);
  EXPECT_NEAR(g["shift_crs"][1].get<double>(), 0.4, 0.05);
  EXPECT_NEAR(g["shift_crs"][2].get<double>(), -0.5, 0.05);
  // The earlier tie points and adjustment are kept, not redone.
  EXPECT_EQ(j2["pairs"][0]["tie_points"], j1["pairs"][0]["tie_points"]);
  EXPECT_EQ(j2["residual_after_px"], j1["residual_after_px"]);
  // Each RPB is the earlier one moved by the recorded image shift (a shift folds exactly).
  for (int i = 0; i < 2; ++i) {
    const std::string img = i == 0 ? a : b;
    const nlohmann::json& im2 = j2["images"][i];
    const Eigen::Vector2d d(im2["registration_shift_px"][0].get<double>(),
                            im2["registration_shift_px"][1].get<double>());
    EXPECT_GT(d.norm(), 0.5) << img;  // about 0.8 m at 0.7 m GSD
    for (int k = 0; k < 2; ++k)
      EXPECT_NEAR(im2["correction"]["b"][k].get<double>(),
                  j1["images"][i]["correction"]["b"][k].get<double>() + d(k), 1e-9);
    const core::RpcCamera c1 = core::LoadRpcCamera(img, out1.path()).value();
    const core::RpcCamera c2 = core::LoadRpcCamera(img, out2.path()).value();
    const double h = c1.coefficients().height_off;
    const core::LocalizeResult p = c1.Localize(500, 500, h);
    ASSERT_TRUE(p.converged);
    EXPECT_LT((c2.Project(p.lon, p.lat, h) - c1.Project(p.lon, p.lat, h) - d).norm(), 1e-6);
  }
  // Without --dsm the earlier orientation's own tie points are registered (no new matching).
  // The 574 ORB tie points on this steep relief (314 below the slope limit, residual sigma
  // 1.25 m) leave the shift wandering by 0.1-0.3 m per iteration: it is not determined (standard
  // errors 0.206 m east, 0.249 m north, above the 0.2 m limit), and the refusal says so.
  testing::TempDir out3;
  r = testing::ExpectCliError("orient " + a + " " + b + " --out " + out3.path() +
                                  " --orientation " + out1.path() + " --reference-dsm " + ref,
                              "orient: --reference-dsm " + ref + ": the ");
  EXPECT_NE(r.out.find(" tie points over it do not determine the horizontal shift: standard "
                       "error 0."),
            std::string::npos)
      << r.out;
  EXPECT_NE(r.out.find("(above 0.2 m; residual sigma 1."), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("nothing was applied. Use more tie points (--features sift, a larger "
                       "--grid) or register a DSM (--dsm)"),
            std::string::npos)
      << r.out;
  EXPECT_FALSE(std::filesystem::exists(out3 / "orientation.json"));
}

TEST(OrientCli, UsageErrors) {
  const std::string a = DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string b = DataPath("pleiades-s2p/pair/img_02.tif");
  SAT2DSM_REQUIRE_FILE(a);
  testing::TempDir out;
  const std::string pair = "orient " + a + " " + b + " --out " + out.path();
  testing::ExpectCliError("orient " + a + " " + a + " --out " + out.path(),
                          "orient: two images share the stem 'img_01'");
  testing::ExpectCliError(pair + " --model rigid",
                          "--model: unknown bias model 'rigid'; use shift or affine");
  testing::ExpectCliError(pair + " --registration-loss huber",
                          "--registration-loss: unknown registration loss 'huber'; use "
                          "truncated-lsq or tukey");
  testing::ExpectCliError(pair + " --reference-dsm " + a + " --dsm " + a,
                          "orient: --dsm needs --orientation DIR: the orientation whose RPCs made "
                          "the DSM (sat2dsm dsm --orientation DIR); the registration shift is "
                          "composed after its corrections");
  testing::ExpectCliError(pair + " --orientation " + out.path() + " --reference-dsm " + a,
                          "orient: --orientation " + out.path() +
                              ": no orientation.json there; give the --out folder of an earlier "
                              "sat2dsm orient run");
  // --pairs: 1-based, as the images are listed; a bad entry is named.
  for (const auto& [pairs, entry] : {std::pair{"1-2,2-x", "2-x"}, {"1-3", "1-3"}})
    testing::ExpectCliError(pair + " --pairs " + pairs,
                            std::string("orient: --pairs: bad entry '") + entry +
                                "': give pairs of two different image numbers from 1 to 2 as I-J, "
                                "comma-separated (e.g. 1-2,2-3)");
}

}  // namespace
}  // namespace sat2dsm

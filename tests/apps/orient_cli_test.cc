// sat2dsm orient on the real Pleiades pair: exit code, printed summary, .RPB per image and
// orientation.json; usage errors with clear messages.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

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
  EXPECT_TRUE(std::filesystem::exists(out / "img_01.RPB"));
  EXPECT_TRUE(std::filesystem::exists(out / "img_02.RPB"));
  std::ifstream f(out / "orientation.json");
  const nlohmann::json j = nlohmann::json::parse(f);
  ASSERT_EQ(j["pairs"].size(), 1u);
  EXPECT_GE(j["pairs"][0]["inliers"].get<int>(), 100);
  EXPECT_LT(j["pairs"][0]["parallax_after_px"]["median"].get<double>(), 0.4);
  EXPECT_EQ(j["parameters"]["tie_points"]["features"], "orb");
  EXPECT_EQ(j["images"][0]["correction"]["b"][0].get<double>(), 0.0);  // reference fixed
}

TEST(OrientCli, UsageErrors) {
  const std::string a = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(a);
  testing::TempDir out;
  testing::CommandResult r = RunCli("orient " + a + " " + a + " --out " + out.path());
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("error: orient: two images share the stem 'img_01'"), std::string::npos)
      << r.out;
  r = RunCli("orient " + a + " " + DataPath("pleiades-s2p/pair/img_02.tif") + " --out " +
             out.path() + " --model rigid");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.out.find("error: --model: unknown bias model 'rigid'; use shift or affine"),
            std::string::npos)
      << r.out;
}

}  // namespace
}  // namespace sat2dsm

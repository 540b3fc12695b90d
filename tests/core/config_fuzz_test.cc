// The config fuzzer's inputs through the gcc build (tests/fuzz/fuzz_config.cc): every seed of
// tests/fuzz/corpus/config/, configs/run/defaults.yaml and every crasher kept in
// tests/fuzz/regressions/config/ passes the checks the fuzzer applies
// (testing::CheckFuzzConfigInput), and the seeds reach what they are for.
#include <gtest/gtest.h>

#include <filesystem>

#include "tests/fuzz/config_fuzz_check.h"
#include "tests/test_support.h"

namespace sat2dsm::testing {
namespace {

namespace fs = std::filesystem;

TEST(ConfigFuzzCorpus, EverySeedPassesTheFuzzerChecks) {
  std::vector<fs::path> seeds = SourceFilesUnder("tests/fuzz/corpus/config");
  for (const fs::path& p : SourceFilesUnder("tests/fuzz/regressions/config")) seeds.push_back(p);
  seeds.push_back(SourcePath("configs/run/defaults.yaml"));
  EXPECT_EQ(seeds.size(), 10u);
  for (const fs::path& p : seeds) EXPECT_EQ(CheckFuzzConfigInput(ReadFileBytes(p)), "") << p;
}

// The seeds reach the schema: the subset loads every kind of key, the run defaults load up to
// the first key the fuzz schema lacks, and the refusals name the key.
TEST(ConfigFuzzCorpus, SeedsReachTheKeys) {
  FuzzConfigValues v;
  core::ConfigSchema s;
  DeclareFuzzConfig(s, v);
  ASSERT_TRUE(s.LoadYamlFile(SourcePath("tests/fuzz/corpus/config/subset.yaml")).ok());
  EXPECT_EQ(v.images, (std::vector<std::string>{"a.tif", "b c.tif"}));
  EXPECT_EQ(v.aoi_utm, (std::vector<double>{500000, 4000000, 500200, 4000200.5}));
  EXPECT_EQ(v.pairs, 3);
  EXPECT_EQ(v.ranking, "learned");
  EXPECT_DOUBLE_EQ(v.gamma, 0.75);
  EXPECT_EQ(v.on_error, "nodata");
  EXPECT_TRUE(v.keep_pair_dsms);
  EXPECT_FALSE(v.progress);
  EXPECT_EQ(s.given().size(), 15u);  // all but aoi.lonlat
  core::ConfigSchema t;
  FuzzConfigValues w;
  DeclareFuzzConfig(t, w);
  const std::string defaults = SourcePath("configs/run/defaults.yaml");
  EXPECT_EQ(t.LoadYamlFile(defaults).message(),
            defaults +
                ": unknown key 'pairs.ranked_candidates' (see `sat2dsm run --help-config` for the "
                "keys)");
  EXPECT_EQ(t.given().size(), 11u);
  core::ConfigSchema r;
  FuzzConfigValues x;
  DeclareFuzzConfig(r, x);
  const std::string refused = SourcePath("tests/fuzz/corpus/config/refused.yaml");
  EXPECT_EQ(r.LoadYamlFile(refused).message(),
            refused + ": key 'pairs.count': expected an integer, got 'five'");
}

// The crashers: a list or mapping used as a key made yaml-cpp's as<std::string> throw "bad
// conversion" out of LoadYamlText (`sat2dsm run --config` then printed that, naming neither the
// file nor the key). Now a refusal naming the file, the line and the enclosing key.
TEST(ConfigFuzzRegressions, ListOrMappingKeysAreRefusedNamingTheLine) {
  const std::pair<const char*, const char*> cases[] = {
      {"key_is_a_list.yaml", "line 1: a key is a list or mapping"},
      {"key_is_a_mapping.yaml", "line 1: a key is a list or mapping"},
      {"nested_key_is_a_list.yaml", "line 1: a key under 'aoi' is a list or mapping"}};
  for (const auto& [name, what] : cases) {
    const std::string path = SourcePath(std::string("tests/fuzz/regressions/config/") + name);
    FuzzConfigValues v;
    core::ConfigSchema s;
    DeclareFuzzConfig(s, v);
    EXPECT_EQ(s.LoadYamlFile(path).message(),
              path + ": " + what + "; keys are names like fusion.gamma");
  }
}

// The crasher of CI's fuzz run: `.inf` in a list of numbers was taken (the scalar keys refused it),
// and the effective config then printed `inf`, which does not load back. Now refused, naming the
// key, from the file and from --set alike.
TEST(ConfigFuzzRegressions, NonFiniteNumbersInAListAreRefused) {
  const std::string path = SourcePath("tests/fuzz/regressions/config/list_with_inf.yaml");
  FuzzConfigValues v;
  core::ConfigSchema s;
  DeclareFuzzConfig(s, v);
  EXPECT_EQ(s.LoadYamlFile(path).message(),
            path + ": key 'aoi.lonlat': expected finite numbers in the list, got '.inf'");
  EXPECT_TRUE(v.aoi_lonlat.empty());
  EXPECT_EQ(s.Set("pairs.angle_range=[10, .nan]").message(),
            "--set pairs.angle_range: expected finite numbers in the list, got '.nan'");
  EXPECT_EQ(v.angle_range, (std::vector<double>{10, 30}));
}

}  // namespace
}  // namespace sat2dsm::testing

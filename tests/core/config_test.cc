// The typed YAML config: defaults, files, nested keys, --set, refusals naming the key, and the
// effective config read back to the same values.
#include "core/config.h"

#include <gtest/gtest.h>

#include <fstream>

#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

struct Values {
  double gamma = 0.5;
  int pairs = 5;
  bool keep = false;
  std::string method = "adaptive";
  std::vector<double> aoi;
  std::vector<std::string> images;
};

void Declare(ConfigSchema& s, Values& v) {
  s.Add("fusion.gamma", &v.gamma, "threshold",
        [](double g) { return g >= 0 && g <= 1 ? "" : std::string("must be in [0, 1]"); });
  s.Add("pairs", &v.pairs, "K");
  s.Add("keep", &v.keep, "keep");
  s.Add("fusion.method", &v.method, "method", {"adaptive", "median"});
  s.Add("aoi", &v.aoi, "box", 4);
  s.Add("images", &v.images, "inputs");
}

TEST(Config, FileNestedKeysAndSetOverride) {
  Values v;
  ConfigSchema s;
  Declare(s, v);
  ASSERT_TRUE(s.LoadYamlText("fusion:\n  gamma: 0.25\n  method: median\npairs: 3\n"
                             "aoi: [1, 2, 3.5, 4]\nimages: [a.tif, b.tif]\n",
                             "x.yaml")
                  .ok());
  EXPECT_DOUBLE_EQ(v.gamma, 0.25);
  EXPECT_EQ(v.method, "median");
  EXPECT_EQ(v.pairs, 3);
  EXPECT_EQ(v.aoi, (std::vector<double>{1, 2, 3.5, 4}));
  EXPECT_EQ(v.images, (std::vector<std::string>{"a.tif", "b.tif"}));
  ASSERT_TRUE(s.Set("pairs=7").ok());
  ASSERT_TRUE(s.Set("keep=true").ok());
  EXPECT_EQ(v.pairs, 7);
  EXPECT_TRUE(v.keep);
  // The effective config loads back to the same values into fresh defaults.
  Values w;
  ConfigSchema t;
  Declare(t, w);
  ASSERT_TRUE(t.LoadYamlText(s.ToYaml(), "effective").ok()) << s.ToYaml();
  EXPECT_DOUBLE_EQ(w.gamma, 0.25);
  EXPECT_EQ(w.pairs, 7);
  EXPECT_TRUE(w.keep);
  EXPECT_EQ(w.method, "median");
  EXPECT_EQ(w.aoi, v.aoi);
  EXPECT_EQ(w.images, v.images);
}

TEST(Config, RefusalsNameTheKeyAndTheOrigin) {
  Values v;
  ConfigSchema s;
  Declare(s, v);
  EXPECT_EQ(s.LoadYamlText("fusion:\n  gama: 0.3\n", "run.yaml").message(),
            "run.yaml: unknown key 'fusion.gama' (see `sat2dsm run --help-config` for the keys)");
  EXPECT_EQ(s.LoadYamlText("pairs: five\n", "run.yaml").message(),
            "run.yaml: key 'pairs': expected an integer, got 'five'");
  EXPECT_EQ(s.LoadYamlText("fusion: {gamma: 2}\n", "run.yaml").message(),
            "run.yaml: key 'fusion.gamma': must be in [0, 1]");
  EXPECT_EQ(s.LoadYamlText("fusion: {method: mean}\n", "run.yaml").message(),
            "run.yaml: key 'fusion.method': 'mean' is not one of adaptive median");
  EXPECT_EQ(s.LoadYamlText("aoi: [1, 2, 3]\n", "run.yaml").message(),
            "run.yaml: key 'aoi': expected 4 numbers, got 3");
  EXPECT_EQ(s.LoadYamlText("keep: 3\n", "run.yaml").message(),
            "run.yaml: key 'keep': expected true or false, got '3'");
  EXPECT_EQ(s.LoadYamlText("- a\n- b\n", "run.yaml").message(),
            "run.yaml: expected a mapping of keys to values");
  EXPECT_EQ(s.Set("pair=3").message(),
            "--set: unknown key 'pair' (see `sat2dsm run --help-config` for the keys)");
  EXPECT_EQ(s.Set("pairs").message(), "--set 'pairs': expected key=value");
  EXPECT_EQ(s.LoadYamlFile("/nonexistent/run.yaml").message(),
            "/nonexistent/run.yaml: cannot read the config file (check the path)");
  // Nothing was changed by the refused values.
  EXPECT_DOUBLE_EQ(v.gamma, 0.5);
  EXPECT_EQ(v.pairs, 5);
  EXPECT_EQ(v.method, "adaptive");
  EXPECT_TRUE(v.aoi.empty());
}

TEST(Config, MarkdownTableListsEveryKeyWithItsDefault) {
  Values v;
  ConfigSchema s;
  Declare(s, v);
  const std::string t = s.MarkdownTable();
  EXPECT_NE(t.find("| `fusion.gamma` | number | `0.5` | threshold |"), std::string::npos) << t;
  EXPECT_NE(t.find("| `fusion.method` | one of adaptive median | `\"adaptive\"` | method |"),
            std::string::npos)
      << t;
  EXPECT_NE(t.find("| `aoi` | list of 4 numbers (empty: unset) | `[]` | box |"), std::string::npos);
}

}  // namespace
}  // namespace sat2dsm::core

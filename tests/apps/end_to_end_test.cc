// Issue 7's end-to-end figure on simulated scenes, through the CLI: orient (biased RPCs) -> dsm
// --orientation (one pair, or the median fusion of the selected pairs) -> register that DSM to
// truth_sample.tif -> the DSM again with the registered RPCs; its shift against the truth DSM (the
// evaluation's least-squares alignment) must be below 0.25 m horizontally and 0.1 m vertically.
// The same DSM registered to the whole truth DSM (the ideal reference) must land in place on every
// scene: that is the estimator's part.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/evaluate.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

using testing::RunCli;

// One simulated scene (preset tiny, `size_m` square, 4 views) and the chain's commands on it. All
// DSMs are made on the truth grid (scene.json "truth").
class Chain {
 public:
  Chain(double size_m, int seed) : seed_(seed) {
    const testing::CommandResult r =
        RunCli(fmt::format("simulate --preset tiny --size-m {} --seed {} --threads 2 --out {}",
                           size_m, seed, d_ / "scene"));
    EXPECT_EQ(r.exit_code, 0) << r.out;
    for (int i = 1; i <= 4; ++i) images_ += fmt::format(" {}", Image(i));
    std::ifstream sj(d_ / "scene/scene.json");
    scene_ = nlohmann::json::parse(sj);
    const nlohmann::json& t = scene_["truth"];
    const double x0 = t["x_min"], y1 = t["y_max"], res = t["resolution_m"];
    const double x1 = x0 + res * t["width"].get<double>();
    const double y0 = y1 - res * t["height"].get<double>();
    grid_ =
        fmt::format(" --aoi-utm {} {} {} {} --epsg {} --resolution {} --threads 2 --no-progress",
                    x0, y0, x1, y1, scene_["crs"]["epsg"].get<int>(), res);
  }

  const nlohmann::json& scene() const { return scene_; }
  std::string Image(int view) const { return d_ / fmt::format("scene/img_0{}.tif", view); }
  std::string truth() const { return d_ / "scene/truth_dsm.tif"; }
  std::string sample() const { return d_ / "scene/truth_sample.tif"; }
  std::string path(const std::string& name) const { return d_ / name; }

  // The paper's pair filter: intersection angle 10-30 degrees (`sat2dsm info --json`, from the
  // images' RPCs at the centre of each pair's overlap); fewer than two such pairs: every pair of
  // at least 10 degrees.
  std::vector<std::pair<int, int>> SelectedPairs() const {
    const testing::CommandResult r = RunCli("--log-level error info --json" + images_);
    EXPECT_EQ(r.exit_code, 0) << r.out;
    const nlohmann::json info = nlohmann::json::parse(r.out);
    std::vector<std::pair<int, int>> in_range, wide;
    for (const nlohmann::json& p : info["pairs"]) {
      const double angle = p["intersection_angle_deg"].get<double>();
      const std::pair<int, int> views(p["a"].get<int>() + 1, p["b"].get<int>() + 1);
      if (angle >= 10) wide.push_back(views);
      if (angle >= 10 && angle <= 30) in_range.push_back(views);
    }
    return in_range.size() >= 2 ? in_range : wide;
  }

  // orient of the 4 views -> DIR.
  void Orient(const std::string& dir) const {
    const testing::CommandResult r =
        RunCli("orient" + images_ + " --out " + path(dir) + " --threads 2");
    ASSERT_EQ(r.exit_code, 0) << r.out;
  }

  // The DSM of pair (a, b) with the RPCs of ORIENT -> OUT.
  void Dsm(std::pair<int, int> pair, const std::string& orient, const std::string& out) const {
    const testing::CommandResult r =
        RunCli("dsm " + Image(pair.first) + " " + Image(pair.second) + " --orientation " +
               path(orient) + " --out " + path(out) + grid_);
    ASSERT_EQ(r.exit_code, 0) << r.out;
  }

  // The per-cell median of the pairs' DSMs with the RPCs of ORIENT -> OUT (the pair DSMs as
  // OUT_<a><b>.tif).
  void FusedDsm(const std::vector<std::pair<int, int>>& pairs, const std::string& orient,
                const std::string& out) const {
    std::string inputs;
    for (const auto& p : pairs) {
      const std::string name = fmt::format("{}_{}{}.tif", out, p.first, p.second);
      Dsm(p, orient, name);
      inputs += fmt::format(" {}", path(name));
    }
    const testing::CommandResult r = RunCli("fuse" + inputs + " --out " + path(out + ".tif"));
    ASSERT_EQ(r.exit_code, 0) << r.out;
  }

  // orient --orientation FROM --reference-dsm REFERENCE --dsm DSM -> OUT; the applied shift
  // (CRS metres).
  Eigen::Vector3d Register(const std::string& from, const std::string& reference,
                           const std::string& dsm, const std::string& out) const {
    const testing::CommandResult o =
        RunCli("orient" + images_ + " --out " + path(out) + " --orientation " + path(from) +
               " --reference-dsm " + reference + " --dsm " + path(dsm));
    EXPECT_EQ(o.exit_code, 0) << o.out;
    std::ifstream f(path(out + "/orientation.json"));
    const nlohmann::json g = nlohmann::json::parse(f)["registration"];
    EXPECT_EQ(g["method"], "dsm");
    EXPECT_EQ(g["estimator"], "truncated-lsq");
    EXPECT_TRUE(g["converged"].get<bool>()) << g.dump();
    EXPECT_GT(g["relief_min_m_per_m"].get<double>(), 0.1) << g.dump();
    return Eigen::Vector3d(g["shift_crs"][0].get<double>(), g["shift_crs"][1].get<double>(),
                           g["shift_crs"][2].get<double>());
  }

  // The DSM's shift against the whole truth (what the evaluation moves it by).
  Eigen::Vector3d Shift(const std::string& dsm) const {
    const evaluation::Evaluation e =
        evaluation::Evaluate(evaluation::LoadDem(path(dsm)).value(),
                             evaluation::LoadDem(truth()).value(), evaluation::EvaluateOptions{})
            .value();
    return Eigen::Vector3d(e.alignment.shift.x, e.alignment.shift.y, e.alignment.dz);
  }

  // The figures of one chain and the bounds every chain must meet; `sample_lands` adds the
  // issue's bound on the sample-registered DSM.
  void Check(const char* what, const Eigen::Vector3d& before, const Eigen::Vector3d& applied,
             const Eigen::Vector3d& after, const Eigen::Vector3d& ideal, bool sample_lands) const {
    const Eigen::Vector3d whole_left = before - ideal;
    std::printf(
        "[measured] %s, seed %d: DSM shift vs truth before (%.3f, %.3f, %.3f) m; registered to "
        "the sample: applied (%.3f, %.3f, %.3f) m, after (%.3f, %.3f, %.3f) m (%.3f m "
        "horizontal); registered to the whole truth: applied (%.3f, %.3f, %.3f) m, left %.3f m "
        "horizontal, %.3f m vertical\n",
        what, seed_, before.x(), before.y(), before.z(), applied.x(), applied.y(), applied.z(),
        after.x(), after.y(), after.z(), after.head<2>().norm(), ideal.x(), ideal.y(), ideal.z(),
        whole_left.head<2>().norm(), whole_left.z());
    // The relative orientation alone leaves it displaced: the test is not met by doing nothing.
    EXPECT_GT(before.norm(), 0.3);
    // The second DSM is the first moved by the applied shift, to the matching's own change under
    // the moved cameras.
    EXPECT_LT((after - (before - applied)).norm(), 0.15);
    // The estimator on the ideal reference lands the DSM in place.
    EXPECT_LT(whole_left.head<2>().norm(), 0.25);
    EXPECT_LT(std::abs(whole_left.z()), 0.1);
    if (sample_lands) {
      EXPECT_LT(after.head<2>().norm(), 0.25);
      EXPECT_LT(std::abs(after.z()), 0.1);
    }
  }

 private:
  int seed_;
  testing::TempDir d_;
  nlohmann::json scene_;
  std::string images_, grid_;
};

// One pair (img_02 / img_03) on 200 m scenes: the 50 m sample holds one to three buildings.
// Measured at 85255c1 (main's dsm stage with its visibility test), pair img_02 / img_03 of 4
// oriented views; DSM1 vs truth (x, y, z) m; registered to the whole truth, what is left
// (predicted: DSM1 minus the applied shift); registered to the sample, what the re-run DSM leaves
// (horizontal / vertical):
//   seed 2: (-0.393, -0.052, -1.532); whole 0.002 / 0.000 m; sample 0.138 / 0.028 m [landed, with
//   the parabola fit] seed 3: (-1.882, -1.349, -0.747); whole 0.000 / 0.000 m; sample 0.627 / 0.021
//   m seed 4: (-0.269, +1.263, -0.019); whole 0.002 / 0.000 m; sample 0.696 / 0.131 m
// On seeds 3 and 4 the sample's DSM bias differs from the scene's by 0.62 and 0.73 m: SGM's
// errors at walls, tree crowns and shadows that differ between dates vary from building to
// building, and one to three buildings do not average them (bench/RESULTS.md, dsm, "Where issue
// 7's sample gap comes from"; with the truth's own disparities the sample lands 4 of 5 seeds, not
// seed 4's one long rotated building). Seeds 1-5 after the simulator fix of 804ce6c: 0.483 /
// 0.093, 0.138 / 0.028, 0.618 / 0.014, 0.734 / 0.126, 0.954 / 0.474 m. With the equiangular
// sub-pixel fit (SGM's default since 2026-12-24, for its lower noise on real images) the sample
// leaves 0.707 / 0.129, 0.272 / 0.009, 0.633 / 0.007, 0.556 / 0.110, 0.409 / 0.322 m: no seed
// lands within the 0.25 m, seed 2 moved from 0.138 to 0.272 m, seeds 4 and 5 came
// closer; on seed 5 (no pair in 10-30 degrees) even the whole truth leaves 0.379 m. One to three
// buildings are no sample for one pair; the fused 800 m chain below is the case that meets the
// issue's bound, on all five seeds. Here seeds 2 and 4 check the estimator on the whole truth
// and the registered re-run.
class SinglePair : public ::testing::TestWithParam<int> {};

TEST_P(SinglePair, RegistrationLandsTheDsmInPlace) {
  Chain chain(200, GetParam());
  ASSERT_EQ(chain.scene()["truth"]["sample_window"]["width"].get<int>(), 100);  // 50 m at 0.5 m
  chain.Orient("o1");
  chain.Dsm({2, 3}, "o1", "dsm1.tif");
  const Eigen::Vector3d applied = chain.Register("o1", chain.sample(), "dsm1.tif", "o2");
  const Eigen::Vector3d ideal = chain.Register("o1", chain.truth(), "dsm1.tif", "o3");
  chain.Dsm({2, 3}, "o2", "dsm2.tif");
  chain.Check("pair img_02 / img_03, 200 m", chain.Shift("dsm1.tif"), applied,
              chain.Shift("dsm2.tif"), ideal, false);
}

INSTANTIATE_TEST_SUITE_P(Seeds, SinglePair, ::testing::Values(2, 4),
                         [](const ::testing::TestParamInfo<int>& i) {
                           return fmt::format("Seed{}", i.param);
                         });

// The paper's chain on 800 m scenes (a 200 m sample: several street blocks): the pairs of the
// 10-30 degree filter (seed 5 has none: its pairs of >= 10 degrees), each pair's DSM with the
// relative orientation, their per-cell median (`sat2dsm fuse`) registered to the sample, and the
// fused DSM again with the registered RPCs. The median of pairs seen from different azimuths
// averages the direction-dependent wall, tree and shadow errors of each pair, and the sample holds
// enough buildings to average what is left. Measured (scratch chain with numpy's nanmedian, the
// same rule; bench/RESULTS.md, orientation, "The sample bound met"), horizontal / vertical m:
//   seed 1 (pairs 2-3, 3-4) 0.075 / 0.041; seed 2 (2-3, 2-4) 0.097 / 0.012; seed 3 (1-2, 1-3)
//   0.025 / 0.004; seed 4 (1-2, 1-4, 2-3, 3-4) 0.113 / 0.017; seed 5 (1-2, 1-4, 2-3, 3-4: no pair
//   in 10-30 degrees) 0.090 / 0.027.
// Pair 2-3 alone through the same chain: 0.126 / 0.037, 0.103 / 0.013, 0.746 / 0.018,
// 0.237 / 0.011, 0.309 / 0.012 m.
class Fused : public ::testing::TestWithParam<int> {};

TEST_P(Fused, RegistrationToTheSampleLandsTheFusedDsmInPlace) {
  Chain chain(800, GetParam());
  ASSERT_EQ(chain.scene()["truth"]["sample_window"]["width"].get<int>(), 400);  // 200 m
  const std::vector<std::pair<int, int>> pairs = chain.SelectedPairs();
  ASSERT_GE(pairs.size(), 2u);
  chain.Orient("o1");
  chain.FusedDsm(pairs, "o1", "fused1");
  const Eigen::Vector3d applied = chain.Register("o1", chain.sample(), "fused1.tif", "o2");
  const Eigen::Vector3d ideal = chain.Register("o1", chain.truth(), "fused1.tif", "o3");
  chain.FusedDsm(pairs, "o2", "fused2");
  chain.Check("median of the selected pairs, 800 m", chain.Shift("fused1.tif"), applied,
              chain.Shift("fused2.tif"), ideal, true);
}

INSTANTIATE_TEST_SUITE_P(Seeds, Fused, ::testing::Values(1, 2, 3, 4, 5),
                         [](const ::testing::TestParamInfo<int>& i) {
                           return fmt::format("Seed{}", i.param);
                         });

}  // namespace
}  // namespace sat2dsm

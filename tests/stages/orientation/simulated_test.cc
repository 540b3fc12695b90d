// Orientation on a simulated scene with known per-view pointing biases (issue 7): the adjusted
// relative biases against the reference view match the truth once the reference's bias is mapped
// through the ground and the one unobservable direction is removed; after registration to the
// truth DSM the block lands in place.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <set>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "stages/orientation/orientation.h"
#include "stages/orientation/truth_check.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"

namespace sat2dsm::orientation {
namespace {

// The simulated scene and its orientation, computed once for the binary.
struct SimScene {
  std::unique_ptr<sat2dsm::testing::TempDir> dir;
  simulation::ScenePlan plan;
  std::vector<std::string> images;
  OrientResult result;
  std::string error;  // of Orient, reported by every test
};

const SimScene& Scene() {
  static const SimScene* scene = [] {
    auto* s = new SimScene;
    s->dir = std::make_unique<sat2dsm::testing::TempDir>();
    simulation::SimulationOptions o;
    o.preset = "small";
    o.seed = 1;
    o.out_dir = s->dir->path();
    core::Result<simulation::ScenePlan> plan = simulation::PlanScene(o);
    plan.status().ThrowIfError();
    s->plan = std::move(plan).value();
    simulation::WriteScene(s->plan).ThrowIfError();
    for (const simulation::ViewPlan& v : s->plan.views)
      s->images.push_back(s->dir->path() + "/" + v.name + ".tif");
    OrientOptions oo;
    // truth_sample.tif is a roof-rich patch holding few tie points (34 in this scene, too flat to
    // fix a horizontal shift): register to the whole truth DSM.
    oo.reference_dsm = s->dir->path() + "/truth_dsm.tif";
    try {
      s->result = Orient(s->images, oo);
    } catch (const core::Error& e) {
      s->error = e.what();
    }
    return s;
  }();
  return *scene;
}

std::vector<core::RpcCamera> TrueCameras(const SimScene& s) {
  std::vector<core::RpcCamera> cams;
  for (const simulation::ViewPlan& v : s.plan.views) cams.emplace_back(v.rpc_true);
  return cams;
}

// The written RPCs with `corrections` applied.
std::vector<core::RpcCamera> FinalCameras(const SimScene& s,
                                          const std::vector<core::ImageCorrection>& corrections) {
  std::vector<core::RpcCamera> cams;
  for (size_t i = 0; i < s.plan.views.size(); ++i) {
    cams.emplace_back(s.plan.views[i].rpc_written);
    cams.back().set_correction(corrections[i]);
  }
  return cams;
}

Eigen::Vector3d Centre(const SimScene& s) {
  return {s.plan.centre.lon, s.plan.centre.lat, s.plan.centre.h};
}

TEST(Simulated, RelativeBiasesMatchTheTruthWithinATenthOfAPixel) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  std::vector<Eigen::Vector2d> bias, correction;
  for (size_t i = 0; i < s.plan.views.size(); ++i) {
    ASSERT_FALSE(s.result.bundle.views[i].excluded) << s.plan.views[i].name;
    bias.emplace_back(s.plan.views[i].bias_col, s.plan.views[i].bias_row);
    correction.push_back(s.result.bundle.views[i].correction.b);
  }
  const BiasTruthCheck c =
      CompareWithTrueBiases(TrueCameras(s), bias, correction, s.result.bundle.reference, Centre(s));
  for (size_t i = 0; i < bias.size(); ++i)
    std::printf("%s: bias (%.3f, %.3f) px, correction (%.3f, %.3f) px, error %.4f px\n",
                s.plan.views[i].name.c_str(), bias[i].x(), bias[i].y(), correction[i].x(),
                correction[i].y(), c.error_px[i]);
  std::printf("worst relative-bias error %.4f px (unobservable slide %.3f m along the ref ray)\n",
              c.worst_px, c.slide_m);
  EXPECT_LT(c.worst_px, 0.1);
  // The biases are a few pixels, so the check is not trivially met by zero corrections.
  EXPECT_GT(c.largest_relative_bias_px, 1.0);
}

// An orientation's relative biases against the scene's true ones (every view must be kept).
BiasTruthCheck CheckBiases(const SimScene& s, const OrientResult& r) {
  std::vector<Eigen::Vector2d> bias, correction;
  for (size_t i = 0; i < s.plan.views.size(); ++i) {
    EXPECT_FALSE(r.bundle.views[i].excluded) << s.plan.views[i].name;
    bias.emplace_back(s.plan.views[i].bias_col, s.plan.views[i].bias_row);
    correction.push_back(r.bundle.views[i].correction.b);
  }
  const BiasTruthCheck c =
      CompareWithTrueBiases(TrueCameras(s), bias, correction, r.bundle.reference, Centre(s));
  // The biases are a few pixels, so the check is not trivially met by zero corrections.
  EXPECT_GT(c.largest_relative_bias_px, 1.0);
  return c;
}

// Orientation of the six views from a subset of the 15 pairs: the worst relative-bias error.
double WorstBiasErrorWithPairs(const SimScene& s, const std::string& pairs) {
  OrientOptions oo;
  oo.pairs = ParsePairList(pairs, 6, "--pairs").value();
  const OrientResult r = Orient(s.images, oo);
  EXPECT_EQ(r.pairs.size(), oo.pairs.size());
  EXPECT_EQ(ToJson(r, oo)["parameters"]["pairs"].size(), oo.pairs.size());
  const BiasTruthCheck c = CheckBiases(s, r);
  std::printf("pairs %s: worst relative-bias error %.4f px\n", pairs.c_str(), c.worst_px);
  return c.worst_px;
}

// A pair fixes only the cross-epipolar part of its relative bias, so the pairs must tie each view
// by two pairs to the views before it (what stages/pairs' OrientationPairs builds): 9 of the 15
// pairs recover the biases within the same 0.1 px as every pair (measured 0.070 px). A chain of 5
// (connected, a tree) does not: measured 2.25 px, and 1.15 px when closed into a ring of 6.
TEST(Simulated, PairsTyingEachViewTwiceRecoverTheRelativeBiases) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  ASSERT_EQ(s.images.size(), 6u);
  EXPECT_LT(WorstBiasErrorWithPairs(s, "1-2,1-3,2-3,2-4,3-4,3-5,4-5,4-6,5-6"), 0.1);
  EXPECT_GT(WorstBiasErrorWithPairs(s, "1-2,2-3,3-4,4-5,5-6"), 1.0);
}

// The run's extra pairs, which only tie a view to the block, are matched with 2 x 2 windows
// (run's orientation.tie_windows), the candidates with all theirs (240 px windows: 3 x 2 and
// 3 x 3 over this scene's overlaps): the relative biases still come within the tenth of a pixel
// of the other tests, measured 0.018 px (bound 0.05 px). On this scene the figure is set by the
// weakest pair (2-4, 35 tie points), not by the windows: with every window 0.290 px, at 160 px
// windows 0.254 px with every window and 0.290 px with the tie-only pairs on 2 x 2. A tie-only
// pair whose reduced windows give fewer tie points than bundle.min_tie_points is matched again
// with all of them.
TEST(Simulated, TieOnlyPairsWithFewerWindowsRecoverTheRelativeBiases) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  OrientOptions oo;
  oo.tie_points.window_size = 240;
  oo.pairs = ParsePairList("1-2,1-3,2-3,2-4,3-4,3-5,4-5,4-6,5-6", 6, "--pairs").value();
  const std::set<std::pair<int, int>> tie_only = {{0, 2}, {1, 3}, {2, 4}, {3, 5}};
  oo.tie_only_pairs = tie_only;
  auto orient = [&] {
    std::map<std::pair<int, int>, PairTiePoints> by_pair;
    const OrientResult r = Orient(s.images, oo);
    for (const PairTiePoints& p : r.pairs) {
      std::printf("grid %d, floor %d: pair %d-%d: %d windows, %zu tie points\n", oo.tie_only_grid,
                  oo.bundle.min_tie_points, p.image1 + 1, p.image2 + 1, p.windows,
                  p.matches.size());
      by_pair[{p.image1, p.image2}] = p;
    }
    return std::pair{r, by_pair};
  };
  oo.tie_only_grid = 2;
  const auto [r, two] = orient();
  for (const auto& [pair, p] : two)
    if (tie_only.count(pair))
      EXPECT_EQ(p.windows, 4) << pair.first + 1 << "-" << pair.second + 1;
    else
      EXPECT_GE(p.windows, 6) << pair.first + 1 << "-" << pair.second + 1;
  const double worst = CheckBiases(s, r).worst_px;
  std::printf("tie-only pairs on 2 x 2 windows: worst relative-bias error %.4f px\n", worst);
  EXPECT_LT(worst, 0.05);
  // One window each: a pair with fewer than the floor's 12 tie points from it is matched again
  // with all its windows. Then a floor that only the pair with the most tie points from one
  // window meets: the others are matched again too.
  oo.tie_only_grid = 1;
  const auto one = orient().second;
  size_t most = 0;
  int fell_back = 0, again = 0;
  for (const auto& pair : tie_only) {
    const PairTiePoints& p = one.at(pair);
    if (p.windows == 1) {
      EXPECT_GE(p.matches.size(), 12u) << pair.first + 1 << "-" << pair.second + 1;
      most = std::max(most, p.matches.size());
    } else {
      ++fell_back;
    }
  }
  EXPECT_EQ(fell_back, 1);  // measured: 2-4 (35 tie points from all its 6 windows)
  oo.bundle.min_tie_points = static_cast<int>(most);
  for (const auto& [pair, p] : orient().second) {
    if (!tie_only.count(pair)) continue;
    const bool short_of_floor = one.at(pair).windows > 1 || one.at(pair).matches.size() < most;
    EXPECT_EQ(p.windows > 1, short_of_floor) << pair.first + 1 << "-" << pair.second + 1;
    again += short_of_floor;
  }
  EXPECT_GE(again, 2);
}

// Features detected on windows reduced 2x (orientation.detect_downsample = 2: SIFT's finest
// octave left out, the tie points 2.7-4.6x faster) recover the relative biases within a tenth of
// a pixel still, from a fifth as many tie points, but 5x less precisely. Measured 2026-12-24:
// 984 tie points against 5302, worst error 0.084 px against 0.017 px at full resolution; the
// same scene's registration to the truth DSM by tie points is then refused as undetermined (461
// tie points over it, standard error 0.49 m north). Hence the default stays 1.
TEST(Simulated, HalfResolutionFeaturesRecoverTheRelativeBiases) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  OrientOptions oo;
  oo.tie_points.detect_downsample = 2;
  const OrientResult r = Orient(s.images, oo);
  size_t ties = 0, ties_full = 0;
  for (const PairTiePoints& p : r.pairs) ties += p.matches.size();
  for (const PairTiePoints& p : s.result.pairs) ties_full += p.matches.size();
  const BiasTruthCheck c = CheckBiases(s, r);
  std::printf(
      "detect_downsample 2: %zu tie points (full resolution %zu), worst relative-bias "
      "error %.4f px\n",
      ties, ties_full, c.worst_px);
  EXPECT_EQ(ToJson(r, oo)["parameters"]["tie_points"]["detect_downsample"], 2);
  EXPECT_LT(ties, ties_full / 3);
  EXPECT_LT(c.worst_px, 0.1);
}

TEST(Simulated, PairsThatLeaveViewsApartAreRefused) {
  const SimScene& s = Scene();
  OrientOptions oo;
  oo.pairs = {{0, 1}, {2, 3}, {3, 4}, {4, 5}};
  try {
    Orient(s.images, oo);
    ADD_FAILURE() << "no error";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "orient: --pairs leaves the images in 2 groups no pair ties together: {img_01 "
              "img_02}, {img_03 img_04 img_05 img_06}; add a pair between each group and the "
              "others");
  }
  EXPECT_EQ(ParsePairList("1-2,,2-3", 3, "--pairs").message(),
            "--pairs: bad entry '': give pairs of two different image numbers from 1 to 3 as "
            "I-J, comma-separated (e.g. 1-2,2-3)");
  EXPECT_EQ(ParsePairList("2-2", 3, "--pairs").message(),
            "--pairs: bad entry '2-2': give pairs of two different image numbers from 1 to 3 as "
            "I-J, comma-separated (e.g. 1-2,2-3)");
  EXPECT_EQ(ParsePairList("1-2,2-1", 3, "--pairs").message(), "--pairs: pair '2-1' is given twice");
  EXPECT_EQ(ParsePairList("3-1", 3, "--pairs").value(), (std::vector<std::pair<int, int>>{{0, 2}}));
  oo.orientation_dir = "somewhere";
  oo.reference_dsm = "ref.tif";
  EXPECT_EQ(oo.Validate().message(),
            "--pairs chooses the pairs to match, but --orientation DIR matches nothing again (it "
            "takes DIR's tie points); drop one of them");
}

TEST(Simulated, RegistrationToTheTruthDsmLandsTheBlockInPlace) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  ASSERT_TRUE(s.result.registration.has_value());
  const Registration& reg = *s.result.registration;
  std::vector<core::ImageCorrection> bundle_only;
  for (const ViewResult& v : s.result.bundle.views) bundle_only.push_back(v.correction);
  double misfit_before = 0, misfit_after = 0;
  const Eigen::Vector3d before =
      BlockDisplacement(TrueCameras(s), FinalCameras(s, bundle_only), Centre(s), misfit_before);
  const Eigen::Vector3d after = BlockDisplacement(
      TrueCameras(s), FinalCameras(s, s.result.corrections), Centre(s), misfit_after);
  std::printf(
      "registration: %d/%d tie points over the reference, %d inliers, |dh| rms %.3f -> "
      "%.3f m, shift ENU (%.3f, %.3f, %.3f) m, %d iterations\n",
      reg.points_inside, reg.points, reg.inliers, reg.before_m.rms_px, reg.after_m.rms_px,
      reg.enu_m.x(), reg.enu_m.y(), reg.enu_m.z(), reg.iterations);
  std::printf(
      "block displacement vs truth: before (%.3f, %.3f, %.3f) m (misfit %.3f px), after "
      "(%.3f, %.3f, %.3f) m (misfit %.3f px)\n",
      before.x(), before.y(), before.z(), misfit_before, after.x(), after.y(), after.z(),
      misfit_after);
  EXPECT_TRUE(reg.converged);
  // Before registration the block sits where the reference view's bias put it (about a metre):
  // the test is not met by doing nothing.
  EXPECT_GT(before.head<2>().norm(), 0.5);
  EXPECT_LT(after.head<2>().norm(), 0.25);
  EXPECT_LT(std::abs(after.z()), 0.1);
  // The shift is a rigid 3D move: it keeps the block consistent.
  EXPECT_LT(misfit_after, 0.1);
}

TEST(Registration, ClearErrors) {
  const SimScene& s = Scene();
  std::vector<core::RpcCamera> cams;
  for (const simulation::ViewPlan& v : s.plan.views) cams.emplace_back(v.rpc_written);
  const std::string dsm = s.dir->path() + "/truth_sample.tif";
  try {
    RegisterToReference({}, dsm, cams, {});
    ADD_FAILURE() << "no error without points";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()), "orient: --reference-dsm " + dsm +
                                         ": no tie points to register (the adjustment left none)");
  }
  // Points a degree away: outside the DSM.
  const Eigen::Vector3d far(s.plan.centre.lon + 1, s.plan.centre.lat, s.plan.centre.h);
  try {
    RegisterToReference({far, far, far}, dsm, cams, {});
    ADD_FAILURE() << "no error for points outside the DSM";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "orient: --reference-dsm " + dsm +
                  " does not cover the tie points (the images' overlap); give a DSM over the "
                  "scene");
  }
  // Points 100 m above the surface: all beyond the blunder threshold.
  const std::string full = s.dir->path() + "/truth_dsm.tif";
  const std::vector<Eigen::Vector3d> high(
      20, Eigen::Vector3d(s.plan.centre.lon, s.plan.centre.lat, s.plan.h_max + 100));
  try {
    RegisterToReference(high, full, cams, {});
    ADD_FAILURE() << "no error for points far above the DSM";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "orient: --reference-dsm " + full +
                  ": only 0 of 20 tie points lie over it within the blunder threshold (6 m) and "
                  "below the slope limit (1); check that it covers the scene and uses "
                  "ellipsoidal heights");
  }
  // The scene's own adjusted tie points, one Gauss-Newton iteration: not settled, refused with
  // the caller's remedy (run names its config keys, orient its flags).
  std::vector<core::ImageCorrection> bundle_only;
  for (const ViewResult& v : s.result.bundle.views) bundle_only.push_back(v.correction);
  const std::vector<core::RpcCamera> adjusted = FinalCameras(s, bundle_only);
  RegistrationOptions one;
  one.max_iterations = 1;
  one.tie_point_remedy = "Do what the caller says.";
  try {
    RegisterToReference(TiePointsOnGround(adjusted, s.result.pairs, s.result.bundle), full,
                        adjusted, one);
    ADD_FAILURE() << "no error for a shift that did not converge";
  } catch (const core::Error& e) {
    const std::string m = e.what();
    EXPECT_EQ(m.rfind("orient: --reference-dsm " + full + ": the least-squares shift of the ", 0),
              0u)
        << m;
    EXPECT_NE(m.find(" tie points over it did not converge in 1 iterations (last ("),
              std::string::npos)
        << m;
    EXPECT_EQ(m.substr(m.size() - 45), "nothing was applied. Do what the caller says.") << m;
  }
  RegistrationOptions bad;
  bad.blunder_m = 0;
  EXPECT_EQ(bad.Validate().message(),
            "registration blunder threshold must be > 0 metres, got 0.000000");
}

// The truth DSM displaced by `shift` (x, y in its CRS's metres, z metres), written to `path`.
void WriteDisplacedTruth(const SimScene& s, const Eigen::Vector3d& shift, const std::string& path,
                         bool with_crs = true) {
  const core::Dataset truth = core::Dataset::Open(s.dir->path() + "/truth_dsm.tif").value();
  core::Raster<float> z = truth.ReadFloat({0, 0, truth.width(), truth.height()});
  for (int64_t y = 0; y < z.height(); ++y)
    for (int64_t x = 0; x < z.width(); ++x) z(x, y) += static_cast<float>(shift.z());
  core::GeoTiffOptions o;
  o.wkt = with_crs ? truth.projection_wkt() : "";
  core::GeoTransform t = truth.geotransform();
  t.c[0] += shift.x(), t.c[3] += shift.y();
  o.transform = t;
  core::WriteGeoTiff(path, z, o).ThrowIfError();
}

TEST(Registration, DenseDsmWithAPlantedShiftAgainstTheTruthSample) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  // The DSM sits 0.7 m east, 0.4 m south and 0.5 m above the truth: moving it back fits.
  const Eigen::Vector3d planted(0.7, -0.4, 0.5);
  const std::string dsm = s.dir->path() + "/planted_dsm.tif";
  WriteDisplacedTruth(s, planted, dsm);
  std::vector<core::ImageCorrection> bundle_only;
  for (const ViewResult& v : s.result.bundle.views) bundle_only.push_back(v.correction);
  const std::vector<core::RpcCamera> cams = FinalCameras(s, bundle_only);
  const std::string sample = s.dir->path() + "/truth_sample.tif";
  const Registration r = RegisterDsmToReference(dsm, sample, cams, {});
  std::printf(
      "dense registration to truth_sample: shift (%.4f, %.4f, %.4f) m (truth (-0.7, 0.4, "
      "-0.5)), ENU (%.4f, %.4f, %.4f) m, %d of %d cells, |dh| rms %.3f -> %.4f m, %d "
      "iterations\n",
      r.dx, r.dy, r.dz, r.enu_m.x(), r.enu_m.y(), r.enu_m.z(), r.inliers, r.points,
      r.before_m.rms_px, r.after_m.rms_px, r.iterations);
  EXPECT_EQ(r.method, "dsm");
  EXPECT_TRUE(r.converged);
  EXPECT_LT(std::abs(r.dx + planted.x()), 0.05);
  EXPECT_LT(std::abs(r.dy + planted.y()), 0.05);
  EXPECT_LT(std::abs(r.dz + planted.z()), 0.05);
  // UTM grid north is within a degree of true north here: the ENU shift agrees to a few cm.
  EXPECT_LT((r.enu_m + planted).norm(), 0.05);
  EXPECT_GT(r.inliers, 1000);
  EXPECT_LT(r.after_m.rms_px, 0.1 * r.before_m.rms_px);
  // The image shifts realise the ground shift: every new camera sees g + shift where the old one
  // saw g (at the centre exactly, 100 m away to a hundredth of a pixel).
  ASSERT_EQ(r.image_shift_px.size(), cams.size());
  const Eigen::Vector2d mpd = core::MetresPerDegree(r.centre.y(), r.centre.z());
  const Eigen::Vector3d move(r.enu_m.x() / mpd.x(), r.enu_m.y() / mpd.y(), r.enu_m.z());
  double worst = 0;
  for (size_t i = 0; i < cams.size(); ++i) {
    core::RpcCamera moved = cams[i];
    moved.set_correction(bundle_only[i].Then(
        core::ImageCorrection::Shift(r.image_shift_px[i].x(), r.image_shift_px[i].y())));
    for (const Eigen::Vector3d& off :
         {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(100 / mpd.x(), 100 / mpd.y(), 0)}) {
      const Eigen::Vector3d g = r.centre + off, m = g + move;
      const double e =
          (moved.Project(m.x(), m.y(), m.z()) - cams[i].Project(g.x(), g.y(), g.z())).norm();
      worst = std::max(worst, e);
      if (off.isZero()) EXPECT_LT(e, 1e-6) << s.plan.views[i].name;
    }
  }
  std::printf("image shifts vs the ground shift: worst %.2e px\n", worst);
  EXPECT_LT(worst, 0.01);
}

TEST(Registration, DenseDsmClearErrors) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  std::vector<core::RpcCamera> cams;
  for (const simulation::ViewPlan& v : s.plan.views) cams.emplace_back(v.rpc_written);
  const std::string sample = s.dir->path() + "/truth_sample.tif";
  const std::string bare = s.dir->path() + "/no_crs_dsm.tif";
  WriteDisplacedTruth(s, Eigen::Vector3d::Zero(), bare, false);
  try {
    RegisterDsmToReference(bare, sample, cams, {});
    ADD_FAILURE() << "no error for a DSM without CRS";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "orient: --dsm " + bare + " has no CRS; give a georeferenced DSM (GeoTIFF with CRS)");
  }
  // 5 km to the east: no overlap with the reference.
  const std::string away = s.dir->path() + "/away_dsm.tif";
  WriteDisplacedTruth(s, Eigen::Vector3d(5000, 0, 0), away);
  try {
    RegisterDsmToReference(away, sample, cams, {});
    ADD_FAILURE() << "no error for a DSM 5 km away";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()).rfind(
                  "orient: --dsm " + away + " does not overlap " + sample + ": DSM extent", 0),
              0u)
        << e.what();
  }
  // One Gauss-Newton iteration does not settle the planted shift (it ends 0.04 m short): refused,
  // not applied.
  const std::string planted = s.dir->path() + "/planted_dsm.tif";
  WriteDisplacedTruth(s, Eigen::Vector3d(0.7, -0.4, 0.5), planted);
  RegistrationOptions one;
  one.max_iterations = 1;
  try {
    RegisterDsmToReference(planted, sample, cams, one);
    ADD_FAILURE() << "no error for a shift that did not converge";
  } catch (const core::Error& e) {
    const std::string m = e.what();
    EXPECT_EQ(m.rfind("orient: registering --dsm " + planted + " to --reference-dsm " + sample +
                          ": the truncated-lsq shift did not converge in 1 iterations (last (",
                      0),
              0u)
        << m;
    EXPECT_NE(m.find("nothing was applied. Give a larger reference or a cleaner DSM"),
              std::string::npos)
        << m;
  }
  // A reference with ridges running north-south only (the sample's heights replaced by 2 m
  // ridges every 31 m): north is not determined, and the message names the component and the
  // figure.
  const std::string flat = s.dir->path() + "/flat_sample.tif";
  {
    const core::Dataset ds = core::Dataset::Open(sample).value();
    core::Raster<float> z(ds.width(), ds.height(), 0.0f);
    for (int64_t y = 0; y < z.height(); ++y)
      for (int64_t x = 0; x < z.width(); ++x)
        z(x, y) = static_cast<float>(100 + 2 * std::sin(x / 10.0));  // 0.5 m cells
    core::GeoTiffOptions go;
    go.wkt = ds.projection_wkt();
    go.transform = ds.geotransform();
    core::WriteGeoTiff(flat, z, go).ThrowIfError();
  }
  const std::string flat_dsm = s.dir->path() + "/flat_dsm.tif";
  {
    const core::Dataset ds = core::Dataset::Open(flat).value();
    core::Raster<float> z = ds.ReadFloat({0, 0, ds.width(), ds.height()});
    core::GeoTiffOptions go;
    go.wkt = ds.projection_wkt();
    go.transform = ds.geotransform();
    core::WriteGeoTiff(flat_dsm, z, go).ThrowIfError();
  }
  try {
    RegisterDsmToReference(flat_dsm, flat, cams, {});
    ADD_FAILURE() << "no error for a flat reference";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "orient: registering --dsm " + flat_dsm + " to --reference-dsm " + flat +
                  ": the horizontal shift is not determined: the 9216 cells fitted have an rms "
                  "slope of 0.00% along north-south (y) (the weakest direction), below 1%; "
                  "nothing was applied. Give a reference with relief (buildings, terrain) in "
                  "both directions");
  }
  OrientOptions o;
  o.dsm = away;
  EXPECT_EQ(o.Validate().message(), "--dsm needs --reference-dsm: the surface to register it to");
  o.reference_dsm = sample;
  EXPECT_EQ(o.Validate().message(),
            "--dsm needs --orientation DIR: the orientation whose RPCs made the DSM (sat2dsm dsm "
            "--orientation DIR); the registration shift is composed after its corrections");
}

}  // namespace
}  // namespace sat2dsm::orientation

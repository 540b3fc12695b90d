// Orientation on a simulated scene with known per-view pointing biases (issue 7): the adjusted
// relative biases against the reference view match the truth once the reference's bias is mapped
// through the ground and the one unobservable direction is removed; after registration to the
// truth DSM the block lands in place.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <memory>

#include "core/rpc.h"
#include "stages/orientation/orientation.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"

namespace sat2dsm::orientation {
namespace {

// d(col, row) / d(east, north, up) in pixels per metre, by central differences at `g`.
Eigen::Matrix<double, 2, 3> GroundJacobian(const core::RpcCamera& cam, const Eigen::Vector3d& g) {
  const Eigen::Vector2d mpd = core::MetresPerDegree(g.y(), g.z());
  const double step = 1.0;  // metres
  const Eigen::Vector3d d[3] = {{step / mpd.x(), 0, 0}, {0, step / mpd.y(), 0}, {0, 0, step}};
  Eigen::Matrix<double, 2, 3> j;
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d a = g + d[k], b = g - d[k];
    j.col(k) = (cam.Project(a.x(), a.y(), a.z()) - cam.Project(b.x(), b.y(), b.z())) / (2 * step);
  }
  return j;
}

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

TEST(Simulated, RelativeBiasesMatchTheTruthWithinATenthOfAPixel) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  const std::vector<simulation::ViewPlan>& views = s.plan.views;
  const int n = static_cast<int>(views.size());
  const int ref = s.result.bundle.reference;
  const Eigen::Vector3d g(s.plan.centre.lon, s.plan.centre.lat, s.plan.centre.h);
  std::vector<Eigen::Matrix<double, 2, 3>> jac(n);
  for (int i = 0; i < n; ++i) jac[i] = GroundJacobian(core::RpcCamera(views[i].rpc_true), g);
  // Written RPC = true + b_i; the adjustment adds c_i (c_ref = 0). The corrected set equals the
  // true cameras seen through a ground displaced by delta with J_ref delta = b_ref, so
  // c_i = -b_i + J_i delta. delta is known up to t * (the reference ray), which tie points cannot
  // observe: take the minimum-norm delta and fit t over all views.
  const Eigen::Vector2d b_ref(views[ref].bias_col, views[ref].bias_row);
  const Eigen::Matrix<double, 2, 3>& jr = jac[ref];
  const Eigen::Vector3d delta0 = jr.transpose() * (jr * jr.transpose()).inverse() * b_ref;
  Eigen::JacobiSVD<Eigen::Matrix<double, 2, 3>> svd(jr, Eigen::ComputeFullV);
  const Eigen::Vector3d ray = svd.matrixV().col(2);  // null space of J_ref
  std::vector<Eigen::Vector2d> r(n);
  std::vector<Eigen::Vector2d> along(n);
  double num = 0, den = 0;
  for (int i = 0; i < n; ++i) {
    ASSERT_FALSE(s.result.bundle.views[i].excluded) << views[i].name;
    const Eigen::Vector2d c = s.result.bundle.views[i].correction.b;
    r[i] = c + Eigen::Vector2d(views[i].bias_col, views[i].bias_row) - jac[i] * delta0;
    along[i] = jac[i] * ray;
    num += r[i].dot(along[i]);
    den += along[i].squaredNorm();
  }
  const double t = num / den;
  double worst = 0;
  for (int i = 0; i < n; ++i) {
    const double e = (r[i] - t * along[i]).norm();
    std::printf("%s: bias (%.3f, %.3f) px, correction (%.3f, %.3f) px, error %.4f px\n",
                views[i].name.c_str(), views[i].bias_col, views[i].bias_row,
                s.result.bundle.views[i].correction.b.x(),
                s.result.bundle.views[i].correction.b.y(), e);
    worst = std::max(worst, e);
  }
  std::printf("worst relative-bias error %.4f px (unobservable slide %.3f m along the ref ray)\n",
              worst, t);
  EXPECT_LT(worst, 0.1);
  // The biases are a few pixels, so the check is not trivially met by zero corrections.
  double largest_bias = 0;
  for (int i = 0; i < n; ++i)
    if (i != ref)
      largest_bias = std::max(
          largest_bias, (Eigen::Vector2d(views[i].bias_col, views[i].bias_row) - b_ref).norm());
  EXPECT_GT(largest_bias, 1.0);
}

// The ground displacement delta (east, north, up metres) with final_i(g) = true_i(g + delta) for
// every view, by least squares at the scene centre: the shift of a DSM made with these cameras.
Eigen::Vector3d BlockDisplacement(const SimScene& s, const std::vector<core::ImageCorrection>& corr,
                                  double& misfit_px) {
  const Eigen::Vector3d g(s.plan.centre.lon, s.plan.centre.lat, s.plan.centre.h);
  const int n = static_cast<int>(s.plan.views.size());
  Eigen::MatrixXd a(2 * n, 3);
  Eigen::VectorXd d(2 * n);
  for (int i = 0; i < n; ++i) {
    const simulation::ViewPlan& v = s.plan.views[i];
    const core::RpcCamera truth(v.rpc_true);
    core::RpcCamera final_cam(v.rpc_written);
    final_cam.set_correction(corr[i]);
    a.middleRows(2 * i, 2) = GroundJacobian(truth, g);
    d.segment(2 * i, 2) =
        final_cam.Project(g.x(), g.y(), g.z()) - truth.Project(g.x(), g.y(), g.z());
  }
  const Eigen::Vector3d delta = a.colPivHouseholderQr().solve(d);
  misfit_px = (a * delta - d).cwiseAbs().maxCoeff();
  return delta;
}

TEST(Simulated, RegistrationToTheTruthDsmLandsTheBlockInPlace) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.error, "");
  ASSERT_TRUE(s.result.registration.has_value());
  const Registration& reg = *s.result.registration;
  std::vector<core::ImageCorrection> bundle_only;
  for (const ViewResult& v : s.result.bundle.views) bundle_only.push_back(v.correction);
  double misfit_before = 0, misfit_after = 0;
  const Eigen::Vector3d before = BlockDisplacement(s, bundle_only, misfit_before);
  const Eigen::Vector3d after = BlockDisplacement(s, s.result.corrections, misfit_after);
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
  RegistrationOptions bad;
  bad.blunder_m = 0;
  EXPECT_EQ(bad.Validate().message(),
            "registration blunder threshold must be > 0 metres, got 0.000000");
}

}  // namespace
}  // namespace sat2dsm::orientation

// Epipolar rectification of RPC pairs: row agreement of truth ground points on a simulated scene
// (truth biases applied as corrections) and on the real Pleiades pair, vertical parallax of tie
// points, triangulation round trip, SGM on a simulated rectified pair, bad input, seam suite.
#include "stages/epipolar/rectify.h"

#include <gtest/gtest.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/sgm/sgm.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tiling/engine.h"
#include "tiling/footprint.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::epipolar {
namespace {

// The tiny simulated scene (planned once for the whole test binary).
struct Sim {
  simulation::ScenePlan plan;
  std::vector<core::RpcCamera> cams;  // written RPCs with the truth bias undone as a correction
  core::Raster<float> truth;          // truth DSM, full grid
  GroundTile scene;
};

const Sim& TinyScene() {
  static const Sim* sim = [] {
    simulation::SimulationOptions o;
    o.preset = "tiny";
    o.seed = 1;
    o.threads = 2;
    static testing::TempDir out;  // planning writes nothing; the option is required
    o.out_dir = out / "scene";
    auto* s = new Sim{std::move(simulation::PlanScene(o)).value(), {}, {}, {}};
    for (const simulation::ViewPlan& v : s->plan.views) {
      core::RpcCamera c(v.rpc_written, v.name);
      c.set_correction(core::ImageCorrection::Shift(-v.bias_col, -v.bias_row));
      s->cams.push_back(c);
    }
    s->truth =
        simulation::RenderTruthWindow(s->plan, {0, 0, s->plan.truth_width, s->plan.truth_height});
    const double res = s->plan.truth_res;
    s->scene = {s->plan.epsg,
                s->plan.truth_x_min,
                s->plan.truth_y_max - res * s->plan.truth_height,
                s->plan.truth_x_min + res * s->plan.truth_width,
                s->plan.truth_y_max,
                s->plan.h_min,
                s->plan.h_max};
    return s;
  }();
  return *sim;
}

View SimView(const Sim& s, int i) {
  const auto& v = s.plan.views[i];
  return {&s.cams[i], {0, 0, v.width, v.height}, v.name};
}

// Ground points (lon, lat, h) of a DSM every `step` cells (finite cells only).
std::vector<Eigen::Vector3d> DsmPoints(const core::Raster<float>& dsm, const core::GeoTransform& gt,
                                       int epsg, int step) {
  std::vector<double> x, y, h;
  for (int64_t r = 0; r < dsm.height(); r += step)
    for (int64_t c = 0; c < dsm.width(); c += step) {
      if (!std::isfinite(dsm(c, r))) continue;
      double gx, gy;
      gt.PixelToGeo(c + 0.5, r + 0.5, gx, gy);
      x.push_back(gx);
      y.push_back(gy);
      h.push_back(dsm(c, r));
    }
  tiling::CrsTransform(tiling::WktFromEpsg(epsg).value()).Transform(x.size(), x.data(), y.data());
  std::vector<Eigen::Vector3d> p;
  for (size_t i = 0; i < x.size(); ++i) p.emplace_back(x[i], y[i], h[i]);
  return p;
}

struct RowErrors {
  double max_abs = 0, rms = 0;
  int n = 0;
};

RowErrors RowDifferences(const Rectification& r, const core::RpcCamera& c1,
                         const core::RpcCamera& c2, const std::vector<Eigen::Vector3d>& pts) {
  RowErrors e;
  for (const Eigen::Vector3d& g : pts) {
    const Eigen::Vector2d a = r.ToEpi1(c1.Project(g.x(), g.y(), g.z()));
    const Eigen::Vector2d b = r.ToEpi2(c2.Project(g.x(), g.y(), g.z()));
    const double d = b.y() - a.y();
    e.max_abs = std::max(e.max_abs, std::abs(d));
    e.rms += d * d;
    ++e.n;
  }
  e.rms = std::sqrt(e.rms / std::max(e.n, 1));
  return e;
}

core::GeoTransform SimTruthTransform(const Sim& s) {
  core::GeoTransform gt;
  gt.c = {s.plan.truth_x_min, s.plan.truth_res, 0, s.plan.truth_y_max, 0, -s.plan.truth_res};
  return gt;
}

TEST(Rectify, SimulatedTruthPointsShareRows) {
  const Sim& s = TinyScene();
  ASSERT_GE(s.cams.size(), 2u);
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  core::Result<PairPlan> plan = PlanPair(v1, v2, s.scene);
  ASSERT_TRUE(plan.ok()) << plan.message();
  // The planned range covers the disparities of all truth points (checked below on the tile).
  core::Result<Rectification> r = RectifyTile(*plan, v1, v2, s.scene);
  ASSERT_TRUE(r.ok()) << r.message();
  const auto pts = DsmPoints(s.truth, SimTruthTransform(s), s.plan.epsg, 3);
  const RowErrors e = RowDifferences(*r, s.cams[0], s.cams[1], pts);
  double dlo = 1e9, dhi = -1e9;
  for (const auto& g : pts) {
    const double d = r->ToEpi1(s.cams[0].Project(g.x(), g.y(), g.z())).x() -
                     r->ToEpi2(s.cams[1].Project(g.x(), g.y(), g.z())).x();
    dlo = std::min(dlo, d);
    dhi = std::max(dhi, d);
  }
  std::printf(
      "sim tiny %s/%s: %d truth points, row difference max %.4f px rms %.4f px; truth "
      "disparities [%.2f, %.2f] within plan [%d, %d]; k %.4f..%.4f px/m, %.1f deg\n",
      v1.name.c_str(), v2.name.c_str(), e.n, e.max_abs, e.rms, dlo, dhi, plan->dmin, plan->dmax,
      plan->k_min, plan->k_max, plan->intersection_deg);
  EXPECT_GT(e.n, 500);
  EXPECT_LT(e.max_abs, 0.1);
  EXPECT_GE(dlo, plan->dmin);
  EXPECT_LE(dhi, plan->dmax);
  // Without the bias correction the rows disagree by about the cross-epipolar part of the bias.
  core::RpcCamera raw1(s.plan.views[0].rpc_written), raw2(s.plan.views[1].rpc_written);
  const RowErrors biased = RowDifferences(*r, raw1, raw2, pts);
  std::printf("same affines, uncorrected RPCs: row difference rms %.3f px\n", biased.rms);
  EXPECT_GT(biased.rms, 1.0);  // the truth correction is what brings the rows together
}

// Tiles of a quarter of the scene, rectified separately under the one pair plan: rows agree and
// every truth disparity lies in the plan's range; the same ground point triangulates to the same
// height from two tiles.
TEST(Rectify, SubTilesFollowThePairPlan) {
  const Sim& s = TinyScene();
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  const PairPlan plan = PlanPair(v1, v2, s.scene).value();
  const auto pts = DsmPoints(s.truth, SimTruthTransform(s), s.plan.epsg, 5);
  const double xm = 0.5 * (s.scene.xmin + s.scene.xmax), ym = 0.5 * (s.scene.ymin + s.scene.ymax);
  double worst_row = 0, dlo = 1e9, dhi = -1e9, max_dh = 0;
  std::vector<Rectification> rects;
  for (int q = 0; q < 4; ++q) {
    GroundTile t = s.scene;
    (q % 2 ? t.xmin : t.xmax) = xm;
    (q / 2 ? t.ymin : t.ymax) = ym;
    const Rectification r = RectifyTile(plan, v1, v2, t).value();
    EXPECT_EQ(r.dmin, plan.dmin);
    EXPECT_EQ(r.dmax, plan.dmax);
    worst_row = std::max(worst_row, RowDifferences(r, s.cams[0], s.cams[1], pts).max_abs);
    for (const auto& g : pts) {
      const Eigen::Vector2d a = r.ToEpi1(s.cams[0].Project(g.x(), g.y(), g.z()));
      const Eigen::Vector2d b = r.ToEpi2(s.cams[1].Project(g.x(), g.y(), g.z()));
      dlo = std::min(dlo, a.x() - b.x());
      dhi = std::max(dhi, a.x() - b.x());
      const GroundPoint p = Triangulate(r, s.cams[0], s.cams[1], a.x(), a.y(), a.x() - b.x());
      max_dh = std::max(max_dh, std::abs(p.h - g.z()));
    }
  }
  std::printf(
      "4 sub-tiles under one plan: worst row difference %.4f px over the whole scene, truth d "
      "[%.2f, %.2f] in [%d, %d], max |dh| %.4f m\n",
      worst_row, dlo, dhi, plan.dmin, plan.dmax, max_dh);
  EXPECT_LT(worst_row, 0.1);
  EXPECT_GE(dlo, plan.dmin);
  EXPECT_LE(dhi, plan.dmax);
  EXPECT_LT(max_dh, 0.01);
}

TEST(Rectify, TriangulationInvertsTheRectification) {
  const Sim& s = TinyScene();
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  const PairPlan plan = PlanPair(v1, v2, s.scene).value();
  const Rectification r = RectifyTile(plan, v1, v2, s.scene).value();
  const auto pts = DsmPoints(s.truth, SimTruthTransform(s), s.plan.epsg, 17);
  double max_dh = 0, max_res = 0;
  for (const auto& g : pts) {
    const Eigen::Vector2d a = r.ToEpi1(s.cams[0].Project(g.x(), g.y(), g.z()));
    const Eigen::Vector2d b = r.ToEpi2(s.cams[1].Project(g.x(), g.y(), g.z()));
    // Rows differ by < 0.1 px (previous test); the disparity is read on the left row.
    const GroundPoint p = Triangulate(r, s.cams[0], s.cams[1], a.x(), a.y(), a.x() - b.x());
    ASSERT_TRUE(p.ok);
    max_dh = std::max(max_dh, std::abs(p.h - g.z()));
    max_res = std::max(max_res, p.residual_px);
  }
  std::printf("triangulation of %zu truth points: max |dh| %.4f m, max residual %.4f px\n",
              pts.size(), max_dh, max_res);
  // The remaining error is the row difference (< 0.1 px) spread over both images.
  EXPECT_LT(max_dh, 0.01);
  EXPECT_LT(max_res, 0.06);
}

// The real Pleiades pair with the s2p DSM as ground points (the geometry of the RPCs, not truth).
struct Pleiades {
  core::RpcCamera c1, c2;
  View v1, v2;
  core::Raster<float> dsm;
  core::GeoTransform gt;
  int epsg;
  GroundTile scene;
};

Pleiades LoadPleiades() {
  const std::string dir = testing::DataPath("pleiades-s2p/pair/");
  core::Dataset i1 = std::move(core::Dataset::Open(dir + "img_01.tif")).value();
  core::Dataset i2 = std::move(core::Dataset::Open(dir + "img_02.tif")).value();
  core::Dataset d = std::move(core::Dataset::Open(dir + "s2p_dsm.tif")).value();
  Pleiades p{core::LoadRpcCamera(dir + "img_01.tif").value(),
             core::LoadRpcCamera(dir + "img_02.tif").value(),
             {},
             {},
             d.ReadFloat(d.full_window(), 1, std::nanf("")),
             d.geotransform(),
             d.epsg(),
             {}};
  p.v1 = {&p.c1, i1.full_window(), "img_01"};
  p.v2 = {&p.c2, i2.full_window(), "img_02"};
  float lo = 1e9f, hi = -1e9f;
  for (float v : p.dsm.values())
    if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  double x0, y0, x1, y1;
  p.gt.PixelToGeo(0, 0, x0, y1);
  p.gt.PixelToGeo(static_cast<double>(d.width()), static_cast<double>(d.height()), x1, y0);
  p.scene = {p.epsg, x0, y0, x1, y1, lo, hi};
  return p;
}

TEST(Rectify, PleiadesPairSharesRowsAndTiePointsHaveNoParallax) {
  const std::string dir = testing::DataPath("pleiades-s2p/pair/");
  SAT2DSM_REQUIRE_FILE(dir + "s2p_dsm.tif");
  Pleiades p = LoadPleiades();
  p.v1.camera = &p.c1;
  p.v2.camera = &p.c2;
  const PairPlan plan = PlanPair(p.v1, p.v2, p.scene).value();
  const Rectification r = RectifyTile(plan, p.v1, p.v2, p.scene).value();
  const auto pts = DsmPoints(p.dsm, p.gt, p.epsg, 4);
  const RowErrors e = RowDifferences(r, p.c1, p.c2, pts);
  std::printf(
      "Pleiades pair, %.0f x %.0f m tile, heights [%.0f, %.0f] m: %d s2p DSM points, row "
      "difference max %.4f px rms %.4f px; plan d [%d, %d], window %lldx%lld\n",
      p.scene.xmax - p.scene.xmin, p.scene.ymax - p.scene.ymin, p.scene.h_min, p.scene.h_max, e.n,
      e.max_abs, e.rms, plan.dmin, plan.dmax, static_cast<long long>(r.window.width),
      static_cast<long long>(r.window.height));
  EXPECT_GT(e.n, 10000);
  EXPECT_LT(e.max_abs, 0.1);
  // s2p's RPC-predicted tie points (x1 y1 x2 y2).
  std::ifstream in(dir + "s2p_matches_from_rpc.txt");
  std::vector<std::pair<Eigen::Vector2d, Eigen::Vector2d>> m;
  double a, b, c, d;
  while (in >> a >> b >> c >> d) m.push_back({{a, b}, {c, d}});
  ASSERT_EQ(m.size(), 125u);
  const ParallaxStats ps = VerticalParallax(r, m);
  std::printf("s2p tie points: vertical parallax median |dy| %.4f px, rms %.4f, max %.4f\n",
              ps.median_abs, ps.rms, ps.max_abs);
  EXPECT_EQ(ps.count, 125);
  EXPECT_LT(ps.max_abs, 0.1);
}

// The rectification of the tiny scene's first pair over the whole scene.
Rectification TinyRectification(const Sim& s) {
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  const PairPlan plan = PlanPair(v1, v2, s.scene).value();
  return RectifyTile(plan, v1, v2, s.scene).value();
}

// The image window of `view` that epipolar grid `m` needs, rendered by the simulator as float DNs.
core::Raster<float> RenderEpipolarSource(const Sim& s, const Rectification& r, int view,
                                         const Affine23& m) {
  const core::Window w = EpipolarFootprint(m, r.window, SimView(s, view).extent, 0).window();
  const core::Raster<uint16_t> dn = simulation::RenderViewWindow(s.plan, view, w);
  core::Raster<float> f(w);
  for (size_t i = 0; i < f.size(); ++i) f.data()[i] = dn.data()[i];
  return f;
}

TEST(Rectify, SimulatedRectifiedPairParallaxAndSgm) {
  const Sim& s = TinyScene();
  const Rectification r = TinyRectification(s);
  auto read = [&](int view, const Affine23& m) { return RenderEpipolarSource(s, r, view, m); };
  const EpipolarPair pair = ResampleTile(r, read(0, r.epi_to_img1), read(1, r.epi_to_img2)).value();
  const ParallaxStats ps = MeasureParallaxOnPair(pair, r.dmin, r.dmax);
  std::printf("SIFT matches on the rectified simulated pair: %d, median |dy| %.3f px rms %.3f\n",
              ps.count, ps.median_abs, ps.rms);
  EXPECT_GT(ps.count, 20);
  // SIFT keypoint localisation noise (~0.3 px on this small 11-bit scene) dominates: the
  // geometric row agreement above is 0.003 px.
  EXPECT_LT(ps.median_abs, 0.5);
}

// Bilinear value of the truth DSM at UTM (x, y); NaN outside.
double TruthAt(const Sim& s, double x, double y) {
  const double c = (x - s.plan.truth_x_min) / s.plan.truth_res - 0.5;
  const double r = (s.plan.truth_y_max - y) / s.plan.truth_res - 0.5;
  const double fc = std::floor(c), fr = std::floor(r);
  const int64_t i = static_cast<int64_t>(fc), j = static_cast<int64_t>(fr);
  if (i < 0 || j < 0 || i + 1 >= s.truth.width() || j + 1 >= s.truth.height()) return NAN;
  const double a = c - fc, b = r - fr;
  return (1 - a) * (1 - b) * s.truth(i, j) + a * (1 - b) * s.truth(i + 1, j) +
         (1 - a) * b * s.truth(i, j + 1) + a * b * s.truth(i + 1, j + 1);
}

// Truth disparity of every left epipolar pixel: image 1's ray cast onto the truth DSM (first
// crossing from above, 0.25 m steps then bisection), NaN where image 2's ray from that ground
// point is blocked by the surface (occluded) or no crossing exists.
core::Raster<float> TruthDisparity(const Sim& s, const Rectification& r, int64_t* occluded) {
  const core::RpcCamera &c1 = s.cams[0], &c2 = s.cams[1];
  const std::string utm = tiling::WktFromEpsg(s.plan.epsg).value();
  OGRSpatialReference wgs84;
  wgs84.importFromEPSG(4326);
  char* wkt = nullptr;
  wgs84.exportToWkt(&wkt);
  tiling::CrsTransform to_utm(wkt, utm);
  CPLFree(wkt);
  core::Raster<float> out(r.window, NAN);
  const double h_lo = s.plan.h_min - 1, h_hi = s.plan.h_max + 1;
  *occluded = 0;
  for (int64_t v = 0; v < r.window.height; ++v)
    for (int64_t u = 0; u < r.window.width; ++u) {
      const Eigen::Vector2d p1 = r.ToImage1(u + 0.5, v + 0.5);
      const core::LocalizeResult a = c1.Localize(p1.x(), p1.y(), h_lo);
      const core::LocalizeResult b = c1.Localize(p1.x(), p1.y(), h_hi);
      if (!a.converged || !b.converged) continue;
      double x[2] = {a.lon, b.lon}, y[2] = {a.lat, b.lat};
      to_utm.Transform(2, x, y);
      auto above = [&](double h) {  // ray height minus surface height at the ray's position
        const double t = (h - h_lo) / (h_hi - h_lo);
        return h - TruthAt(s, x[0] + t * (x[1] - x[0]), y[0] + t * (y[1] - y[0]));
      };
      double hi = h_hi, hit = NAN;
      for (double h = h_hi - 0.25; h >= h_lo; h -= 0.25) {
        const double f = above(h);
        if (std::isnan(f)) break;
        if (f <= 0) {
          double lo = h;
          for (int k = 0; k < 30; ++k) {
            const double m = 0.5 * (lo + hi);
            (above(m) > 0 ? hi : lo) = m;
          }
          hit = 0.5 * (lo + hi);
          break;
        }
        hi = h;
      }
      if (std::isnan(hit)) continue;
      const core::LocalizeResult g = c1.Localize(p1.x(), p1.y(), hit);
      if (!g.converged) continue;
      // Image 2's ray from the ground point up to h_hi must stay above the surface.
      const Eigen::Vector2d p2 = c2.Project(g.lon, g.lat, hit);
      const core::LocalizeResult g2 = c2.Localize(p2.x(), p2.y(), h_hi);
      if (!g2.converged) continue;
      double gx[2] = {g.lon, g2.lon}, gy[2] = {g.lat, g2.lat};
      to_utm.Transform(2, gx, gy);
      bool blocked = false;
      for (double h = hit + 0.25; h < h_hi && !blocked; h += 0.25) {
        const double t = (h - hit) / (h_hi - hit);
        const double z = TruthAt(s, gx[0] + t * (gx[1] - gx[0]), gy[0] + t * (gy[1] - gy[0]));
        blocked = z > h + 0.25;
      }
      if (blocked) {
        ++*occluded;
        continue;
      }
      out(u, v) = static_cast<float>(u + 0.5 - r.ToEpi2(p2).x());
    }
  return out;
}

TEST(Rectify, SgmOnTheRectifiedSimulatedPairMatchesTruthDisparity) {
  const Sim& s = TinyScene();
  const Rectification r = TinyRectification(s);
  auto read = [&](int view, const Affine23& m) { return RenderEpipolarSource(s, r, view, m); };
  EpipolarPair pair = ResampleTile(r, read(0, r.epi_to_img1), read(1, r.epi_to_img2)).value();
  sgm::StretchPair(&pair.left, &pair.right);
  for (core::Raster<float>* im : {&pair.left, &pair.right})
    for (float& x : im->values())
      if (!std::isfinite(x)) x = 0;
  sgm::SgmOptions o;
  o.dmin = r.dmin;
  o.dmax = r.dmax;
  core::Raster<float> disp(r.window);
  core::Result<sgm::MatchStats> m =
      sgm::MatchPair(o, pair.left, pair.right, 0, &disp, nullptr, "epi_left", "epi_right");
  ASSERT_TRUE(m.ok()) << m.message();
  int64_t occluded = 0;
  const core::Raster<float> truth = TruthDisparity(s, r, &occluded);
  std::vector<double> err;
  int64_t truth_px = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    if (!std::isfinite(truth.data()[i])) continue;
    ++truth_px;
    if (std::isfinite(disp.data()[i])) err.push_back(std::abs(disp.data()[i] - truth.data()[i]));
  }
  ASSERT_GT(err.size(), 10000u);
  std::vector<double> sorted = err;
  std::sort(sorted.begin(), sorted.end());
  const double median = sorted[sorted.size() / 2];
  const double over1 =
      static_cast<double>(std::count_if(err.begin(), err.end(), [](double e) { return e > 1; })) /
      err.size();
  const double over2 =
      static_cast<double>(std::count_if(err.begin(), err.end(), [](double e) { return e > 2; })) /
      err.size();
  const double valid = static_cast<double>(err.size()) / truth_px;
  std::printf(
      "SGM on the rectified tiny pair (d [%d, %d]): %lld unoccluded truth px (%lld occluded), "
      "%.1f%% matched; median |err| %.3f px, > 1 px %.2f%%, > 2 px %.2f%%\n",
      r.dmin, r.dmax, static_cast<long long>(truth_px), static_cast<long long>(occluded),
      100 * valid, median, 100 * over1, 100 * over2);
  // Measured 0.259 px, 13.3 %, 6.9 %, 86.3 % (img_01/img_02 meet at 60 degrees: strong
  // perspective differences at building walls; errors concentrate at discontinuities).
  EXPECT_LT(median, 0.35);
  EXPECT_LT(over1, 0.16);
  EXPECT_LT(over2, 0.09);
  EXPECT_GT(valid, 0.80);
}

// Bad input: a tile no view sees, a pair that does not overlap on the tile or the scene.
// PixelsInside, the memory plan's count of the epipolar pixels that can have a value: analytic
// on an axis-aligned map, and no fewer than the pixels ResampleEpipolar really gives a value on a
// rotated and sheared one (a map, not a rectification: any affine map must do).
TEST(Rectify, PixelsInsideCountsEveryResampledPixel) {
  Affine23 id;
  id << 1, 0, 0, 0, 1, 0;
  // Centres x + 0.5 in [-1, 21] and y + 0.5 in [-1, 31]: columns -1..20, rows -1..30.
  EXPECT_EQ(PixelsInside(id, core::Window{-10, -10, 50, 50}, core::Window{0, 0, 20, 30}), 22 * 32);
  EXPECT_EQ(PixelsInside(id, core::Window{100, 0, 10, 10}, core::Window{0, 0, 20, 30}), 0);
  Affine23 swap;  // image column = epipolar row, image row = epipolar column
  swap << 0, 1, 0, 1, 0, 0;
  EXPECT_EQ(PixelsInside(swap, core::Window{-10, -10, 50, 50}, core::Window{0, 0, 20, 30}),
            32 * 22);
  Affine23 m;
  m << 0.8, 0.35, 14.2, -0.3, 0.9, 40.7;
  const core::Window extent{0, 0, 180, 150}, epi{-40, -60, 300, 260};
  core::Raster<float> img(extent, 1.0f);
  core::Raster<float> out(epi);
  ResampleEpipolar(m, img, out);
  int64_t with_value = 0;
  for (float v : out.values()) with_value += std::isfinite(v) ? 1 : 0;
  const int64_t counted = PixelsInside(m, epi, extent);
  std::printf("PixelsInside: %lld counted, %lld resampled, of %lld\n",
              static_cast<long long>(counted), static_cast<long long>(with_value),
              static_cast<long long>(epi.area()));
  EXPECT_GE(counted, with_value);
  // Within the one-pixel margin plus the bicubic taps: a band about 2.5 px wide along the edge.
  EXPECT_LE(counted, with_value + 2000);
  EXPECT_GT(with_value, 20000);
}

TEST(Rectify, BadInputGivesClearErrors) {
  const Sim& s = TinyScene();
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  const PairPlan plan = PlanPair(v1, v2, s.scene).value();
  GroundTile far = s.scene;
  far.xmin += 5000;
  far.xmax += 5000;
  core::Result<Rectification> r = RectifyTile(plan, v1, v2, far);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.message().find("is not seen by view img_01"), std::string::npos) << r.message();
  core::Result<PairPlan> p = PlanPair(v1, v2, far);
  ASSERT_FALSE(p.ok());
  EXPECT_NE(p.message().find("pair img_01 / img_02: the views do not overlap on the scene"),
            std::string::npos)
      << p.message();
  // View 2's image cropped to a corner that does not see the tile's centre half.
  View crop2 = v2;
  crop2.extent = {0, 0, 20, 20};
  GroundTile half = s.scene;
  half.xmin = 0.5 * (s.scene.xmin + s.scene.xmax);
  half.ymax = 0.5 * (s.scene.ymin + s.scene.ymax);
  r = RectifyTile(plan, v1, crop2, half);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.message().find("is not seen by view img_02 (20x20 px)"), std::string::npos)
      << r.message();
  GroundTile tall = s.scene;
  tall.h_max += 500;
  r = RectifyTile(plan, v1, v2, tall);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.message().find("leave the pair plan's"), std::string::npos) << r.message();
  GroundTile empty = s.scene;
  empty.xmax = empty.xmin;
  p = PlanPair(v1, v2, empty);
  ASSERT_FALSE(p.ok());
  EXPECT_NE(p.message().find("ground tile: empty window"), std::string::npos) << p.message();
  // The same view twice has no baseline.
  p = PlanPair(v1, v1, s.scene);
  ASSERT_FALSE(p.ok());
  EXPECT_NE(p.message().find("no baseline"), std::string::npos) << p.message();
}

// The resampling of the left image as a tiled stage: bit-identical whatever the tiling; with the
// halo dropped the suite must notice.
TEST(Rectify, ResamplingStagePassesTheSeamSuite) {
  const Sim& s = TinyScene();
  const View v1 = SimView(s, 0), v2 = SimView(s, 1);
  const PairPlan plan = PlanPair(v1, v2, s.scene).value();
  const Rectification r = RectifyTile(plan, v1, v2, s.scene).value();
  testing::TempDir dir;
  const std::string path = dir / "img_01.tif";
  {
    const core::Raster<uint16_t> dn = simulation::RenderViewWindow(s.plan, 0, v1.extent);
    core::Raster<float> f(v1.extent);
    for (size_t i = 0; i < f.size(); ++i) f.data()[i] = dn.data()[i];
    core::WriteGeoTiff(path, f, {}).ThrowIfError();
  }
  tiling::OutputGrid grid;
  grid.width = r.window.width;
  grid.height = r.window.height;
  grid.wkt = tiling::WktFromEpsg(s.plan.epsg).value();
  grid.epsg = s.plan.epsg;
  const EpipolarResampleStage stage(r.epi_to_img1, v1.extent, 0);
  tiling::Pipeline pipe;
  pipe.branches = {&stage};
  const testing::SeamRunner run = [&](const tiling::EngineOptions& o, const auto& sink) {
    tiling::Engine engine(o);
    engine.AddSource(std::move(tiling::RasterSource::Open(path, 1, o.block_size)).value());
    return engine.Run(pipe, grid, sink);
  };
  tiling::EngineOptions base;
  base.memory_budget = size_t{256} << 20;
  base.progress = false;
  const auto ok = testing::RunSeamSuite(run, grid.full_window(), base);
  testing::ExpectSeamless(ok);
  base.drop_halo = true;
  const auto bad = testing::RunSeamSuite(run, grid.full_window(), base);
  EXPECT_GT(testing::CountDiffering(bad), 0) << "the negative control (no halo) did not fail";
  std::printf(
      "seam suite on a %lldx%lld epipolar grid: %zu variants identical; without halo %d "
      "of %zu differ\n",
      static_cast<long long>(grid.width), static_cast<long long>(grid.height), ok.size(),
      testing::CountDiffering(bad), bad.size());
}

}  // namespace
}  // namespace sat2dsm::stages::epipolar

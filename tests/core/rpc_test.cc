// RPC camera maths: round trips, vectorised == scalar, convergence reporting, local geometry.
// (GDAL oracle vectors for every bundled RPC: rpc_io_test.cc.)
#include "core/rpc.h"

#include <gtest/gtest.h>

#include <fstream>
#include <random>
#include <sstream>

#include "core/rpc_io.h"
#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

TEST(Rpc, RoundTripAndVectorisedProjectionAgree) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/triplet/img_02.tif");
  SAT2DSM_REQUIRE_FILE(img);
  RpcCamera cam = LoadRpcCamera(img).value();
  cam.set_correction(ImageCorrection::Shift(2.5, -1.25));
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  const auto& c = cam.coefficients();
  const int n = 1000;
  std::vector<double> col(n), row(n), h(n), lon(n), lat(n), pc(n), pr(n);
  std::vector<uint8_t> ok(n);
  for (int i = 0; i < n; ++i) {
    col[i] = c.samp_off + c.samp_scale * (2 * u(rng) - 1);
    row[i] = c.line_off + c.line_scale * (2 * u(rng) - 1);
    h[i] = c.height_off + c.height_scale * (2 * u(rng) - 1) * 0.5;
  }
  ASSERT_EQ(cam.Localize(col.data(), row.data(), h.data(), n, lon.data(), lat.data(), ok.data()),
            0u);
  cam.Project(lon.data(), lat.data(), h.data(), n, pc.data(), pr.data());
  for (int i = 0; i < n; ++i) {
    EXPECT_NEAR(pc[i], col[i], 1e-6);
    EXPECT_NEAR(pr[i], row[i], 1e-6);
    const Eigen::Vector2d s = cam.Project(lon[i], lat[i], h[i]);
    // Same maths, different instruction order (SIMD, FMA): equal to far below a pixel.
    EXPECT_NEAR(s.x(), pc[i], 1e-9);
    EXPECT_NEAR(s.y(), pr[i], 1e-9);
  }
}

TEST(Rpc, LocalizationFarOutsideOrInvalidIsReportedNotConverged) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/triplet/img_02.tif");
  SAT2DSM_REQUIRE_FILE(img);
  const RpcCamera cam = LoadRpcCamera(img).value();
  const RpcCoefficients& c = cam.coefficients();
  // 1000 image half-extents away Newton lands at |L| ~ 25 (a root of the extrapolated cubic),
  // 1e5 away it diverges; a NaN height cannot be localised. None may come back as a position.
  const double cols[] = {c.samp_off + 1000 * c.samp_scale, c.samp_off + 1e5 * c.samp_scale,
                         c.samp_off};
  const double rows[] = {c.line_off - 1000 * c.line_scale, c.line_off - 1e5 * c.line_scale,
                         c.line_off};
  const double hs[] = {c.height_off, c.height_off, kNaN};
  for (int i = 0; i < 3; ++i) {
    const LocalizeResult g = cam.Localize(cols[i], rows[i], hs[i]);
    EXPECT_FALSE(g.converged) << i;
    EXPECT_TRUE(std::isnan(g.lon) && std::isnan(g.lat)) << i;
  }
  EXPECT_TRUE(cam.Localize(cols[0], rows[0], hs[0]).outside_domain);
  // The vectorised form counts them and flags each one.
  double lon[3], lat[3];
  uint8_t ok[3];
  EXPECT_EQ(cam.Localize(cols, rows, hs, 3, lon, lat, ok), 3u);
  EXPECT_EQ(ok[0] + ok[1] + ok[2], 0);
  // Just outside the image (2 half-extents) is an ordinary, converged extrapolation.
  const LocalizeResult near = cam.Localize(c.samp_off + 2 * c.samp_scale, c.line_off, c.height_off);
  EXPECT_TRUE(near.converged);
  EXPECT_LT(near.residual_px, 1e-9);
}

// The block-vectorised Localize runs the same iteration as the scalar one: same flags, same
// positions to rounding, on in-image points, far-outside points and invalid input.
TEST(Rpc, VectorisedLocalizeEqualsScalar) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_02.tif");
  SAT2DSM_REQUIRE_FILE(img);
  RpcCamera cam = LoadRpcCamera(img).value();
  Eigen::Matrix<double, 2, 3> affine;
  affine << 1.001, 0.002, -3.5, -0.001, 0.999, 2.0;
  cam.set_correction(ImageCorrection::Affine(affine));
  const RpcCoefficients& c = cam.coefficients();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(0, 1);
  const size_t n = 1000;  // several blocks, the last one partial
  std::vector<double> col(n), row(n), h(n), lon(n), lat(n);
  std::vector<uint8_t> ok(n);
  for (size_t i = 0; i < n; ++i) {
    col[i] = 1024 * u(rng), row[i] = 1024 * u(rng);
    h[i] = c.height_off + c.height_scale * (2 * u(rng) - 1);
  }
  col[17] = c.samp_off + 1000 * c.samp_scale;  // outside the domain
  h[300] = kNaN;
  const size_t failures =
      cam.Localize(col.data(), row.data(), h.data(), n, lon.data(), lat.data(), ok.data());
  EXPECT_EQ(failures, 2u);
  for (size_t i = 0; i < n; ++i) {
    const LocalizeResult g = cam.Localize(col[i], row[i], h[i]);
    ASSERT_EQ(g.converged, ok[i] == 1) << i;
    if (!g.converged) {
      EXPECT_TRUE(std::isnan(lon[i]) && std::isnan(lat[i]));
      continue;
    }
    EXPECT_NEAR(lon[i], g.lon, 1e-12) << i;
    EXPECT_NEAR(lat[i], g.lat, 1e-12) << i;
  }
}

TEST(Rpc, LocalAffineAndViewingDirection) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(img);
  const RpcCamera cam = LoadRpcCamera(img).value();
  const RpcCoefficients& c = cam.coefficients();
  const LocalizeResult g0 = cam.Localize(c.samp_off, c.line_off, c.height_off);
  ASSERT_TRUE(g0.converged);
  const double h0 = c.height_off;
  const AffineCamera a = cam.LocalAffine(g0.lon, g0.lat, h0);
  const Eigen::Vector2d mpd = MetresPerDegree(g0.lat, h0);
  // Within 20 m horizontally and 50 m vertically the affine camera is good to a few millipixels.
  double worst = 0;
  for (double de : {-20.0, 0.0, 20.0})
    for (double dn : {-20.0, 0.0, 20.0})
      for (double dh : {-50.0, 0.0, 50.0}) {
        const double lon = g0.lon + de / mpd.x(), lat = g0.lat + dn / mpd.y(), h = h0 + dh;
        worst = std::max(worst, (a.Project(lon, lat, h) - cam.Project(lon, lat, h)).norm());
      }
  EXPECT_LT(worst, 5e-3);
  // The viewing direction is the line of sight: the same pixel localised at two heights gives
  // two ground points joined by it (independent finite construction, 200 m apart).
  const Eigen::Vector2d px = cam.Project(g0.lon, g0.lat, h0);
  const LocalizeResult g1 = cam.Localize(px.x(), px.y(), h0 + 200);
  ASSERT_TRUE(g1.converged);
  const Eigen::Vector3d ray((g1.lon - g0.lon) * mpd.x(), (g1.lat - g0.lat) * mpd.y(), 200);
  const Eigen::Vector3d v = cam.ViewingDirection(g0.lon, g0.lat, h0);
  EXPECT_NEAR(v.norm(), 1.0, 1e-12);
  EXPECT_LT(std::acos(std::min(1.0, v.dot(ray.normalized()))) * 180 / M_PI, 0.01);
}

// The OSSIM .geom of the Ventoux Pleiades image states the incidence angle at the scene centre
// (support_data.incident_angle, middle value): our satellite elevation agrees.
TEST(Rpc, SatelliteElevationMatchesVendorIncidenceAngle) {
  const std::string geom =
      sat2dsm::testing::DataPath("rpc-formats/shareloc/phr_ventoux/left_image.geom");
  SAT2DSM_REQUIRE_FILE(geom);
  const RpcCamera cam = LoadRpcCamera(geom).value();
  // support_data.reference_image_point: 19591 20900.5 (pixel centre coordinates), height 0.
  const LocalizeResult g = cam.Localize(19591 + 0.5, 20900.5 + 0.5, 0);
  ASSERT_TRUE(g.converged);
  const Eigen::Vector2d ae = AzimuthElevationDeg(cam.ViewingDirection(g.lon, g.lat, 0));
  EXPECT_NEAR(90.0 - ae.y(), 8.57945974242188, 0.05);
}

TEST(Rpc, IntersectionAngleOfThePair) {
  const std::string a = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_01.tif");
  const std::string b = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_02.tif");
  SAT2DSM_REQUIRE_FILE(a);
  const RpcCamera ca = LoadRpcCamera(a).value(), cb = LoadRpcCamera(b).value();
  const RpcCoefficients& c = ca.coefficients();
  const LocalizeResult g = ca.Localize(c.samp_off, c.line_off, c.height_off);
  ASSERT_TRUE(g.converged);
  const double angle = IntersectionAngleDeg(ca, cb, g.lon, g.lat, c.height_off);
  // Same as the angle between the two finite rays built from localisations at two heights.
  auto ray = [&](const RpcCamera& cam) {
    const Eigen::Vector2d px = cam.Project(g.lon, g.lat, c.height_off);
    const LocalizeResult up = cam.Localize(px.x(), px.y(), c.height_off + 100);
    const Eigen::Vector2d mpd = MetresPerDegree(g.lat, c.height_off);
    return Eigen::Vector3d((up.lon - g.lon) * mpd.x(), (up.lat - g.lat) * mpd.y(), 100)
        .normalized();
  };
  const double finite = std::acos(ray(ca).dot(ray(cb))) * 180 / M_PI;
  EXPECT_NEAR(angle, finite, 0.01);
  EXPECT_GT(angle, 1.0);
  EXPECT_LT(angle, 60.0);
}

// An affine bias correction folded into the coefficients must hold over the image itself, also
// for crop-adjusted RPCs whose offset +- scale box lies mostly outside the crop.
TEST(Rpc, AffineCorrectionFoldedOverTheCropMatchesTheCorrectedCamera) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(img);
  RpcCamera cam = LoadRpcCamera(img).value();
  Eigen::Matrix<double, 2, 3> m;
  m << 1.0002, 0.0003, 1.7, -0.0004, 0.9997, -2.2;
  cam.set_correction(ImageCorrection::Affine(m));
  const Window crop{0, 0, 1024, 1024};
  double refit_px = -1;
  const RpcCamera folded(cam.CorrectedCoefficients(&refit_px, crop), "folded");
  EXPECT_LT(refit_px, 1e-4);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  double worst = 0;
  for (int i = 0; i < 300; ++i) {
    const double h = cam.min_height() + u(rng) * (cam.max_height() - cam.min_height());
    const LocalizeResult g = cam.Localize(u(rng) * 1024, u(rng) * 1024, h);
    ASSERT_TRUE(g.converged);
    worst =
        std::max(worst, (folded.Project(g.lon, g.lat, h) - cam.Project(g.lon, g.lat, h)).norm());
  }
  EXPECT_LT(worst, 1e-3) << "worst disagreement inside the crop, px";
}

}  // namespace
}  // namespace sat2dsm::core

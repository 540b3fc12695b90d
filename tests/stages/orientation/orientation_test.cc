// Tie points and RPC bias adjustment on the real Pleiades pair and triplet (issue 7): epipolar
// consistency with the peer's RPC-predicted matches, vertical parallax after correction, recovery
// of a planted bias, weak/isolated views and disconnected graphs.
#include "stages/orientation/orientation.h"

#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <Eigen/LU>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/features2d.hpp>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/orientation/bundle_adjustment.h"
#include "stages/orientation/epipolar.h"
#include "stages/orientation/tie_points.h"
#include "tests/test_support.h"

namespace sat2dsm::orientation {
namespace {

using sat2dsm::testing::DataPath;

const char* kPair1 = "pleiades-s2p/pair/img_01.tif";
const char* kPair2 = "pleiades-s2p/pair/img_02.tif";
const char* kTri1 = "pleiades-s2p/triplet/img_01.tif";
const char* kTri2 = "pleiades-s2p/triplet/img_02.tif";
const char* kTri3 = "pleiades-s2p/triplet/img_03.tif";

// Images, cameras and the tie points of every pair i < j, matched once per test binary.
struct Scene {
  std::vector<core::Dataset> images;
  std::vector<core::RpcCamera> cameras;
  std::vector<std::string> names;
  std::vector<PairTiePoints> pairs;

  std::vector<ViewInput> Views() const {
    std::vector<ViewInput> v;
    for (size_t i = 0; i < images.size(); ++i)
      v.push_back({&cameras[i], images[i].width(), images[i].height(), names[i]});
    return v;
  }
  const PairTiePoints& Pair(int i, int j) const {
    for (const PairTiePoints& p : pairs)
      if (p.image1 == i && p.image2 == j) return p;
    throw core::Error("no such pair");
  }
};

// Test settings: a 3 x 3 grid keeps the pair under ~10 s of CPU; everything else is default.
TiePointOptions TestTieOptions() {
  TiePointOptions o;
  o.max_grid = 3;
  return o;
}

std::unique_ptr<Scene> LoadScene(const std::vector<std::string>& rel, const TiePointOptions& o,
                                 bool match = true) {
  core::InitGdal();
  auto s = std::make_unique<Scene>();
  for (const std::string& r : rel) {
    s->images.push_back(core::Dataset::Open(DataPath(r)).value());
    s->cameras.push_back(core::LoadRpcCamera(DataPath(r)).value());
    s->names.push_back(r.substr(r.find('/') + 1));
  }
  if (!match) return s;
  for (size_t i = 0; i < rel.size(); ++i)
    for (size_t j = i + 1; j < rel.size(); ++j) {
      PairTiePoints p = MatchPair(s->images[i], s->cameras[i], s->images[j], s->cameras[j], o);
      p.image1 = static_cast<int>(i);
      p.image2 = static_cast<int>(j);
      std::printf("[measured] %s - %s: %zu tie points, %d/%d windows, %d hypotheses, %.2f s\n",
                  s->names[i].c_str(), s->names[j].c_str(), p.matches.size(), p.windows_matched,
                  p.windows, p.hypotheses_tried, p.seconds);
      s->pairs.push_back(std::move(p));
    }
  return s;
}

class RealData : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    for (const char* f : {kPair1, kPair2, kTri1, kTri2, kTri3})
      if (!std::filesystem::exists(DataPath(f))) return;
    pair_ = LoadScene({kPair1, kPair2}, TestTieOptions()).release();
    TiePointOptions small = TestTieOptions();
    small.max_grid = 2;  // the triplet's three pairs: 2 x 2 windows each keep the suite fast
    triplet_ = LoadScene({kTri1, kTri2, kTri3}, small).release();
  }
  static void TearDownTestSuite() {
    delete pair_;
    delete triplet_;
    pair_ = triplet_ = nullptr;
  }
  void SetUp() override {
    if (!pair_) GTEST_SKIP() << "test data not found under " << DataPath("pleiades-s2p");
  }
  static Scene* pair_;
  static Scene* triplet_;
};
Scene* RealData::pair_ = nullptr;
Scene* RealData::triplet_ = nullptr;

// The camera whose RPC itself carries an extra image shift (as a vendor's would).
core::RpcCamera PlantShift(const core::RpcCamera& cam, double dcol, double drow) {
  core::RpcCamera c = cam;
  c.set_correction(core::ImageCorrection::Shift(dcol, drow));
  return core::RpcCamera(c.CorrectedCoefficients(), "planted");
}

TEST(Epipolar, PeerMatchesAreConsistentWithUncorrectedRpcs) {
  const std::string m = DataPath("pleiades-s2p/pair/s2p_matches_from_rpc.txt");
  SAT2DSM_REQUIRE_FILE(m);
  const core::RpcCamera c1 = core::LoadRpcCamera(DataPath(kPair1)).value();
  const core::RpcCamera c2 = core::LoadRpcCamera(DataPath(kPair2)).value();
  std::ifstream f(m);
  double x1, y1, x2, y2, worst = 0;
  int n = 0;
  while (f >> x1 >> y1 >> x2 >> y2) {
    // The peer's convention is centre-based: GDAL's minus 0.5.
    const EpipolarFit e = FitEpipolar(c1, c2, {x1 + 0.5, y1 + 0.5}, {x2 + 0.5, y2 + 0.5},
                                      c1.coefficients().height_off, 1e-9);
    ASSERT_TRUE(e.converged) << "match " << n;
    EXPECT_GE(e.height, c1.min_height() - 1e-3);
    EXPECT_LE(e.height, c1.max_height() + 1e-3);  // the peer samples up to the RPC bound
    worst = std::max(worst, e.residual.norm());
    ++n;
  }
  EXPECT_EQ(n, 125);
  std::printf("[measured] worst epipolar residual of the peer's matches: %.3g px\n", worst);
  EXPECT_LT(worst, 1e-4);
}

TEST(Epipolar, FitFindsHeightAndCrossDistance) {
  SAT2DSM_REQUIRE_FILE(DataPath(kPair1));
  const core::RpcCamera c1 = core::LoadRpcCamera(DataPath(kPair1)).value();
  const core::RpcCamera c2 = core::LoadRpcCamera(DataPath(kPair2)).value();
  const core::LocalizeResult g = c1.Localize(400.5, 600.5, 1750.0);
  ASSERT_TRUE(g.converged);
  const Eigen::Vector2d p2 = c2.Project(g.lon, g.lat, 1750.0);
  // Start 1000 m away from the truth.
  const EpipolarFit e = FitEpipolar(c1, c2, {400.5, 600.5}, p2, 750.0, 1e-9);
  ASSERT_TRUE(e.converged);
  EXPECT_NEAR(e.height, 1750.0, 1e-4);
  EXPECT_LT(std::abs(e.cross_px), 1e-6);
  // Moving p2 by 0.8 px across the curve reads as +0.8 px of cross distance.
  const Eigen::Vector2d normal(-e.tangent.y(), e.tangent.x());
  const EpipolarFit f = FitEpipolar(c1, c2, {400.5, 600.5}, p2 + 0.8 * normal, 1750.0, 1e-9);
  EXPECT_NEAR(f.cross_px, 0.8, 1e-3);
}

TEST_F(RealData, PairTiePointsCoverTheOverlap) {
  const PairTiePoints& p = pair_->Pair(0, 1);
  EXPECT_EQ(p.windows, 9);
  EXPECT_GE(p.windows_matched, 8);
  EXPECT_GE(p.matches.size(), 500u);
  // Spread: tie points in each third of image 1 in both directions.
  int cells[3][3] = {};
  for (const TieMatch& t : p.matches) {
    const int cx = std::clamp(static_cast<int>(t.p1.x() * 3 / 1024), 0, 2);
    const int cy = std::clamp(static_cast<int>(t.p1.y() * 3 / 1024), 0, 2);
    ++cells[cy][cx];
  }
  int filled = 0;
  for (auto& row : cells)
    for (int c : row) filled += c >= 20 ? 1 : 0;
  EXPECT_GE(filled, 8);
  // Every kept match is on the epipolar curve of the uncorrected RPCs up to the (shared) bias.
  for (const TieMatch& t : p.matches) EXPECT_LT(std::abs(t.cross_px - p.median_cross_px), 1.5);
}

TEST_F(RealData, PairVerticalParallaxBelowThreeTenthsAfterCorrection) {
  const BundleResult r = AdjustBundle(pair_->Views(), pair_->pairs, BundleOptions{});
  const PairResult& p = r.pairs[0];
  std::printf(
      "[measured] pair parallax median %.3f -> %.3f px, rms %.3f -> %.3f px, "
      "residual rms %.3f -> %.3f px, %d inliers of %d\n",
      p.parallax_before.median_px, p.parallax_after.median_px, p.parallax_before.rms_px,
      p.parallax_after.rms_px, r.before.rms_px, r.after.rms_px, p.inliers, p.tie_points);
  EXPECT_GT(p.parallax_before.median_px, 0.5);  // the uncorrected RPCs disagree
  EXPECT_LT(p.parallax_after.rms_px, 0.3);
  EXPECT_LT(p.parallax_after.median_px, 0.3);
  EXPECT_LT(r.after.rms_px, r.before.rms_px);
  EXPECT_GE(p.inliers, 0.9 * p.tie_points);
  EXPECT_TRUE(r.views[0].correction.IsIdentity());  // the reference is held fixed
}

TEST_F(RealData, TripletVerticalParallaxBelowThreeTenthsAfterCorrection) {
  for (BiasModel model : {BiasModel::kShift, BiasModel::kAffine}) {
    BundleOptions o;
    o.model = model;
    o.reference = 1;  // img_02, as in the peer's configuration
    const BundleResult r = AdjustBundle(triplet_->Views(), triplet_->pairs, o);
    ASSERT_EQ(r.pairs.size(), 3u);
    for (const PairResult& p : r.pairs) {
      std::printf(
          "[measured] %s triplet %d-%d parallax median %.3f -> %.3f px, rms %.3f -> %.3f "
          "px, %d inliers\n",
          Name(model).c_str(), p.image1, p.image2, p.parallax_before.median_px,
          p.parallax_after.median_px, p.parallax_before.rms_px, p.parallax_after.rms_px, p.inliers);
      EXPECT_GE(p.inliers, 300);
      EXPECT_LT(p.parallax_after.rms_px, 0.3);
      EXPECT_LT(p.parallax_after.median_px, 0.3);
    }
    EXPECT_TRUE(r.views[1].correction.IsIdentity());
    for (const ViewResult& v : r.views) EXPECT_FALSE(v.excluded);
  }
}

// Plants a known shift into one RPC and checks that the adjustment moves the corrections by minus
// the shift in every direction the tie points observe: for each pair (i, j), the cross-epipolar
// component of view j's shift relative to view i's (mapped into image j through the ground). The
// along-epipolar components are not observable from tie points alone (they trade against a height
// change of the tie points; in an along-track triplet for every view) and are only reported.
void ExpectPlantedShiftRecovered(const Scene& s, int reference, int planted, Gauge gauge) {
  const Eigen::Vector2d shift(2.3, -1.7);
  BundleOptions o;
  o.reference = reference;
  o.gauge = gauge;
  const BundleResult base = AdjustBundle(s.Views(), s.pairs, o);
  std::vector<core::RpcCamera> cams = s.cameras;
  cams[planted] = PlantShift(s.cameras[planted], shift.x(), shift.y());
  std::vector<ViewInput> views = s.Views();
  for (size_t i = 0; i < views.size(); ++i) views[i].camera = &cams[i];
  const BundleResult moved = AdjustBundle(views, s.pairs, o);

  double worst = 0, along = 0;
  for (const PairTiePoints& p : s.pairs) {
    const int i = p.image1, j = p.image2;
    const TieMatch& m = p.matches[p.matches.size() / 2];
    const EpipolarFit e = FitEpipolar(s.cameras[i], s.cameras[j], m.p1, m.p2, m.height);
    ASSERT_TRUE(e.converged);
    const Eigen::Vector2d normal(-e.tangent.y(), e.tangent.x());
    // A shift of image i equals a horizontal ground move dX with J_i dX = shift, which image j
    // sees as J_j dX.
    const Eigen::Matrix<double, 2, 3> ji = s.cameras[i].Jacobian(e.lon, e.lat, e.height);
    const Eigen::Matrix<double, 2, 3> jj = s.cameras[j].Jacobian(e.lon, e.lat, e.height);
    const Eigen::Matrix2d to_j = jj.leftCols<2>() * ji.leftCols<2>().inverse();
    auto relative = [&](const Eigen::Vector2d& di, const Eigen::Vector2d& dj) {
      return Eigen::Vector2d(dj - to_j * di);
    };
    const Eigen::Vector2d di = moved.views[i].correction.b - base.views[i].correction.b;
    const Eigen::Vector2d dj = moved.views[j].correction.b - base.views[j].correction.b;
    const Eigen::Vector2d ti = i == planted ? Eigen::Vector2d(-shift) : Eigen::Vector2d(0, 0);
    const Eigen::Vector2d tj = j == planted ? Eigen::Vector2d(-shift) : Eigen::Vector2d(0, 0);
    const Eigen::Vector2d err = relative(di, dj) - relative(ti, tj);
    worst = std::max(worst, std::abs(err.dot(normal)));
    along = std::max(along, std::abs(err.dot(e.tangent)));
  }
  std::printf(
      "[measured] planted (+2.3, -1.7) px on view %d of %zu (%s gauge): cross-epipolar "
      "error of the relative bias %.4f px (along-epipolar, unobservable: %.3f px)\n",
      planted, s.cameras.size(), Name(gauge).c_str(), worst, along);
  EXPECT_LT(worst, 0.1);
}

TEST_F(RealData, PlantedShiftRecoveredOnPair) {
  ExpectPlantedShiftRecovered(*pair_, 0, 1, Gauge::kReference);
}

TEST_F(RealData, PlantedShiftRecoveredOnTriplet) {
  ExpectPlantedShiftRecovered(*triplet_, 1, 2, Gauge::kReference);
  ExpectPlantedShiftRecovered(*triplet_, 1, 0, Gauge::kZeroMean);
}

TEST_F(RealData, ZeroMeanGaugeSumsToZeroAndKeepsParallax) {
  BundleOptions o;
  o.gauge = Gauge::kZeroMean;
  const BundleResult r = AdjustBundle(triplet_->Views(), triplet_->pairs, o);
  Eigen::Vector2d sum(0, 0);
  for (const ViewResult& v : r.views) sum += v.correction.b;
  EXPECT_LT(sum.norm(), 1e-3);
  for (const PairResult& p : r.pairs) EXPECT_LT(p.parallax_after.rms_px, 0.3);
}

TEST_F(RealData, ViewOverlappingNothingIsExcludedOrStops) {
  // The Provence image next to the Reunion pair overlaps neither.
  auto s = LoadScene({kPair1, kPair2, kTri1}, TestTieOptions(), false);
  s->pairs.push_back(pair_->Pair(0, 1));
  for (int i : {0, 1}) {
    PairTiePoints p =
        MatchPair(s->images[i], s->cameras[i], s->images[2], s->cameras[2], TestTieOptions());
    EXPECT_TRUE(p.overlap.empty());
    EXPECT_TRUE(p.matches.empty());
    p.image1 = i;
    p.image2 = 2;
    s->pairs.push_back(p);
  }
  const BundleResult r = AdjustBundle(s->Views(), s->pairs, BundleOptions{});
  EXPECT_TRUE(r.views[2].excluded);
  EXPECT_EQ(r.views[2].reason, "overlaps no other image");
  EXPECT_TRUE(r.views[2].correction.IsIdentity());
  EXPECT_FALSE(r.views[1].excluded);
  EXPECT_LT(r.pairs[0].parallax_after.rms_px, 0.3);

  BundleOptions stop;
  stop.on_weak_view = WeakViewPolicy::kStop;
  try {
    AdjustBundle(s->Views(), s->pairs, stop);
    ADD_FAILURE() << "expected an error";
  } catch (const core::Error& e) {
    EXPECT_STREQ(e.what(),
                 "bundle adjustment: weakly tied images (on_weak_view = stop):\n"
                 "  triplet/img_01.tif: overlaps no other image\n"
                 "  use more overlapping images, or --on-weak-view exclude");
  }
}

TEST_F(RealData, ViewWithTooFewTiePointsIsExcludedOrStops) {
  // img_03 keeps 8 tie points with each of the others: 16 < 20.
  std::vector<PairTiePoints> pairs = triplet_->pairs;
  for (PairTiePoints& p : pairs)
    if (p.image2 == 2) p.matches.resize(8);
  BundleOptions o;
  o.min_tie_points = 20;
  o.reference = 1;
  const BundleResult r = AdjustBundle(triplet_->Views(), pairs, o);
  EXPECT_TRUE(r.views[2].excluded);
  EXPECT_EQ(r.views[2].reason, "only 16 tie points with the other images (minimum 20)");
  EXPECT_FALSE(r.views[0].excluded);
  EXPECT_LT(r.pairs[0].parallax_after.rms_px, 0.3);
  o.on_weak_view = WeakViewPolicy::kStop;
  try {
    AdjustBundle(triplet_->Views(), pairs, o);
    ADD_FAILURE() << "expected an error";
  } catch (const core::Error& e) {
    EXPECT_STREQ(e.what(),
                 "bundle adjustment: weakly tied images (on_weak_view = stop):\n"
                 "  triplet/img_03.tif: only 16 tie points with the other images (minimum 20)\n"
                 "  use more overlapping images, or --on-weak-view exclude");
  }
}

TEST_F(RealData, DisconnectedImageGraphIsAnError) {
  auto s = LoadScene({kPair1, kPair2, kTri1, kTri2}, TestTieOptions(), false);
  PairTiePoints a = pair_->Pair(0, 1), b = triplet_->Pair(0, 1);
  b.image1 = 2;
  b.image2 = 3;
  s->pairs = {a, b};
  try {
    AdjustBundle(s->Views(), s->pairs, BundleOptions{});
    ADD_FAILURE() << "expected an error";
  } catch (const core::Error& e) {
    EXPECT_STREQ(e.what(),
                 "bundle adjustment: the image graph is disconnected (no tie points between these "
                 "groups):\n  {pair/img_01.tif, pair/img_02.tif}\n"
                 "  {triplet/img_01.tif, triplet/img_02.tif}\n"
                 "  add images that overlap both groups, or orient each group separately");
  }
}

// The matrix-product nearest neighbours against OpenCV's brute force (the matcher they replace):
// descriptors like SIFT's (128 values in 0..255), a third of the queries noisy copies of a train
// row. The same two rows at the same distances for every query.
TEST(TwoNearestL2, SameNeighboursAsOpenCvBruteForce) {
  cv::RNG rng(7);
  cv::Mat a(600, 128, CV_32F), b(900, 128, CV_32F);
  rng.fill(a, cv::RNG::UNIFORM, 0, 255);
  rng.fill(b, cv::RNG::UNIFORM, 0, 255);
  for (int i = 0; i < a.rows; i += 3) {
    cv::Mat noise(1, 128, CV_32F);
    rng.fill(noise, cv::RNG::NORMAL, 0, 6);
    a.row(i) = b.row((7 * i) % b.rows) + noise;
  }
  std::vector<std::vector<cv::DMatch>> ref;
  cv::BFMatcher(cv::NORM_L2).knnMatch(a, b, ref, 2);
  const std::vector<std::vector<cv::DMatch>> ours = TwoNearestL2(a, b);
  ASSERT_EQ(ours.size(), ref.size());
  for (size_t i = 0; i < ref.size(); ++i) {
    ASSERT_EQ(ours[i].size(), 2u);
    for (int k = 0; k < 2; ++k) {
      EXPECT_EQ(ours[i][k].queryIdx, static_cast<int>(i));
      EXPECT_EQ(ours[i][k].trainIdx, ref[i][k].trainIdx) << "query " << i << ", neighbour " << k;
      EXPECT_EQ(ours[i][k].distance, ref[i][k].distance) << "query " << i << ", neighbour " << k;
    }
  }
  // Fewer than two train rows: no pair of neighbours to test a ratio on.
  for (const auto& m : TwoNearestL2(a, b.rowRange(0, 1))) EXPECT_TRUE(m.empty());
}

TEST_F(RealData, OrbIsAFastAlternative) {
  TiePointOptions o = TestTieOptions();
  o.feature = FeatureType::kOrb;
  const PairTiePoints p =
      MatchPair(pair_->images[0], pair_->cameras[0], pair_->images[1], pair_->cameras[1], o);
  std::vector<PairTiePoints> pairs{p};
  pairs[0].image2 = 1;
  const BundleResult r = AdjustBundle(pair_->Views(), pairs, BundleOptions{});
  std::printf(
      "[measured] orb: %zu tie points in %.2f s, parallax median %.3f -> %.3f px, rms "
      "%.3f px\n",
      p.matches.size(), p.seconds, r.pairs[0].parallax_before.median_px,
      r.pairs[0].parallax_after.median_px, r.pairs[0].parallax_after.rms_px);
  EXPECT_GE(p.matches.size(), 200u);
  // The 0.3 px holds for the fast alternative too (measured 0.220 median, 0.294 rms).
  EXPECT_LT(r.pairs[0].parallax_after.median_px, 0.3);
  EXPECT_LT(r.pairs[0].parallax_after.rms_px, 0.3);
}

// The outputs: <stem>.RPB that GDAL reads and that projects like the corrected camera, and
// orientation.json with the per-pair tie points and residuals.
void ExpectWrittenOutputs(const Scene& s, BiasModel model) {
  OrientOptions o;
  o.bundle.model = model;
  OrientResult r;
  for (size_t i = 0; i < s.names.size(); ++i) {
    r.images.push_back(s.images[i].path());
    r.stems.push_back(std::filesystem::path(s.names[i]).stem().string());
  }
  r.pairs = s.pairs;
  r.bundle = AdjustBundle(s.Views(), s.pairs, o.bundle);
  std::vector<core::RpcCamera> corrected;
  for (size_t i = 0; i < s.cameras.size(); ++i) {
    core::RpcCamera c = s.cameras[i];
    c.set_correction(r.bundle.views[i].correction);
    double refit = 0;
    r.corrected.push_back(
        CorrectedRpcForImage(c, s.images[i].width(), s.images[i].height(), refit));
    r.refit_residual_px.push_back(refit);
    corrected.push_back(c);
  }
  sat2dsm::testing::TempDir dir;
  WriteOrientation(r, o, dir.path());
  for (size_t i = 0; i < s.cameras.size(); ++i) {
    const std::string rpb = dir / (r.stems[i] + ".RPB");
    ASSERT_TRUE(std::filesystem::exists(rpb)) << rpb;
    // GDAL reads an .RPB as the sidecar of a raster with the same stem: give it a blank one.
    sat2dsm::testing::TempDir side;
    std::filesystem::copy_file(rpb, side / "probe.RPB");
    {
      GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
      GDALDataset* blank = drv->Create((side / "probe.tif").c_str(), 4, 4, 1, GDT_Byte, nullptr);
      ASSERT_NE(blank, nullptr);
      GDALClose(blank);
    }
    GDALDataset* probe = GDALDataset::Open((side / "probe.tif").c_str(), GDAL_OF_RASTER);
    ASSERT_NE(probe, nullptr);
    std::map<std::string, std::string> kv;
    char** md = probe->GetMetadata("RPC");
    ASSERT_NE(md, nullptr) << "GDAL reads no RPC from " << rpb;
    for (int k = 0; md[k]; ++k) {
      char* key = nullptr;
      const char* v = CPLParseNameValue(md[k], &key);
      if (key) kv[key] = v ? v : "";
      CPLFree(key);
    }
    GDALClose(probe);
    const core::RpcCamera back(core::RpcFromGdalMetadata(kv, rpb).value(), rpb);
    double worst = 0;
    for (int k = 0; k < 25; ++k) {
      const double col = 50 + 230.0 * (k % 5), row = 50 + 230.0 * (k / 5);
      const double h = s.cameras[i].coefficients().height_off + 100.0 * (k % 3 - 1);
      const core::LocalizeResult g = s.cameras[i].Localize(col, row, h);
      ASSERT_TRUE(g.converged);
      worst = std::max(
          worst, (back.Project(g.lon, g.lat, h) - corrected[i].Project(g.lon, g.lat, h)).norm());
    }
    std::printf("[measured] %s %s.RPB vs corrected camera: %.2e px (refit %.2e px)\n",
                Name(model).c_str(), r.stems[i].c_str(), worst, r.refit_residual_px[i]);
    EXPECT_LT(worst, 1e-6 + 2 * r.refit_residual_px[i]);
    EXPECT_LT(r.refit_residual_px[i], 1e-3);
    if (model == BiasModel::kShift) EXPECT_EQ(r.refit_residual_px[i], 0.0);
  }
  std::ifstream f(dir / "orientation.json");
  const nlohmann::json j = nlohmann::json::parse(f);
  EXPECT_EQ(j["reference"], r.stems[0]);
  EXPECT_EQ(j["parameters"]["bundle"]["model"], Name(model));
  EXPECT_EQ(j["images"].size(), s.cameras.size());
  EXPECT_TRUE(j["excluded"].empty());
  EXPECT_EQ(j["pairs"].size(), s.pairs.size());
  for (size_t k = 0; k < s.pairs.size(); ++k) {
    EXPECT_EQ(j["pairs"][k]["tie_points"].size(), s.pairs[k].matches.size());
    EXPECT_LT(j["pairs"][k]["parallax_after_px"]["rms"].get<double>(), 0.3);
  }
  EXPECT_LT(j["residual_after_px"]["rms"].get<double>(),
            j["residual_before_px"]["rms"].get<double>());
}

TEST_F(RealData, WritesRpbAndOrientationJson) {
  ExpectWrittenOutputs(*pair_, BiasModel::kShift);
  ExpectWrittenOutputs(*triplet_, BiasModel::kAffine);
}

TEST(OrientationOptions, ClearErrors) {
  TiePointOptions t;
  t.window_size = 10;
  EXPECT_EQ(t.Validate().message(), "tie points: window_size must be >= 64 pixels, got 10");
  TiePointOptions d;
  d.detect_downsample = 3;
  EXPECT_EQ(d.Validate().message(), "tie points: detect_downsample must be 1 or 2, got 3");
  BundleOptions b;
  b.loss_scale_px = 0;
  EXPECT_EQ(b.Validate().message(), "bundle adjustment: loss_scale_px must be > 0 pixels");
  try {
    ParseBiasModel("rigid", "--model");
    ADD_FAILURE();
  } catch (const core::Error& e) {
    EXPECT_STREQ(e.what(), "--model: unknown bias model 'rigid'; use shift or affine");
  }
  EXPECT_EQ(ParseGauge("zero-mean", "--gauge"), Gauge::kZeroMean);
  EXPECT_EQ(ParseFeatureType("akaze", "--features"), FeatureType::kAkaze);
}

}  // namespace
}  // namespace sat2dsm::orientation

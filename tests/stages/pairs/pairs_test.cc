// Pair selection: figures of a simulated scene's candidates against its scene.json (the simulator's
// truth), the heuristic and sample rankings on planted candidates against hand computations, the
// orientation pair set on planted graphs, and the real Pleiades triplet's angles against the
// values `sat2dsm info --json` printed before it used this library.
#include "stages/pairs/pairs.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <numeric>
#include <random>
#include <set>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/rpc_io.h"
#include "stages/simulation/simulate.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"

namespace sat2dsm::stages::pairs {
namespace {

using sat2dsm::testing::DataPath;

// The tiny 200 m scene of seed 2 (as `sat2dsm simulate --preset tiny --size-m 200 --seed 2`),
// described over its whole truth area, made once for the binary.
struct SimScene {
  sat2dsm::testing::TempDir dir;
  nlohmann::json scene;
  std::vector<std::string> images;
  std::vector<core::RpcCamera> cameras;
  Aoi aoi;
  double h = 0;
  std::vector<ViewGeometry> views;
  std::vector<PairCandidate> candidates;
};

const SimScene& Scene() {
  static const SimScene* s = [] {
    auto* sc = new SimScene;
    sat2dsm::testing::SimulateInto(sc->dir / "scene", "tiny", 2, 200);
    std::ifstream f(sc->dir / "scene/scene.json");
    sc->scene = nlohmann::json::parse(f);
    for (const nlohmann::json& v : sc->scene["views"]) {
      sc->images.push_back(sc->dir / ("scene/" + v["file"].get<std::string>()));
      sc->cameras.push_back(core::LoadRpcCamera(sc->images.back()).value());
    }
    const nlohmann::json& c = sc->scene["centre"];
    const double lon = c["lon"], lat = c["lat"];
    sc->h = c["h"];
    // The 200 m truth square around the centre, in degrees.
    const Eigen::Vector2d half = 100.0 * core::MetresPerDegree(lat, sc->h).cwiseInverse();
    sc->aoi = Aoi::Box(lon - half.x(), lat - half.y(), lon + half.x(), lat + half.y());
    sc->views = DescribeViews(sc->images, sc->cameras, sc->aoi, sc->h).value();
    sc->candidates = CandidatePairs(sc->views, sc->cameras, sc->aoi, sc->h, {});
    return sc;
  }();
  return *s;
}

TEST(SimulatedScene, ViewsMatchTheSceneJson) {
  const SimScene& s = Scene();
  ASSERT_EQ(s.views.size(), s.scene["views"].size());
  for (size_t i = 0; i < s.views.size(); ++i) {
    const ViewGeometry& v = s.views[i];
    const nlohmann::json& t = s.scene["views"][i];
    EXPECT_EQ(v.stem, t["name"]);
    EXPECT_EQ(v.width, t["width"].get<int64_t>());
    // The simulator's line of sight at the centre; the RPC (fit < 1e-6 px, bias a few pixels)
    // gives the same direction to well under 0.01 deg.
    EXPECT_NEAR(v.look.azimuth_deg, t["geometry"]["sat_azimuth_deg"].get<double>(), 0.01);
    EXPECT_NEAR(v.look.elevation_deg, t["geometry"]["sat_elevation_deg"].get<double>(), 0.01);
    // The IMD rounds the sun angles to 0.1 deg.
    ASSERT_TRUE(v.sun_azimuth_deg && v.sun_elevation_deg) << v.path;
    EXPECT_NEAR(*v.sun_azimuth_deg, t["sun"]["azimuth_deg"].get<double>(), 0.051);
    EXPECT_NEAR(*v.sun_elevation_deg, t["sun"]["elevation_deg"].get<double>(), 0.051);
    // firstLineTime keeps microseconds.
    EXPECT_EQ(v.acquisition_time, t["acquisition_time"].get<std::string>());
    ASSERT_TRUE(v.time_s);
    EXPECT_NEAR(*v.time_s, t["unix_time"].get<double>(), 1e-5);
    // The images are rendered over the whole truth square.
    EXPECT_DOUBLE_EQ(v.aoi_coverage, 1.0) << v.stem;
  }
}

TEST(SimulatedScene, CandidateFiguresMatchTheSceneJson) {
  const SimScene& s = Scene();
  const size_t n = s.views.size();
  ASSERT_EQ(s.candidates.size(), n * (n - 1) / 2);
  const Eigen::Vector2d c = s.aoi.Centre();
  EXPECT_NEAR(c.x(), s.scene["centre"]["lon"].get<double>(), 1e-12);
  EXPECT_NEAR(c.y(), s.scene["centre"]["lat"].get<double>(), 1e-12);
  auto sun = [&](int i) {
    const nlohmann::json& t = s.scene["views"][i]["sun"];
    const double az = t["azimuth_deg"].get<double>() * M_PI / 180;
    const double el = t["elevation_deg"].get<double>() * M_PI / 180;
    return Eigen::Vector3d(std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), std::sin(el));
  };
  for (const PairCandidate& p : s.candidates) {
    ASSERT_LT(p.view1, p.view2);
    const double truth = s.scene["intersection_angles_deg"]["matrix"][p.view1][p.view2];
    std::printf(
        "%d-%d: angle %.4f deg (scene.json %.4f), gap %.3f days, sun %.3f deg, score %.3f\n",
        p.view1 + 1, p.view2 + 1, p.intersection_deg, truth, p.time_gap_days, p.sun_difference_deg,
        p.heuristic_score);
    EXPECT_NEAR(p.intersection_deg, truth, 0.01);
    EXPECT_NEAR(
        p.intersection_deg,
        core::IntersectionAngleDeg(s.cameras[p.view1], s.cameras[p.view2], c.x(), c.y(), s.h),
        1e-12);
    EXPECT_NEAR(p.b_over_h, 2 * std::tan(truth * M_PI / 360), 2e-4);
    EXPECT_EQ(p.in_angle_range, truth >= 10 && truth <= 30);
    const double gap = std::abs(s.scene["views"][p.view1]["unix_time"].get<double>() -
                                s.scene["views"][p.view2]["unix_time"].get<double>()) /
                       86400;
    EXPECT_NEAR(p.time_gap_days, gap, 1e-9);
    // Each IMD sun angle is within 0.05 deg of the truth, so the angle between the two sun
    // directions is within about 2 * 0.05 * sqrt(2) = 0.14 deg.
    const double sun_truth =
        std::acos(std::clamp(sun(p.view1).dot(sun(p.view2)), -1.0, 1.0)) * 180 / M_PI;
    EXPECT_NEAR(p.sun_difference_deg, sun_truth, 0.15);
    EXPECT_DOUBLE_EQ(p.aoi_overlap, 1.0);
    EXPECT_NEAR(p.heuristic_score, HeuristicScore(p, {}), 1e-15);
  }
}

TEST(SimulatedScene, HeuristicKeepsInRangePairsOnly) {
  std::vector<PairCandidate> cs = Scene().candidates;
  PairSelectionOptions o;
  o.pairs = 2;
  ASSERT_TRUE(RankHeuristic(cs, o).ok());
  int used = 0;
  double last = 2;
  std::vector<const PairCandidate*> ranked(cs.size(), nullptr);
  for (const PairCandidate& c : cs) {
    if (c.rank >= 0) ranked[c.rank] = &c;
    if (!c.in_angle_range) {
      EXPECT_EQ(c.rank, -1);
      EXPECT_THAT(c.reason, ::testing::StartsWith("angle "));
    }
    used += c.used ? 1 : 0;
  }
  for (const PairCandidate* c : ranked) {
    if (!c) break;
    EXPECT_LE(c->heuristic_score, last);
    last = c->heuristic_score;
    EXPECT_EQ(c->used, c->rank < 2);
  }
  EXPECT_EQ(used, 2);
  const nlohmann::json j = ToJson(Scene().views, cs);
  EXPECT_EQ(j["pairs"].size(), cs.size());
  EXPECT_EQ(j["views"][0]["stem"], "img_01");
}

PairCandidate Planted(int a, int b, double angle, double gap_days, double sun_deg, double inc) {
  PairCandidate c;
  c.view1 = a, c.view2 = b;
  c.intersection_deg = angle, c.time_gap_days = gap_days, c.sun_difference_deg = sun_deg;
  c.incidence_max_deg = inc, c.aoi_overlap = 1;
  return c;
}

TEST(Heuristic, ScoresAndOrderAsDocumented) {
  // By hand (weights 0.35 time, 0.30 angle, 0.20 sun, 0.15 incidence; θ* 20, σ 5 deg):
  // A 1-2: 20 deg, 0 days, 0 deg sun, 30 deg: 0.30 + 0.35 + 0.20 + 0.15 * 0.5 = 0.925
  // B 1-3: 15 deg, 60 days, 15 deg sun, 20 deg:
  //        0.30 e^-0.5 + 0.35 e^-2 + 0.20 e^-1 + 0.15 * 2/3 = 0.18196 + 0.04737 + 0.07358 + 0.1
  //        = 0.40291
  // C 2-3: 25 deg, date and sun unknown, 12 deg: (0.30 e^-0.5 + 0.15 * 0.8) / 0.45 = 0.67102
  // D 1-4: 8 deg (out of range), E 2-4: 32 deg (out of range), F 3-4: 18 deg, 10 % of the AOI.
  std::vector<PairCandidate> cs = {Planted(0, 1, 20, 0, 0, 30),
                                   Planted(0, 2, 15, 60, 15, 20),
                                   Planted(1, 2, 25, core::kNaN, core::kNaN, 12),
                                   Planted(0, 3, 8, 0, 0, 10),
                                   Planted(1, 3, 32, 0, 0, 10),
                                   Planted(2, 3, 18, 0, 0, 10)};
  cs[5].aoi_overlap = 0.1;
  PairSelectionOptions o;
  o.pairs = 2;
  ASSERT_TRUE(RankHeuristic(cs, o).ok());
  EXPECT_NEAR(cs[0].heuristic_score, 0.925, 1e-12);
  EXPECT_NEAR(cs[1].heuristic_score,
              0.30 * std::exp(-0.5) + 0.35 * std::exp(-2.0) + 0.20 * std::exp(-1.0) + 0.1, 1e-12);
  EXPECT_NEAR(cs[1].heuristic_score, 0.40291, 1e-5);
  EXPECT_NEAR(cs[2].heuristic_score, 0.67102, 1e-5);
  EXPECT_EQ(cs[0].rank, 0);
  EXPECT_EQ(cs[2].rank, 1);
  EXPECT_EQ(cs[1].rank, 2);
  EXPECT_TRUE(cs[0].used && cs[2].used);
  EXPECT_FALSE(cs[1].used);
  EXPECT_EQ(cs[1].reason, "rank 3 of 3 by heuristic score: beyond the 2 pairs kept (--pairs)");
  EXPECT_EQ(cs[0].reason, "kept: rank 1 of 3 by heuristic score");
  EXPECT_EQ(cs[3].reason, "angle 8.00 deg < 10");
  EXPECT_EQ(cs[4].reason, "angle 32.00 deg > 30");
  EXPECT_EQ(cs[5].reason, "AOI overlap 0.10 < 0.5");
  for (int k : {3, 4, 5}) EXPECT_EQ(cs[k].rank, -1);
  // K larger than the eligible candidates: all three are used.
  o.pairs = 10;
  ASSERT_TRUE(RankHeuristic(cs, o).ok());
  int used = 0;
  for (const PairCandidate& c : cs) used += c.used ? 1 : 0;
  EXPECT_EQ(used, 3);
}

TEST(Heuristic, NoneInRangeIsAnErrorNamingTheAngles) {
  std::vector<PairCandidate> cs = {Planted(0, 1, 7.4, 0, 0, 10), Planted(0, 2, 34.25, 0, 0, 10),
                                   Planted(1, 2, core::kNaN, 0, 0, 10)};
  const core::Status s = RankHeuristic(cs, {});
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.message(),
            "pair selection: no pair's intersection angle is within --angle-range 10-30 deg "
            "(angles found, deg: 1-2 7.40, 1-3 34.25, 2-3 none); widen --angle-range or add views");
  for (const PairCandidate& c : cs) EXPECT_FALSE(c.used);
  // In range but not over the AOI.
  cs[0].intersection_deg = 12;
  cs[0].aoi_overlap = 0.2;
  EXPECT_EQ(RankHeuristic(cs, {}).message(),
            "pair selection: no pair within --angle-range 10-30 deg covers --min-aoi-overlap 0.5 "
            "of the AOI; shrink the AOI or lower --min-aoi-overlap");
  PairSelectionOptions bad;
  bad.min_angle_deg = 30, bad.max_angle_deg = 10;
  EXPECT_EQ(bad.Validate().message(),
            "--angle-range 30 10: give MIN MAX in degrees with 0 <= MIN < MAX <= 180 (the seed: "
            "10 30)");
  bad = {};
  bad.pairs = 0;
  EXPECT_EQ(RankHeuristic(cs, bad).message(), "--pairs must be >= 1 (pairs kept), got 0");
}

TEST(Sample, RanksByRmseThenHeuristic) {
  std::vector<PairCandidate> cs = {Planted(0, 1, 20, 0, 0, 10), Planted(0, 2, 15, 60, 15, 20),
                                   Planted(1, 2, 25, 5, 3, 12), Planted(0, 3, 22, 1, 1, 10),
                                   Planted(1, 3, 40, 0, 0, 10)};
  cs[0].sample_rmse_m = 1.30;
  cs[1].sample_rmse_m = 0.90;
  cs[2].sample_rmse_m = 1.30;  // ties with 1-2, which has the better heuristic score
  cs[4].sample_rmse_m = 0.10;  // out of range: never ranked, whatever its RMSE
  PairSelectionOptions o;
  o.pairs = 2;
  ASSERT_TRUE(RankBySample(cs, o).ok());
  EXPECT_EQ(cs[1].rank, 0);
  EXPECT_EQ(cs[0].rank, 1);
  EXPECT_EQ(cs[2].rank, 2);
  EXPECT_GT(cs[0].heuristic_score, cs[2].heuristic_score);
  EXPECT_EQ(cs[3].rank, -1);
  EXPECT_EQ(cs[3].reason, "no sample RMSE (its DSM over the sample was not made)");
  EXPECT_EQ(cs[4].rank, -1);
  EXPECT_TRUE(cs[1].used && cs[0].used);
  EXPECT_FALSE(cs[2].used || cs[3].used || cs[4].used);
  for (PairCandidate& c : cs) c.sample_rmse_m.reset();
  EXPECT_EQ(RankBySample(cs, o).message(),
            "pair selection by the sample: none of the pairs within --angle-range has a sample "
            "RMSE; make their DSMs over the sample's extent first");
}

// Candidates of `views` views, every pair but `absent`, scored 1 / (1 + a + b) (lower indices
// first); `used` pairs marked used and ranked in that order.
std::vector<PairCandidate> Graph(int views, const std::vector<std::pair<int, int>>& used,
                                 const std::vector<std::pair<int, int>>& absent = {}) {
  std::vector<PairCandidate> cs;
  for (int a = 0; a < views; ++a)
    for (int b = a + 1; b < views; ++b) {
      if (std::find(absent.begin(), absent.end(), std::pair{a, b}) != absent.end()) continue;
      PairCandidate c = Planted(a, b, 5, 0, 0, 10);
      c.heuristic_score = 1.0 / (1 + a + b);
      const auto u = std::find(used.begin(), used.end(), std::pair{a, b});
      c.used = u != used.end();
      if (c.used) c.rank = static_cast<int>(u - used.begin());
      cs.push_back(c);
    }
  return cs;
}

// Independent check of the property: starting from the first pair's two views, every view of
// `must` can be added by having two of `edges` to views already added; and the count is the
// minimum of such a structure over the m views it spans, 2 m - 3.
void ExpectTiedByTwo(const std::vector<std::pair<int, int>>& edges, const std::vector<int>& must) {
  std::set<int> block = {edges[0].first, edges[0].second}, spanned;
  for (const auto& [a, b] : edges) spanned.insert(a), spanned.insert(b);
  for (bool grew = true; grew;) {
    grew = false;
    for (int v : spanned) {
      if (block.count(v)) continue;
      int n = 0;
      for (const auto& [a, b] : edges)
        n += (a == v && block.count(b)) || (b == v && block.count(a));
      if (n >= 2) {
        block.insert(v);
        grew = true;
      }
    }
  }
  for (int v : must) EXPECT_TRUE(block.count(v)) << "view " << v << " not tied by two pairs";
  EXPECT_EQ(block.size(), spanned.size());
  EXPECT_EQ(edges.size(), 2 * spanned.size() - 3);
}

using Pairs = std::vector<std::pair<int, int>>;

TEST(OrientationPairs, AChainGetsOneDiagonalPerView) {
  // Used 1-2, 2-3, 3-4: view 3 needs one more pair into {1, 2} (1-3, best scored), then view 4
  // one more into {1, 2, 3} (1-4).
  const auto r = OrientationPairs(Graph(4, {{0, 1}, {1, 2}, {2, 3}}), 4, {});
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(*r, (Pairs{{0, 1}, {1, 2}, {2, 3}, {0, 2}, {0, 3}}));
  ExpectTiedByTwo(*r, {0, 1, 2, 3});
}

TEST(OrientationPairs, TwoIslandsAreBridged) {
  // Used 1-2 and 4-5 of 5 views: view 4 joins {1, 2} by 1-4 and 2-4, then view 5 by its used
  // pair 4-5 and 1-5.
  const auto r = OrientationPairs(Graph(5, {{0, 1}, {3, 4}}), 5, {});
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(*r, (Pairs{{0, 1}, {3, 4}, {0, 3}, {1, 3}, {0, 4}}));
  ExpectTiedByTwo(*r, {0, 1, 3, 4});
}

TEST(OrientationPairs, AStarThroughUnusedViews) {
  // Used 1-2 and 3-4; no candidate between the two groups, so they are tied through the unused
  // views 5 (1-5, 2-5) and 6 (1-6, 2-6), then 3 joins by 3-5 and 3-6, and 4 by its used pair 3-4
  // and 4-5. One hub would not do: {1, 2, 5} and {3, 4, 5} sharing one view leave one freedom.
  const auto r =
      OrientationPairs(Graph(6, {{0, 1}, {2, 3}}, {{0, 2}, {0, 3}, {1, 2}, {1, 3}}), 6, {});
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(*r, (Pairs{{0, 1}, {2, 3}, {0, 4}, {1, 4}, {0, 5}, {1, 5}, {2, 4}, {2, 5}, {3, 4}}));
  ExpectTiedByTwo(*r, {0, 1, 2, 3});
  // With both used pairs already sharing view 2 and a third pair closing the triangle, nothing
  // is added.
  const auto t = OrientationPairs(Graph(4, {{0, 1}, {1, 2}, {0, 2}}), 4, {});
  EXPECT_EQ(*t, (Pairs{{0, 1}, {0, 2}, {1, 2}}));
}

TEST(OrientationPairs, UntiedViewsAreAnError) {
  // No candidate between {1, 2} and {3, 4} but 2-3, whose 2 deg angle does not count.
  std::vector<PairCandidate> cs = Graph(4, {{0, 1}, {2, 3}}, {{0, 2}, {0, 3}, {1, 3}});
  for (PairCandidate& c : cs)
    if (c.view1 == 1 && c.view2 == 2) c.intersection_deg = 2;
  const auto r = OrientationPairs(cs, 4, {});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.message(),
            "orientation pairs: views 3, 4 cannot be tied to the block of views 1 and 2 by two "
            "candidate pairs each (angle >= 3 deg, AOI overlap >= 0.5); orient them separately "
            "or add views that overlap both");
}

TEST(Aoi, CentreContainsAndValidate) {
  // An L of three unit squares: centroid (5/6, 5/6) by hand.
  const Aoi l{{{0, 0}, {2, 0}, {2, 1}, {1, 1}, {1, 2}, {0, 2}}};
  EXPECT_TRUE(l.Validate().ok());
  EXPECT_NEAR(l.Centre().x(), 5.0 / 6, 1e-12);
  EXPECT_NEAR(l.Centre().y(), 5.0 / 6, 1e-12);
  EXPECT_TRUE(l.Contains(0.5, 1.5));
  EXPECT_FALSE(l.Contains(1.5, 1.5));
  EXPECT_EQ((Aoi{{{0, 0}, {1, 1}}}.Validate().message()),
            "AOI: a polygon needs at least 3 lon/lat vertices, got 2");
  EXPECT_EQ((Aoi{{{0, 0}, {1, 1}, {2, 2}}}.Validate().message()),
            "AOI: the polygon encloses no area");
}

TEST(SimulatedScene, CoverageOfAnAoiHalfOutsideTheImage) {
  // A 40 m box centred on the middle of view 1's east edge: the edge splits it in two halves.
  const SimScene& s = Scene();
  const core::RpcCamera& cam = s.cameras[0];
  const ViewGeometry& v = s.views[0];
  // Ground points of the east edge's middle, and a box straddling it symmetrically (+-20 m).
  const core::LocalizeResult e =
      cam.Localize(static_cast<double>(v.width), static_cast<double>(v.height) / 2, s.h);
  ASSERT_TRUE(e.converged);
  const Eigen::Vector2d half = 20.0 * core::MetresPerDegree(e.lat, s.h).cwiseInverse();
  const Aoi aoi = Aoi::Box(e.lon - half.x(), e.lat - half.y(), e.lon + half.x(), e.lat + half.y());
  const std::vector<ViewGeometry> d = DescribeViews({s.images[0]}, {cam}, aoi, s.h).value();
  // The edge runs nearly north-south through the box's centre (the image rows are within a few
  // degrees of east-west), so half the box is inside: 0.5 within the 1/64 sampling step.
  std::printf("coverage of a box straddling the east edge: %.4f\n", d[0].aoi_coverage);
  EXPECT_NEAR(d[0].aoi_coverage, 0.5, 1.0 / 64 + 0.03);
  EXPECT_EQ(DescribeViews({s.images[0] + ".missing"}, {cam}, aoi, s.h).ok(), false);
}

// The values `sat2dsm info --json` printed for the triplet at main 3235ff8 (before info used this
// library): angles at the centre of each pair's footprint overlap at the mean centre height.
TEST(PleiadesTriplet, AnglesAsInfoPrintedThem) {
  const std::string dir = DataPath("pleiades-s2p/triplet/");
  SAT2DSM_REQUIRE_FILE(dir + "img_01.tif");
  std::vector<std::string> images;
  std::vector<core::RpcCamera> cams;
  for (const char* f : {"img_01.tif", "img_02.tif", "img_03.tif"}) {
    images.push_back(dir + f);
    cams.push_back(core::LoadRpcCamera(images.back()).value());
  }
  struct Expected {
    int a, b;
    double angle_deg;
  };
  const Expected expected[] = {
      {0, 1, 6.475456751095686}, {0, 2, 12.843247906511795}, {1, 2, 6.367722948017341}};
  for (const Expected& e : expected) {
    const double h =
        (cams[e.a].coefficients().height_off + cams[e.b].coefficients().height_off) / 2;
    const std::vector<core::RpcCamera> two = {cams[e.a], cams[e.b]};
    std::vector<ImageBox> boxes;
    for (int i : {e.a, e.b}) {
      const core::Dataset ds = core::Dataset::Open(images[i]).value();
      boxes.push_back(ImageBox::Of(ds.width(), ds.height()));
    }
    const std::optional<Aoi> overlap = FootprintOverlap(two, boxes, h);
    ASSERT_TRUE(overlap);
    const std::vector<ViewGeometry> views =
        DescribeViews({images[e.a], images[e.b]}, two, *overlap, h).value();
    const std::vector<PairCandidate> c = CandidatePairs(views, two, *overlap, h, {});
    ASSERT_EQ(c.size(), 1u);
    std::printf("%d-%d: %.9f deg, overlap %.3f, score %.3f\n", e.a + 1, e.b + 1,
                c[0].intersection_deg, c[0].aoi_overlap, c[0].heuristic_score);
    EXPECT_NEAR(c[0].intersection_deg, e.angle_deg, 1e-9);
    // No IMD/DIMAP beside these crops: no date, no sun.
    EXPECT_TRUE(std::isnan(c[0].time_gap_days));
    EXPECT_TRUE(std::isnan(c[0].sun_difference_deg));
    // The overlap box of two footprints rotated against lon/lat holds corners outside them: about
    // 0.63-0.65 of it lies in both images. Checked against 20000 random points of the box
    // (binomial sd 0.0034) projected into both images: within the lattice's 1/64 plus 3 sd.
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(0, 1);
    const Eigen::Vector2d lo = overlap->ring[0], hi = overlap->ring[2];
    int inside = 0;
    for (int k = 0; k < 20000; ++k) {
      const double lon = lo.x() + u(rng) * (hi.x() - lo.x()),
                   lat = lo.y() + u(rng) * (hi.y() - lo.y());
      inside += boxes[0].Contains(two[0].Project(lon, lat, h)) &&
                boxes[1].Contains(two[1].Project(lon, lat, h));
    }
    EXPECT_NEAR(c[0].aoi_overlap, inside / 20000.0, 1.0 / 64 + 0.01);
  }
}

}  // namespace
}  // namespace sat2dsm::stages::pairs

// Scene simulator: geometry truth, RPC fit, GDAL round trip of every RPC/IMD field, determinism
// across threads, and image content that is where the recorded truth says it is.
#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/rpc_io.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"

namespace sat2dsm::simulation {
namespace {

using sat2dsm::testing::TempDir;

std::string ReadAll(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

SimulationOptions Tiny(const std::string& out, int threads, uint64_t seed = 7) {
  SimulationOptions o;
  o.preset = "tiny";
  o.seed = seed;
  o.out_dir = out;
  o.threads = threads;
  return o;
}

// One tiny scene rendered with 1 thread and again with 2, shared by the tests.
class TinyScene : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir1_ = new TempDir();
    dir2_ = new TempDir();
    const auto t0 = std::chrono::steady_clock::now();
    Result<ScenePlan> plan = PlanScene(Tiny(dir1_->path(), 1));
    ASSERT_TRUE(plan.ok()) << plan.message();
    plan_ = new ScenePlan(*plan);
    Status st = WriteScene(*plan_);
    ASSERT_TRUE(st.ok()) << st.message();
    seconds_1thread_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    st = Simulate(Tiny(dir2_->path(), 2));
    ASSERT_TRUE(st.ok()) << st.message();
  }
  static void TearDownTestSuite() {
    delete dir1_;
    delete dir2_;
    delete plan_;
  }
  static std::string Path(const std::string& name) { return (*dir1_) / name; }

  static TempDir* dir1_;
  static TempDir* dir2_;
  static ScenePlan* plan_;
  static double seconds_1thread_;
};
TempDir* TinyScene::dir1_ = nullptr;
TempDir* TinyScene::dir2_ = nullptr;
ScenePlan* TinyScene::plan_ = nullptr;
double TinyScene::seconds_1thread_ = 0;

TEST(SimulationOptions, RejectsBadInput) {
  SimulationOptions o = Tiny("/tmp/x", 1);
  o.preset = "huge";
  EXPECT_EQ(o.Validate().message(),
            "simulate: unknown --preset 'huge' (use one of: tiny, small, region1, region2, scene, "
            "or a FILE.json)");
  o = Tiny("", 1);
  EXPECT_EQ(o.Validate().message(), "simulate: --out DIR is required");
  o = Tiny("/tmp/x", 1);
  o.gsd = 0;
  EXPECT_EQ(o.Validate().message(), "simulate: --gsd must be between 0.1 and 5 metres (got 0)");
  EXPECT_TRUE(Tiny("/tmp/x", 1).Validate().ok());
}

// configs/simulate/<name>.json hold exactly the compiled-in presets, and a preset file plans
// the same scene as the built-in of that name.
TEST(ScenePresets, ConfigFilesMatchTheBuiltIns) {
  ASSERT_EQ(BuiltInPresets().size(), 5u);
  for (const ScenePreset& b : BuiltInPresets()) {
    const std::string path = sat2dsm::testing::SourcePath("configs/simulate/" + b.name + ".json");
    Result<ScenePreset> f = ResolvePreset(path);
    ASSERT_TRUE(f.ok()) << f.message();
    EXPECT_EQ(f->name, b.name);
    EXPECT_EQ(f->size_m, b.size_m) << b.name;
    EXPECT_EQ(f->views, b.views) << b.name;
    EXPECT_EQ(f->terrain_slope, b.terrain_slope) << b.name;
    EXPECT_EQ(f->undulation_m, b.undulation_m) << b.name;
    EXPECT_EQ(f->midrise_fraction, b.midrise_fraction) << b.name;
    EXPECT_EQ(f->tower_fraction, b.tower_fraction) << b.name;
    // The writer's format reads back to the same values.
    Result<ScenePreset> round = ParsePresetJson(PresetToJson(b), "round trip");
    ASSERT_TRUE(round.ok()) << round.message();
    EXPECT_EQ(round->views, b.views);
    EXPECT_EQ(round->tower_fraction, b.tower_fraction);
  }
  SimulationOptions by_name = Tiny("/tmp/unused", 1);
  SimulationOptions by_file = by_name;
  by_file.preset = sat2dsm::testing::SourcePath("configs/simulate/tiny.json");
  Result<ScenePlan> a = PlanScene(by_name), b = PlanScene(by_file);
  ASSERT_TRUE(a.ok() && b.ok()) << b.message();
  ASSERT_EQ(a->views.size(), b->views.size());
  EXPECT_EQ(a->surface.slope_e, b->surface.slope_e);
  EXPECT_EQ(a->truth_width, b->truth_width);
  for (size_t i = 0; i < a->views.size(); ++i) {
    EXPECT_EQ(a->views[i].width, b->views[i].width);
    EXPECT_EQ(a->views[i].rpc_written.samp_num, b->views[i].rpc_written.samp_num);
  }
}

TEST(ScenePresets, OwnPresetFileAndBadFiles) {
  TempDir dir;
  auto write = [&](const std::string& name, const std::string& text) {
    std::ofstream(dir / name) << text;
    return dir / name;
  };
  // A custom world: 150 m, 3 views, towers.
  const std::string own = write("towers.json", R"({"name": "towers", "size_m": 150, "views": 3,
      "terrain_slope": 0.01, "undulation_m": 2, "midrise_fraction": 0.3, "tower_fraction": 0.5})");
  SimulationOptions o = Tiny("/tmp/unused", 1);
  o.preset = own;
  Result<ScenePlan> plan = PlanScene(o);
  ASSERT_TRUE(plan.ok()) << plan.message();
  EXPECT_EQ(plan->views.size(), 3u);
  EXPECT_EQ(plan->truth_width, 300);
  EXPECT_EQ(plan->surface.tower_fraction, 0.5);
  EXPECT_NEAR(std::hypot(plan->surface.slope_e, plan->surface.slope_n), 0.01, 1e-12);
  EXPECT_EQ(plan->preset.name, "towers");

  const std::string unknown =
      write("u.json", R"({"name": "x", "size_m": 150, "views": 3, "terrain_slope": 0.01,
      "undulation_m": 2, "midrise_fraction": 0.3, "tower_fraction": 0.5, "colour": 1})");
  EXPECT_EQ(ResolvePreset(unknown).message(),
            "simulate: " + unknown +
                ": unknown key 'colour' (known: name, size_m, views, terrain_slope, "
                "undulation_m, midrise_fraction, tower_fraction)");
  const std::string missing = write("m.json", R"({"name": "x", "size_m": 150, "views": 3})");
  EXPECT_EQ(ResolvePreset(missing).message(),
            "simulate: " + missing + ": missing key 'terrain_slope'");
  const std::string range =
      write("r.json", R"({"name": "x", "size_m": 150, "views": 3, "terrain_slope": 0.01,
      "undulation_m": 2, "midrise_fraction": 1.5, "tower_fraction": 0})");
  EXPECT_EQ(ResolvePreset(range).message(),
            "simulate: " + range + ": 'midrise_fraction' must be 0 to 1 (got 1.5)");
  EXPECT_EQ(ResolvePreset(dir / "none.json").message(),
            "simulate: cannot read --preset file " + (dir / "none.json") + " (check the path)");
  o.preset = range;
  EXPECT_FALSE(o.Validate().ok());
}

TEST(PushbroomCamera, LocalizeThenProjectIsIdentity) {
  Result<ScenePlan> plan = PlanScene(Tiny("/tmp/unused", 1));
  ASSERT_TRUE(plan.ok());
  double worst = 0;
  for (const ViewPlan& v : plan->views)
    for (int i = 0; i < 50; ++i) {
      const double c = v.width * ((i * 37) % 50) / 50.0, r = v.height * ((i * 11) % 50) / 50.0;
      const double h = plan->h_min + (plan->h_max - plan->h_min) * (i % 7) / 6.0;
      const Geodetic g = v.camera.LocalizeAtHeight(c, r, h);
      EXPECT_NEAR(g.h, h, 1e-6);
      worst = std::max(worst, (v.camera.Project(g) - Eigen::Vector2d(c, r)).norm());
    }
  EXPECT_LT(worst, 1e-6);
}

TEST(PushbroomCamera, ParallelAlongTrackPerspectiveAcross) {
  Result<ScenePlan> plan = PlanScene(Tiny("/tmp/unused", 1));
  ASSERT_TRUE(plan.ok());
  const PushbroomCamera& cam = plan->views[0].camera;
  Eigen::Vector3d o1, d1, o2, d2, o3, d3;
  cam.Ray(10, 5, o1, d1);
  cam.Ray(10, 150, o2, d2);  // same column, other row: parallel ray from a moved satellite
  cam.Ray(180, 5, o3, d3);   // other column, same row: same origin, other direction
  EXPECT_LT((d1 - d2).norm(), 1e-12);
  EXPECT_GT((o1 - o2).norm(), 10.0);
  EXPECT_LT((o1 - o3).norm(), 1e-9);
  EXPECT_GT((d1 - d3).norm(), 1e-5);
  // Orbit height of a real very-high-resolution satellite.
  const double alt = cam.frame.FromEnu(o1).h;
  EXPECT_GT(alt, 600e3);
  EXPECT_LT(alt, 800e3);
}

TEST(ScenePreset, FullSceneGeometryPlansWithinRpcTolerance) {
  SimulationOptions o = Tiny("/tmp/unused", 1);
  o.preset = "scene";
  Result<ScenePlan> plan = PlanScene(o);
  ASSERT_TRUE(plan.ok()) << plan.message();
  EXPECT_EQ(plan->truth_width, 40000);
  for (const ViewPlan& v : plan->views) {
    // 40000 px at nadir; oblique views sample the ground more coarsely (GSD ~ 1/cos^2).
    EXPECT_GE(v.width, 25000) << v.name;
    EXPECT_GE(v.height, 25000) << v.name;
    EXPECT_LE(v.width, 45000) << v.name;
    EXPECT_LT(v.check_max_px, 0.02) << v.name;
  }
}

// region1 is low and mid-rise; region2 adds several 30-45 m towers (the seed's test region 2).
TEST(RegionPresets, BuildingHeights) {
  for (const std::string preset : {"region1", "region2"}) {
    SimulationOptions o = Tiny("/tmp/unused", 1);
    o.preset = preset;
    o.views = 2;
    Result<ScenePlan> plan = PlanScene(o);
    ASSERT_TRUE(plan.ok()) << plan.message();
    SurfaceEvaluator ev(plan->surface);
    double top = 0;
    int64_t tall = 0, n = 0;
    for (double y = 0; y < 1000; y += 2)
      for (double x = 0; x < 1000; x += 2, ++n) {
        const double e = plan->truth_x_min + x, nn = plan->truth_y_max - y;
        const double above = ev.Height(e, nn) - ev.Terrain(e, nn);
        top = std::max(top, above);
        tall += above >= 30.0;
      }
    std::printf("%s: tallest %.1f m above ground, %.2f%% of the area above 30 m\n", preset.c_str(),
                top, 100.0 * tall / n);
    if (preset == "region1") {
      // Mid-rise tops out near 27 m above its base (7 storeys and a rooftop unit).
      EXPECT_GT(top, 14.0);
      EXPECT_LT(top, 32.0);
      EXPECT_LT(tall, n / 2000);
    } else {
      EXPECT_GT(top, 38.0);
      EXPECT_LT(top, 53.0);
      EXPECT_GT(tall, n / 200);  // several towers: > 0.5% of the area
    }
  }
}

// The evaluator caches 4 x 4 blocks and rebuilds a slot when a point falls in another block: a
// point's height and material must not depend on which block held its slot before (a reused
// building slot once kept an earlier building's gable ridge, so the images showed a ridge the
// truth DSM did not have). Points visited in raster order over 400 m and each one again by a
// fresh evaluator (an empty cache) must agree exactly.
TEST(SurfaceEvaluator, SampleDoesNotDependOnTheCacheHistory) {
  for (const uint64_t seed : {1, 2, 3}) {
    SimulationOptions o = Tiny("/tmp/unused", 1, seed);
    o.size_m = 200;
    Result<ScenePlan> plan = PlanScene(o);
    ASSERT_TRUE(plan.ok()) << plan.message();
    SurfaceEvaluator ev(plan->surface);
    int64_t n = 0, differ = 0, roofs = 0;
    for (double y = -100; y < 300; y += 5)
      for (double x = -100; x < 300; x += 5, ++n) {
        const double e = plan->truth_x_min + x, nn = plan->truth_y_max - y;
        const SurfaceSample warm = ev.Sample(e, nn, DateState{});
        SurfaceEvaluator fresh(plan->surface);
        const SurfaceSample cold = fresh.Sample(e, nn, DateState{});
        differ += warm.height != cold.height || warm.material != cold.material ||
                  warm.albedo != cold.albedo;
        roofs += cold.material == Material::kFlatRoof || cold.material == Material::kGableRoof;
      }
    EXPECT_EQ(differ, 0) << "seed " << seed << ": " << differ << " of " << n << " points";
    EXPECT_GT(roofs, n / 20) << "seed " << seed;  // the scene has buildings to get wrong
  }
}

TEST(SunPosition, SolsticeAndEquinoxNoon) {
  // At local solar noon the sun is due south at elevation 90 - lat + declination. At 118.5 W
  // solar noon is 12:00 + 118.5 * 4 min - equation of time: ~19:56 UTC on 2015-06-21
  // (declination +23.44 deg) and ~20:01 UTC on 2015-03-20 (declination ~0).
  auto noon = [](int m, int d, double& best_t) {
    double best_el = -90;
    const double day = DaysFromCivil(2015, m, d) * 86400.0;
    for (double t = day + 19 * 3600; t < day + 21 * 3600; t += 10) {
      const double el = SunAzimuthElevation(t, -118.5, 34.3).y();
      if (el > best_el) best_el = el, best_t = t;
    }
    return best_el;
  };
  double t = 0;
  EXPECT_NEAR(noon(6, 21, t), 90 - 34.3 + 23.44, 0.05);
  EXPECT_NEAR(SunAzimuthElevation(t, -118.5, 34.3).x(), 180.0, 1.0);
  EXPECT_NEAR(std::fmod(t, 86400.0) / 60.0, 19 * 60 + 56.2, 2.0);
  EXPECT_NEAR(noon(3, 20, t), 90 - 34.3 - 0.1, 0.5);
  EXPECT_NEAR(std::fmod(t, 86400.0) / 60.0, 20 * 60 + 1.5, 2.0);
  // Mid-morning: sun in the south-east, lower.
  const Eigen::Vector2d am =
      SunAzimuthElevation(DaysFromCivil(2015, 6, 21) * 86400.0 + 17 * 3600, -118.5, 34.3);
  EXPECT_GT(am.x(), 90);
  EXPECT_LT(am.x(), 130);
  EXPECT_LT(am.y(), 60);
}

// Speed belongs to bench/; here the size that keeps `tiny` a few CPU seconds (about 2.7 s on
// dev-epyc-2c, see bench/RESULTS.md).
TEST_F(TinyScene, IsSmallEnoughForUnitTests) {
  std::printf("tiny (1 thread): %.2f s wall\n", seconds_1thread_);
  ASSERT_EQ(plan_->views.size(), 4u);
  EXPECT_EQ(plan_->truth_width, 200);
  EXPECT_EQ(plan_->truth_height, 200);
  int64_t pixels = 0;
  for (const ViewPlan& v : plan_->views) pixels += v.width * v.height;
  EXPECT_LT(pixels, 400000);
}

TEST_F(TinyScene, RpcFitResidualBelowTwoHundredthsOfAPixel) {
  for (const ViewPlan& v : plan_->views) {
    EXPECT_LT(v.fit_max_px, 0.02) << v.name;
    EXPECT_LT(v.check_max_px, 0.02) << v.name;
  }
}

TEST_F(TinyScene, WrittenRpcMinusBiasIsTheRenderingCamera) {
  UtmTransform utm(plan_->epsg);
  for (const ViewPlan& v : plan_->views) {
    Result<core::RpcCamera> cam = core::LoadRpcCamera(Path(v.name + ".tif"));
    ASSERT_TRUE(cam.ok()) << cam.message();
    core::RpcCamera truth = *cam;
    truth.set_correction(core::ImageCorrection::Shift(-v.bias_col, -v.bias_row));
    double worst = 0, worst_biased = 1e9;
    for (int i = 0; i < 200; ++i) {
      const double e = plan_->truth_x_min + plan_->options.size_m * ((i * 37) % 200) / 200.0;
      const double n = plan_->truth_y_max - plan_->options.size_m * ((i * 53) % 200) / 200.0;
      const double h = plan_->rpc_h_min + (plan_->rpc_h_max - plan_->rpc_h_min) * (i % 9) / 8.0;
      const Eigen::Vector2d ll = utm.ToLonLat(e, n);
      const Eigen::Vector2d exact = v.camera.Project({ll.x(), ll.y(), h});
      worst = std::max(worst, (truth.Project(ll.x(), ll.y(), h) - exact).norm());
      worst_biased = std::min(worst_biased, (cam->Project(ll.x(), ll.y(), h) - exact).norm());
    }
    EXPECT_LT(worst, 0.02) << v.name;
    // The delivered RPC is off by the recorded bias, a few pixels.
    EXPECT_GT(worst_biased, 1.4) << v.name;
    EXPECT_NEAR(worst_biased, std::hypot(v.bias_col, v.bias_row), 0.02) << v.name;
  }
}

TEST_F(TinyScene, IntersectionAnglesSpanAFewToOverFortyDegrees) {
  EXPECT_LT(plan_->min_intersection_deg, 8.0);
  EXPECT_GT(plan_->max_intersection_deg, 40.0);
  std::vector<core::RpcCamera> cams;
  for (const ViewPlan& v : plan_->views) {
    EXPECT_GE(v.off_nadir_deg, 5.0);
    EXPECT_LE(v.off_nadir_deg, 35.0);
    cams.push_back(*core::LoadRpcCamera(Path(v.name + ".tif")));
  }
  // The angles recorded agree with what the delivered RPCs say at the scene centre.
  for (size_t i = 0; i < cams.size(); ++i)
    for (size_t j = i + 1; j < cams.size(); ++j)
      EXPECT_NEAR(core::IntersectionAngleDeg(cams[i], cams[j], plan_->centre.lon, plan_->centre.lat,
                                             plan_->centre.h),
                  plan_->intersection_deg(static_cast<int>(i), static_cast<int>(j)), 0.05);
}

TEST_F(TinyScene, GdalReadsBackEveryRpcAndImdField) {
  core::InitGdal();
  const nlohmann::json scene = nlohmann::json::parse(ReadAll(Path("scene.json")));
  for (size_t k = 0; k < plan_->views.size(); ++k) {
    const ViewPlan& v = plan_->views[k];
    Result<core::Dataset> ds = core::Dataset::Open(Path(v.name + ".tif"));
    ASSERT_TRUE(ds.ok()) << ds.message();
    EXPECT_EQ(ds->data_type(), "UInt16");
    EXPECT_EQ(ds->bit_depth(), 11);
    EXPECT_EQ(ds->width(), v.width);
    EXPECT_EQ(ds->height(), v.height);
    int bx = 0, by = 0;
    ds->get()->GetRasterBand(1)->GetBlockSize(&bx, &by);
    EXPECT_EQ(bx, 256);
    EXPECT_EQ(by, 256);
    // GeoTIFF RPC tag and the .RPB sidecar both carry the written coefficients.
    Result<core::RpcCoefficients> tag = core::RpcFromGdalMetadata(ds->metadata("RPC"), "tag");
    ASSERT_TRUE(tag.ok()) << tag.message();
    // GDAL reads the .RPB on its own: next to a plain image with no RPC tags.
    TempDir side;
    {
      core::Raster<float> one(1, 1);
      ASSERT_TRUE(core::WriteGeoTiff(side / "plain.tif", one, {}).ok());
      std::filesystem::copy_file(Path(v.name + ".RPB"), side / "plain.RPB");
    }
    Result<core::Dataset> plain = core::Dataset::Open(side / "plain.tif");
    ASSERT_TRUE(plain.ok());
    const std::map<std::string, std::string> rpb_map = plain->metadata("RPC");
    ASSERT_FALSE(rpb_map.empty()) << "GDAL read no RPC from " << v.name << ".RPB";
    Result<core::RpcCoefficients> rpb = core::RpcFromGdalMetadata(rpb_map, "rpb");
    ASSERT_TRUE(rpb.ok()) << rpb.message();
    const core::RpcCoefficients& w = v.rpc_written;
    for (const core::RpcCoefficients* c : {&*tag, &*rpb}) {
      EXPECT_NEAR(c->line_off, w.line_off, 1e-6);
      EXPECT_NEAR(c->samp_off, w.samp_off, 1e-6);
      EXPECT_NEAR(c->lat_off, w.lat_off, 1e-9);
      EXPECT_NEAR(c->lon_off, w.lon_off, 1e-9);
      EXPECT_NEAR(c->height_off, w.height_off, 1e-6);
      EXPECT_NEAR(c->line_scale, w.line_scale, 1e-6);
      EXPECT_NEAR(c->samp_scale, w.samp_scale, 1e-6);
      EXPECT_NEAR(c->lat_scale, w.lat_scale, 1e-9);
      EXPECT_NEAR(c->lon_scale, w.lon_scale, 1e-9);
      EXPECT_NEAR(c->height_scale, w.height_scale, 1e-6);
      for (int i = 0; i < 20; ++i) {
        const double tol = 1e-9 * std::max(1.0, std::abs(w.line_num[i]));
        EXPECT_NEAR(c->line_num[i], w.line_num[i], tol);
        EXPECT_NEAR(c->line_den[i], w.line_den[i], 1e-9 * std::max(1.0, std::abs(w.line_den[i])));
        EXPECT_NEAR(c->samp_num[i], w.samp_num[i], 1e-9 * std::max(1.0, std::abs(w.samp_num[i])));
        EXPECT_NEAR(c->samp_den[i], w.samp_den[i], 1e-9 * std::max(1.0, std::abs(w.samp_den[i])));
      }
    }
    // The .IMD through GDAL's DigitalGlobe metadata reader.
    const auto imd = ds->metadata("IMD");
    ASSERT_FALSE(imd.empty()) << "GDAL found no IMD for " << v.name;
    auto num = [&](const std::string& key) {
      auto it = imd.find(key);
      EXPECT_NE(it, imd.end()) << key;
      return it == imd.end() ? -999.0 : std::stod(it->second);
    };
    EXPECT_NEAR(num("IMAGE_1.meanSunAz"), v.sun_azimuth_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanSunEl"), v.sun_elevation_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanSatAz"), v.sat_azimuth_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanSatEl"), v.sat_elevation_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanOffNadirViewAngle"), v.off_nadir_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanInTrackViewAngle"), v.in_track_deg, 0.051);
    EXPECT_NEAR(num("IMAGE_1.meanCrossTrackViewAngle"), v.cross_track_deg, 0.051);
    EXPECT_EQ(num("numRows"), static_cast<double>(v.height));
    EXPECT_EQ(num("numColumns"), static_cast<double>(v.width));
    EXPECT_EQ(imd.at("IMAGE_1.firstLineTime"), IsoTime(v.unix_time));
    const auto imagery = ds->metadata("IMAGERY");
    ASSERT_TRUE(imagery.count("ACQUISITIONDATETIME")) << "IMAGERY domain missing";
    std::string iso = IsoTime(v.unix_time).substr(0, 19);
    iso[10] = ' ';  // GDAL reports "YYYY-MM-DD HH:MM:SS"
    EXPECT_EQ(imagery.at("ACQUISITIONDATETIME").substr(0, 19), iso);
    EXPECT_EQ(imagery.at("SATELLITEID"), v.altitude_m < 700000 ? "WV03" : "WV02");
    // scene.json records the same truth.
    const auto& jv = scene["views"][k];
    EXPECT_EQ(jv["name"], v.name);
    EXPECT_DOUBLE_EQ(jv["bias"]["col_px"].get<double>(), v.bias_col);
    EXPECT_DOUBLE_EQ(jv["bias"]["row_px"].get<double>(), v.bias_row);
    EXPECT_DOUBLE_EQ(jv["sun"]["elevation_deg"].get<double>(), v.sun_elevation_deg);
    EXPECT_DOUBLE_EQ(jv["rpc_fit"]["check_max_px"].get<double>(), v.check_max_px);
    EXPECT_DOUBLE_EQ(jv["rpc_written"]["samp_off"].get<double>(), v.rpc_written.samp_off);
  }
}

TEST_F(TinyScene, SameSeedSameBytesWhateverTheThreadCount) {
  std::vector<std::string> files = {"truth_dsm.tif", "truth_sample.tif", "scene.json"};
  for (const ViewPlan& v : plan_->views) {
    files.push_back(v.name + ".tif");
    files.push_back(v.name + ".RPB");
    files.push_back(v.name + ".IMD");
  }
  for (const std::string& f : files) {
    const std::string a = ReadAll((*dir1_) / f), b = ReadAll((*dir2_) / f);
    EXPECT_FALSE(a.empty()) << f;
    EXPECT_TRUE(a == b) << f << " differs between 1 and 2 threads";
  }
  // ... and another seed gives another scene.
  Result<ScenePlan> other = PlanScene(Tiny("/tmp/unused", 1, 8));
  ASSERT_TRUE(other.ok());
  const core::Raster<uint16_t> a = RenderViewWindow(*plan_, 0, {0, 0, 64, 64});
  const core::Raster<uint16_t> b = RenderViewWindow(*other, 0, {0, 0, 64, 64});
  EXPECT_NE(a.values(), b.values());
}

TEST_F(TinyScene, TruthDsmAndSample) {
  Result<core::Dataset> dsm = core::Dataset::Open(Path("truth_dsm.tif"));
  Result<core::Dataset> sample = core::Dataset::Open(Path("truth_sample.tif"));
  ASSERT_TRUE(dsm.ok() && sample.ok());
  EXPECT_EQ(dsm->data_type(), "Float32");
  EXPECT_EQ(dsm->epsg(), 32611);
  EXPECT_EQ(sample->epsg(), 32611);
  EXPECT_DOUBLE_EQ(dsm->geotransform().PixelSizeX(), 0.5);
  EXPECT_DOUBLE_EQ(dsm->geotransform().PixelSizeY(), 0.5);
  const core::Raster<float> all = dsm->ReadFloat(dsm->full_window());
  // The sample patch is the truth itself, at the place its georeferencing says.
  const core::GeoTransform sg = sample->geotransform();
  double col, row;
  dsm->geotransform().GeoToPixel(sg.c[0], sg.c[3], col, row);
  EXPECT_EQ(col, static_cast<double>(plan_->sample_window.x0));
  EXPECT_EQ(row, static_cast<double>(plan_->sample_window.y0));
  const core::Raster<float> s = sample->ReadFloat(sample->full_window());
  ASSERT_EQ(s.width(), plan_->sample_window.width);
  for (int64_t y = 0; y < s.height(); ++y)
    for (int64_t x = 0; x < s.width(); ++x)
      ASSERT_EQ(s(x, y), all(x + plan_->sample_window.x0, y + plan_->sample_window.y0));
  // Relief: buildings and trees stand several metres above a sloping terrain; the patch holds
  // buildings.
  SurfaceEvaluator ev(plan_->surface);
  int64_t raised = 0, sample_raised = 0;
  for (int64_t y = 0; y < all.height(); ++y)
    for (int64_t x = 0; x < all.width(); ++x) {
      const double e = plan_->truth_x_min + (x + 0.5) * 0.5,
                   n = plan_->truth_y_max - (y + 0.5) * 0.5;
      const bool up = all(x, y) - ev.Terrain(e, n) > 2.5;
      raised += up;
      sample_raised += up && plan_->sample_window.Contains(x, y);
    }
  EXPECT_GT(raised, all.size() / 10);
  EXPECT_GT(sample_raised, plan_->sample_window.area() / 10);
}

// Ground patches around truth points seen (unoccluded) in two views: resampled through the
// written RPC minus the recorded bias they correlate; through the biased RPC they do not.
TEST_F(TinyScene, PatchesCorrelateWhereTheTruthSaysTheyAre) {
  Result<core::Dataset> dsm_ds = core::Dataset::Open(Path("truth_dsm.tif"));
  ASSERT_TRUE(dsm_ds.ok());
  const core::Raster<float> dsm = dsm_ds->ReadFloat(dsm_ds->full_window());
  const core::GeoTransform gt = dsm_ds->geotransform();
  auto height_at = [&](double e, double n) {
    double c, r;
    gt.GeoToPixel(e, n, c, r);
    c = std::clamp(c - 0.5, 0.0, dsm.width() - 1.001);
    r = std::clamp(r - 0.5, 0.0, dsm.height() - 1.001);
    const auto i = static_cast<int64_t>(c), j = static_cast<int64_t>(r);
    const double a = c - i, b = r - j;
    return (1 - b) * ((1 - a) * dsm(i, j) + a * dsm(i + 1, j)) +
           b * ((1 - a) * dsm(i, j + 1) + a * dsm(i + 1, j + 1));
  };
  UtmTransform utm(plan_->epsg);
  struct View {
    core::RpcCamera truth, biased;
    core::Raster<float> img;
    Eigen::Vector3d dir;  // toward the satellite, ENU
  };
  std::vector<View> views;
  for (const ViewPlan& v : plan_->views) {
    core::RpcCamera cam = *core::LoadRpcCamera(Path(v.name + ".tif"));
    core::RpcCamera truth = cam;
    truth.set_correction(core::ImageCorrection::Shift(-v.bias_col, -v.bias_row));
    Result<core::Dataset> ds = core::Dataset::Open(Path(v.name + ".tif"));
    views.push_back(
        {truth, cam, ds->ReadFloat(ds->full_window()),
         truth.ViewingDirection(plan_->centre.lon, plan_->centre.lat, plan_->centre.h)});
  }
  auto visible = [&](double e, double n, double h, const Eigen::Vector3d& d) {
    const double horiz = std::hypot(d.x(), d.y());
    if (horiz < 1e-6) return true;
    for (double s = 0.25; s < 80; s += 0.25) {
      const double hh = h + s * d.z() / horiz;
      if (hh > plan_->h_max) return true;
      if (height_at(e + s * d.x() / horiz, n + s * d.y() / horiz) > hh + 0.2) return false;
    }
    return true;
  };
  auto sample = [](const core::Raster<float>& img, const Eigen::Vector2d& p) {
    const double c = p.x() - 0.5, r = p.y() - 0.5;
    const auto i = static_cast<int64_t>(std::floor(c)), j = static_cast<int64_t>(std::floor(r));
    if (i < 0 || j < 0 || i + 1 >= img.width() || j + 1 >= img.height()) return -1.0;
    const double a = c - i, b = r - j;
    return (1 - b) * ((1 - a) * img(i, j) + a * img(i + 1, j)) +
           b * ((1 - a) * img(i, j + 1) + a * img(i + 1, j + 1));
  };
  auto ncc = [](const std::vector<double>& a, const std::vector<double>& b) {
    double ma = 0, mb = 0;
    for (size_t i = 0; i < a.size(); ++i) ma += a[i], mb += b[i];
    ma /= a.size();
    mb /= b.size();
    double sab = 0, saa = 0, sbb = 0;
    for (size_t i = 0; i < a.size(); ++i) {
      sab += (a[i] - ma) * (b[i] - mb);
      saa += (a[i] - ma) * (a[i] - ma);
      sbb += (b[i] - mb) * (b[i] - mb);
    }
    return sab / std::sqrt(saa * sbb + 1e-12);
  };
  std::vector<double> good, biased, occluded;
  const int half = 6;  // 13 x 13 samples at 0.5 m
  for (size_t va = 0; va < views.size(); ++va)
    for (size_t vb = va + 1; vb < views.size(); ++vb)
      for (int64_t py = 20; py < dsm.height() - 20; py += 9)
        for (int64_t px = 20; px < dsm.width() - 20; px += 9) {
          std::vector<double> a, b, ab, bb;
          bool ok = true;
          int hidden = 0;  // samples hidden in exactly one of the two views
          for (int dy = -half; dy <= half && ok; ++dy)
            for (int dx = -half; dx <= half && ok; ++dx) {
              double e, n;
              gt.PixelToGeo(px + dx + 0.5, py + dy + 0.5, e, n);
              const double h = dsm(px + dx, py + dy);
              const bool va_sees = visible(e, n, h, views[va].dir);
              const bool vb_sees = visible(e, n, h, views[vb].dir);
              if (!va_sees && !vb_sees) ok = false;
              hidden += va_sees != vb_sees;
              const Eigen::Vector2d ll = utm.ToLonLat(e, n);
              const double s1 = sample(views[va].img, views[va].truth.Project(ll.x(), ll.y(), h));
              const double s2 = sample(views[vb].img, views[vb].truth.Project(ll.x(), ll.y(), h));
              const double s3 = sample(views[va].img, views[va].biased.Project(ll.x(), ll.y(), h));
              const double s4 = sample(views[vb].img, views[vb].biased.Project(ll.x(), ll.y(), h));
              if (s1 < 0 || s2 < 0 || s3 < 0 || s4 < 0) ok = false;
              a.push_back(s1);
              b.push_back(s2);
              ab.push_back(s3);
              bb.push_back(s4);
            }
          if (!ok) continue;
          if (hidden > 0) {
            // Mostly hidden behind something in one view: the other view shows the occluder.
            if (hidden > static_cast<int>(a.size()) / 3) occluded.push_back(ncc(a, b));
            continue;
          }
          good.push_back(ncc(a, b));
          biased.push_back(ncc(ab, bb));
        }
  ASSERT_GT(good.size(), 100u);
  auto median = [](std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  const double above = std::count_if(good.begin(), good.end(), [](double x) { return x > 0.8; }) /
                       static_cast<double>(good.size());
  ASSERT_GT(occluded.size(), 15u);
  std::printf(
      "patches %zu: median NCC %.3f (%.1f%% > 0.8); through the biased RPC %.3f; %zu patches "
      "hidden in one view: %.3f\n",
      good.size(), median(good), 100 * above, median(biased), occluded.size(), median(occluded));
  EXPECT_GT(median(good), 0.9);
  EXPECT_GT(above, 0.8);
  EXPECT_LT(median(biased), 0.6);
  // Occlusion is rendered: where the truth says one view is blocked, the patches disagree.
  EXPECT_LT(median(occluded), 0.6);
}

}  // namespace
}  // namespace sat2dsm::simulation

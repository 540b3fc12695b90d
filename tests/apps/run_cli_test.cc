// sat2dsm run on a simulated scene whose RPCs carry pointing biases (200 m, 4 views, seed 2, as
// the README's main job): the whole pipeline against the simulator's truth, adaptive against
// median fusion, the learned ranking against the heuristic one, the outputs and their grid, the
// same result on 1 and 2 threads, the errors that must come before any output, and report.html
// rendered by a real browser.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/evaluate.h"
#include "stages/fusion/fusion.h"
#include "tests/apps/browser.h"
#include "tests/apps/run_scene.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

namespace fs = std::filesystem;

using Scene = testing::RunScene;
using testing::Seed2;

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

// The accuracy of DIR/dsm.tif against the truth by the evaluation (least-squares alignment, 6 m
// blunder threshold), as the seed evaluates.
evaluation::ErrorStats Accuracy(const std::string& dsm, const std::string& truth) {
  return std::move(evaluation::Evaluate(evaluation::LoadDem(dsm).value(),
                                        evaluation::LoadDem(truth).value(),
                                        evaluation::EvaluateOptions{}))
      .value()
      .accuracy.all;
}

std::string RunArgs(const Scene& s, const std::string& out, const std::string& extra) {
  return "run " + s.images() + "--out " + out + " --resolution 0.5 --lidar-sample " +
         s.path("truth_sample.tif") + " --no-progress --memory-budget 1G " + extra;
}

TEST(RunCli, SimulatedSceneAgainstTheTruth) {
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string ada = out / "adaptive", med = out / "median", heu = out / "heuristic";
  testing::CommandResult r = testing::RunCli(RunArgs(s, ada, "--truth " + s.path("truth_dsm.tif")));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("2 pairs fused (img_02-img_03, img_02-img_04) by the adaptive median"),
            std::string::npos)
      << r.out;
  EXPECT_NE(r.out.find("against " + s.path("truth_dsm.tif") + " after a ("), std::string::npos);
  r = testing::RunCli(RunArgs(s, med, "--fusion median"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  r = testing::RunCli(RunArgs(s, heu, "--ranking heuristic"));
  ASSERT_EQ(r.exit_code, 0) << r.out;

  // Outputs: every product, the corrected RPCs of the oriented views, the effective config.
  for (const std::string f :
       {"dsm.tif", "count.tif", "ortho.tif", "pairs.json", "report.json", "config.yaml",
        "rpc/orientation.json", "rpc/img_02.RPB", "rpc/img_03.RPB", "rpc/img_04.RPB"})
    EXPECT_TRUE(fs::exists(ada + "/" + f)) << f;
  EXPECT_FALSE(fs::exists(ada + "/work"));   // the sample DSMs are not kept
  EXPECT_FALSE(fs::exists(ada + "/pairs"));  // nor the pair DSMs (--keep-pair-dsms)
  // The grid is exactly the AOI from its origin at 0.5 m.
  const nlohmann::json rep = ReadJson(ada + "/report.json");
  const nlohmann::json& aoi = rep["plan"]["aoi"];
  const core::Dataset d = core::Dataset::Open(ada + "/dsm.tif").value();
  EXPECT_EQ(d.width(), std::llround((aoi["xmax"].get<double>() - aoi["xmin"].get<double>()) / 0.5));
  EXPECT_EQ(d.height(),
            std::llround((aoi["ymax"].get<double>() - aoi["ymin"].get<double>()) / 0.5));
  // Every candidate pair is listed with its figures; the two in the 10-30 degree range are used.
  const nlohmann::json pairs = ReadJson(ada + "/pairs.json");
  ASSERT_EQ(pairs["pairs"].size(), 6u);
  int used = 0;
  for (const auto& p : pairs["pairs"]) {
    used += p["used"].get<bool>() ? 1 : 0;
    EXPECT_EQ(p["used"].get<bool>(), p["in_angle_range"].get<bool>());
    if (p["used"].get<bool>()) EXPECT_TRUE(p["sample_rmse_m"].is_number());
  }
  EXPECT_EQ(used, 2);
  // The heights come from the tie points, not the RPCs' +-500 m validity.
  const double hmin = rep["plan"]["heights"]["min_m"], hmax = rep["plan"]["heights"]["max_m"];
  EXPECT_EQ(rep["plan"]["heights"]["source"], "tie points");
  EXPECT_LT(hmax - hmin, 100);
  EXPECT_GT(hmin, 250);
  EXPECT_LT(hmax, 360);
  EXPECT_TRUE(rep["accuracy"].is_object());

  const evaluation::ErrorStats a = Accuracy(ada + "/dsm.tif", s.path("truth_dsm.tif"));
  const evaluation::ErrorStats m = Accuracy(med + "/dsm.tif", s.path("truth_dsm.tif"));
  const evaluation::ErrorStats h = Accuracy(heu + "/dsm.tif", s.path("truth_dsm.tif"));
  std::printf(
      "adaptive: rmse %.3f nmad %.3f <1m %.1f%%; median: rmse %.3f nmad %.3f <1m %.1f%%; "
      "heuristic ranking: rmse %.3f\n",
      a.rmse, a.nmad, 100 * a.completeness_1, m.rmse, m.nmad, 100 * m.completeness_1, h.rmse);
  // Measured: adaptive rmse 0.915 m, nmad 0.213 m, 80.9% within 1 m; median 0.926 / 0.342 m,
  // 79.7% (with the guide as sampled, fusion.guide_sigma 0: 0.915 / 0.227 m / 80.7%; before the
  // equiangular sub-pixel fit: 0.906 / 0.296 m / 80.7% and 0.905 / 0.361 m /
  // 79.9%; before the raised-cell rule and the step guard: 1.029 / 0.298 m / 81.6% and 0.991 /
  // 0.354 m / 80.8%; adaptive before the fill was decided on the median surface: 1.041 / 0.296 m
  // / 81.9%;
  // with the fill across steps, fusion.fill_max_step_m 0: 1.161 / 0.316 m / 82.1% and
  // 1.129 / 0.361 m / 81.2%; before run's confidence filter near steps: 1.433 / 0.329 m /
  // 84.0% and 1.445 / 0.381 m / 82.8%). Margins: 0.085 m on the RMSE, 0.04 m on the NMAD, 2
  // points.
  EXPECT_LT(a.rmse, 1.0);
  EXPECT_LT(a.nmad, 0.25);
  EXPECT_GT(a.completeness_1, 0.789);
  EXPECT_LT(a.nmad, m.nmad - 0.09);  // the adaptive median's smoothness: measured 0.129 m lower
  // In RMSE the adaptive median is 0.011 m below the median on this 2-pair scene (0.001 m above
  // with the parabola fit, 0.038 m above before the step guard; where two values meet, the
  // median is their mean). Margin 0.016 m: the asan preset's build moves these figures by about
  // 0.015 m.
  EXPECT_LT(a.rmse, m.rmse + 0.005);
  EXPECT_GE(a.completeness_1, m.completeness_1);
  EXPECT_LE(a.rmse, h.rmse + 0.01);  // learned no worse than heuristic
}

// Heights of `dsm` minus `ref` at the cells of `ref`'s grid where both have one (the DSM resampled
// onto that grid: on the same grid or one offset by whole cells, nothing is interpolated).
std::vector<float> HeightDifferences(const std::string& dsm, const std::string& ref) {
  const evaluation::DemGrid r = evaluation::LoadDem(ref).value();
  const evaluation::DemGrid d =
      evaluation::ResampleOnto(evaluation::LoadDem(dsm).value(), r).value();
  std::vector<float> dh;
  for (size_t i = 0; i < r.z.size(); ++i)
    if (std::isfinite(d.z.data()[i]) && std::isfinite(r.z.data()[i]))
      dh.push_back(d.z.data()[i] - r.z.data()[i]);
  return dh;
}

// Issue 15 step 2: the median height difference of each pair DSM of a run (DIR/pairs/) to `ref`;
// returns max - min of those offsets (metres) and prints them.
double PairOffsetSpread(const std::string& run_dir, const std::string& ref) {
  std::vector<float> offsets;
  for (const auto& e : fs::directory_iterator(run_dir + "/pairs")) {
    if (e.path().extension() != ".tif") continue;
    std::vector<float> dh = HeightDifferences(e.path().string(), ref);
    offsets.push_back(stages::fusion::MedianOf(dh));
    std::printf("%s: median %+.3f m over %zu cells\n", e.path().filename().c_str(), offsets.back(),
                dh.size());
  }
  EXPECT_GE(offsets.size(), 3u) << run_dir;
  if (offsets.empty()) return 1e9;
  return *std::max_element(offsets.begin(), offsets.end()) -
         *std::min_element(offsets.begin(), offsets.end());
}

TEST(RunCli, PairDsmsShareOneVerticalOffsetToTheTruth) {
  // The README's scene has 2 pairs at 10-30 degrees; at 15-60 degrees 4 (18.2, 18.9, 50.2 and
  // 58.1 deg; the 3.5 deg pair, whose DSM has 1.9 m of NMAD, stays out).
  const Scene& s = Seed2();
  testing::TempDir out;
  const testing::CommandResult r = testing::RunCli(
      RunArgs(s, out / "run", "--angle-range 15 60 --pairs 4 --keep-pair-dsms --threads 2"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const double spread = PairOffsetSpread(out / "run", s.path("truth_dsm.tif"));
  std::printf("spread of the pair DSMs' offsets to the truth: %.3f m\n", spread);
  // Issue 15's bound. Measured: -0.086 / -0.064 / -0.021 / -0.054 m (img_01-img_02,
  // img_01-img_03, img_02-img_03, img_02-img_04), spread 0.065 m: met, with 0.035 m to spare
  // (0.082 m before run's confidence filter near steps).
  EXPECT_LE(spread, 0.1);
}

// --reference-dsm (here the simulator's truth, no sample): the pair DSMs over its registration
// window, fused and registered to it cell by cell, as the sample's. The tie points' registration
// alone refused this scene (940 tie points over the truth leave 1.2 m of standard error east).
TEST(RunCli, AReferenceDsmRegistersTheDsmsOverItsWindow) {
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string truth = s.path("truth_dsm.tif");
  auto run = [&](const std::string& dir, const std::string& extra) {
    const testing::CommandResult r = testing::RunCli("run " + s.images() + "--out " + dir +
                                                     " --resolution 0.5 --reference-dsm " + truth +
                                                     " --no-progress --memory-budget 1G " + extra);
    EXPECT_EQ(r.exit_code, 0) << r.out;
    EXPECT_NE(r.out.find("registration (dsm) to " + dir + "/work/reference_window.tif"),
              std::string::npos)
        << r.out;
    return ReadJson(dir + "/rpc/orientation.json")["registration"];
  };
  // The truth's extent (inside the AOI): the window under the 400 m default; 100 m: its centre.
  const core::Dataset t = core::Dataset::Open(truth).value();
  const core::GeoTransform g = t.geotransform();
  double x0, y0, x1, y1;
  g.PixelToGeo(0, static_cast<double>(t.height()), x0, y0);
  g.PixelToGeo(static_cast<double>(t.width()), 0, x1, y1);
  const double cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const std::string whole = out / "whole", part = out / "part";
  const nlohmann::json a = run(whole, "");
  const nlohmann::json b = run(part, "--set registration.window_m=100");
  const nlohmann::json wa = ReadJson(whole + "/report.json")["plan"]["registration_extent"];
  const nlohmann::json wb = ReadJson(part + "/report.json")["plan"]["registration_extent"];
  EXPECT_EQ(wa, nlohmann::json({{"xmin", x0}, {"ymin", y0}, {"xmax", x1}, {"ymax", y1}}));
  EXPECT_EQ(wb, nlohmann::json(
                    {{"xmin", cx - 50}, {"ymin", cy - 50}, {"xmax", cx + 50}, {"ymax", cy + 50}}));
  EXPECT_EQ(a["method"], "dsm");
  // The two windows agree on the shift. Measured: east -1.053 / -1.076 m, north -2.240 /
  // -2.174 m, up 5.290 / 5.271 m: 0.07 m apart horizontally.
  const std::vector<double> ea = a["shift_enu_m"], eb = b["shift_enu_m"];
  EXPECT_LT(std::hypot(ea[0] - eb[0], ea[1] - eb[1]), 0.15);
  EXPECT_LT(std::abs(ea[2] - eb[2]), 0.1);
  // Against the truth. Measured: RMSE 0.910 / 0.900 m, within 1 m 81.25 / 81.02% (the sample's
  // registration, the README's job: 0.915 m, 80.9%). Margins about 5% and 1 point.
  for (const std::string& dir : {whole, part}) {
    const evaluation::ErrorStats e = Accuracy(dir + "/dsm.tif", truth);
    std::printf("%s: rmse %.3f m, within 1 m %.2f%%\n", dir.c_str(), e.rmse,
                100 * e.completeness_1);
    EXPECT_LT(e.rmse, 0.95) << dir;
    EXPECT_GT(e.completeness_1, 0.80) << dir;
  }
}

// The real Pleiades triplet (Provence) through `run` over the peer's DSM's extent and grid, all
// three pairs (6.4, 6.5 and 12.8 deg), registered to the peer's DSM (`--reference-dsm`), against
// the peer (s2p's DSM: 57.96% valid).
TEST(RunCli, PleiadesTripletAgainstThePeer) {
  const std::string dir = testing::DataPath("pleiades-s2p/triplet/");
  const std::string peer = dir + "s2p_dsm.tif";
  SAT2DSM_REQUIRE_FILE(peer);
  testing::TempDir out;
  const std::string run = out / "run";
  const testing::CommandResult r = testing::RunCli(
      "run " + dir + "img_01.tif " + dir + "img_02.tif " + dir + "img_03.tif --out " + run +
      " --aoi-utm 698053.031 4792556.569 698485.531 4792984.069 --epsg 32631 --resolution 0.5 "
      "--angle-range 5 20 --pairs 3 --reference-dsm " +
      peer + " --keep-pair-dsms --threads 2 --no-progress");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // Step 2: one vertical offset for the three pair DSMs. Measured: -0.016 / +0.016 / +0.022 m,
  // spread 0.038 m (0.041 m when the tie points alone registered the reference, 0.044 m in stop
  // 24, 0.054 m before run's confidence filter near steps); the bound.
  const double spread = PairOffsetSpread(run, peer);
  std::printf("spread of the pair DSMs' offsets to the peer: %.3f m\n", spread);
  EXPECT_LE(spread, 0.1);
  // Registered in place: the least-squares shift of the fused DSM onto the peer's is small.
  // Measured 0.041 m; 0.34 m (dy 0.674 px) when the tie points alone registered a reference DSM.
  const evaluation::Alignment fit =
      evaluation::Evaluate(evaluation::LoadDem(run + "/dsm.tif").value(),
                           evaluation::LoadDem(peer).value(), evaluation::EvaluateOptions{})
          .value()
          .alignment;
  std::printf("shift onto the peer: %.3f m\n", std::hypot(fit.shift.x, fit.shift.y));
  EXPECT_LT(std::hypot(fit.shift.x, fit.shift.y), 0.1);
  // The fused DSM: median |difference| on the common cells and the valid fractions.
  std::vector<float> dh = HeightDifferences(run + "/dsm.tif", peer);
  for (float& v : dh) v = std::fabs(v);
  const double median_abs = stages::fusion::MedianOf(dh);
  auto valid = [](const std::string& path) {
    const core::Dataset d = core::Dataset::Open(path).value();
    const core::Raster<float> z = d.ReadFloat(d.full_window(), 1, std::nanf(""));
    return static_cast<double>(std::count_if(z.values().begin(), z.values().end(),
                                             [](float v) { return std::isfinite(v); })) /
           static_cast<double>(z.size());
  };
  const double ours = valid(run + "/dsm.tif"), theirs = valid(peer);
  std::printf("median |ours - peer| %.3f m over %zu cells; valid %.2f%% (peer %.2f%%)\n",
              median_abs, dh.size(), 100 * ours, 100 * theirs);
  // Measured: 0.297 m, issue 15's 0.3 m met on dev-epyc-2c with 0.003 m to spare (0.320 m with
  // the guide as sampled, fusion.guide_sigma 0; 0.326 m when the tie points alone registered the
  // reference; 0.352 m with the parabola sub-pixel fit, 0.350 m without the step guard, 0.357 m
  // without the raised-cell rule too, 0.358 m before the fill was decided on the median surface,
  // 0.360 m when the fill bridged steps; 0.616 m unregistered). The bound leaves 0.013 m (4%) for
  // another CPU's float contraction (-march=native), which moves these figures by about 0.01 m.
  // Valid 89.07% against 57.96%: met (89.13% before; 89.52% with the parabola; 96.74% without
  // the raised-cell rule, which turns 7.2% of the cells into no data: raised cells one pair alone
  // saw; 99.19% when the fill bridged steps). Margin 1 point.
  EXPECT_LT(median_abs, 0.31);
  EXPECT_GE(ours, theirs);
  EXPECT_GT(ours, 0.881);
}

TEST(RunCli, OneAndTwoThreadsGiveTheSameDsm) {
  const Scene& s = Seed2();
  testing::TempDir out;
  std::vector<std::string> sums;
  for (const std::string t : {"1", "2"}) {
    const testing::CommandResult r = testing::RunCli(RunArgs(s, out / t, "--threads " + t));
    ASSERT_EQ(r.exit_code, 0) << r.out;
    const core::Dataset d = core::Dataset::Open(out / (t + "/dsm.tif")).value();
    const core::Dataset c = core::Dataset::Open(out / (t + "/count.tif")).value();
    const core::Raster<float> z = d.ReadFloat(d.full_window(), 1, -1e9f);
    const core::Raster<float> k = c.ReadFloat(c.full_window(), 1, -1e9f);
    std::string bytes(reinterpret_cast<const char*>(z.data()), z.bytes());
    bytes.append(reinterpret_cast<const char*>(k.data()), k.bytes());
    sums.push_back(bytes);
  }
  EXPECT_TRUE(sums[0] == sums[1]);
}

TEST(RunCli, AGivenAoiGetsTheHeightsOfItsTiePoints) {
  // A 50 m AOI in a corner of the 200 m scene: its height range comes from the tie points over
  // it and 50 m around it (measured 176 of the scene's 1227), and still holds the truth's heights
  // there (the simulator's truth DSM, 1st-99th percentile: an independent figure). This scene's
  // relief is the same everywhere (both ranges about [269, 334] m); where it is not, the range
  // narrows (bench/RESULTS.md: a 1 km² AOI of the 13.5 km² region1 scene, [278, 362] m against
  // [255, 404] m).
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::array<double, 4> aoi = {361870, 3796300, 361920, 3796350};
  const std::string common = "run " + s.images() + "--resolution 0.5 --ranking heuristic " +
                             "--no-progress --memory-budget 1G --out ";
  testing::CommandResult r = testing::RunCli(common + out / "all");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  r = testing::RunCli(
      common + out / "aoi" +
      fmt::format(" --aoi-utm {} {} {} {} --epsg 32611", aoi[0], aoi[1], aoi[2], aoi[3]));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json all = ReadJson(out / "all/report.json")["plan"]["heights"];
  const nlohmann::json part = ReadJson(out / "aoi/report.json")["plan"]["heights"];
  std::printf(
      "heights: whole scene [%.1f, %.1f] m from %d tie points, AOI [%.1f, %.1f] m from %d\n",
      all["min_m"].get<double>(), all["max_m"].get<double>(), all["tie_points"].get<int>(),
      part["min_m"].get<double>(), part["max_m"].get<double>(), part["tie_points"].get<int>());
  EXPECT_EQ(all["source"], "tie points");
  EXPECT_EQ(part["source"], "tie points over the AOI");
  EXPECT_GE(part["tie_points"].get<int>(), 100);
  EXPECT_LT(part["tie_points"].get<int>(), all["tie_points"].get<int>());
  const core::Dataset t = core::Dataset::Open(s.path("truth_dsm.tif")).value();
  const core::Raster<float> z = t.ReadFloat(t.full_window(), 1);
  std::vector<float> h;
  for (int64_t y = 0; y < z.height(); ++y)
    for (int64_t x = 0; x < z.width(); ++x) {
      double gx = 0, gy = 0;
      t.geotransform().PixelToGeo(x + 0.5, y + 0.5, gx, gy);
      if (gx >= aoi[0] && gx <= aoi[2] && gy >= aoi[1] && gy <= aoi[3] && std::isfinite(z(x, y)))
        h.push_back(z(x, y));
    }
  ASSERT_GT(h.size(), 3000u);
  std::sort(h.begin(), h.end());
  EXPECT_LE(part["min_m"].get<double>(), h[h.size() / 100]);
  EXPECT_GE(part["max_m"].get<double>(), h[h.size() - 1 - h.size() / 100]);
}

TEST(RunCli, BadInputIsRefusedBeforeAnyOutput) {
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string dir = out / "never";
  auto refused = [&](const std::string& args, const std::string& message) {
    const testing::CommandResult r = testing::RunCli(args);
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_NE(r.out.find("error: " + message), std::string::npos) << r.out;
    EXPECT_FALSE(fs::exists(dir)) << args;
  };
  {
    std::ofstream f(out / "bad.yaml");
    f << "fusion:\n  gama: 0.4\n";
  }
  refused("run " + s.images() + "--out " + dir + " --config " + out / "bad.yaml",
          out / "bad.yaml" +
              ": unknown key 'fusion.gama' (see `sat2dsm run --help-config` for the keys)");
  refused("run " + s.images() + "--out " + dir + " --set pairs.count=many",
          "--set pairs.count: expected an integer, got 'many'");
  refused("run " + s.images() + "--out " + dir + " --set matching.census_width=11",
          "matching: sgm options: census window 11x7 must have between 8 and 64 neighbours");
  refused("run " + s.images() + "--out " + dir + " --set matching.census_height=4",
          "--set matching.census_height: must be odd and >= 1");
  refused("run " + s.images() + "--out " + dir + " --set orientation.windows=100",
          "--set orientation.windows: must be in [1, 64]");
  refused("run " + s.images() + "--out " + dir + " --set orientation.max_features=8",
          "--set orientation.max_features: must be 16 or more");
  refused("run " + s.images() + "--out " + dir + " --set matching.subpixel_fit=cubic",
          "--set matching.subpixel_fit: 'cubic' is not one of equiangular parabola");
  refused("run " + s.path("img_02.tif") + " --out " + dir,
          "run: 1 image(s) given; a DSM needs at least 2 images with RPCs");
  refused("run " + s.images() + "--out " + dir + " --angle-range 70 89",
          "pair selection: no pair's intersection angle is within --angle-range 70-89 deg "
          "(angles found, deg: ");
  refused("run " + s.images() + "--out " + dir +
              " --aoi-utm 361870 3796300 361920 3796350 --epsg 32611 --lidar-sample " +
              s.path("truth_sample.tif"),
          "--lidar-sample " + s.path("truth_sample.tif") + ": its extent");
  refused("run " + s.images() + "--out " + dir +
              " --aoi-utm 361870 3796300 361920 3796350 --epsg 32611 --reference-dsm " +
              s.path("truth_sample.tif"),
          "--reference-dsm " + s.path("truth_sample.tif") + ": its extent");
  // An image without an RPC (the truth DSM is a GeoTIFF without one).
  refused("run " + s.path("img_02.tif") + " " + s.path("truth_dsm.tif") + " --out " + dir,
          s.path("truth_dsm.tif"));
  // Images far apart: none covers another's area.
  refused("run " + s.images() + "--out " + dir +
              " --aoi-utm 300000 3700000 300200 3700200 --epsg 32611",
          "run: 0 of the 4 images cover the AOI");
}

// Two processes writing into one --out DIR would remove and overwrite each other's files (seen:
// the second run's start removed the first's DSM, which then failed in its orthophoto with "the
// DEM has no valid height"). While another process holds DIR's lock, `run` and `experiment`
// stop with the reason before touching DIR (the release: FileIo.FolderLockAdmitsOneHolderAtATime).
TEST(RunCli, ASecondRunIntoABusyFolderIsRefusedAndTouchesNothing) {
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string dir = out / "busy";
  fs::create_directories(dir);
  {
    std::ofstream f(dir + "/dsm.tif");
    f << "the first run's product";
  }
  const std::string busy = "error: " + dir +
                           ": another sat2dsm process is writing into this folder (it holds the "
                           "folder's lock); wait for it to finish or choose another --out";
  {
    // This test process stands in for the first run: the lock is the kernel's, per open folder.
    const core::Result<core::FolderLock> first = core::FolderLock::Acquire(dir);
    ASSERT_TRUE(first.ok()) << first.status().message();
    const testing::CommandResult r = testing::RunCli(RunArgs(s, dir, ""));
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_NE(r.out.find(busy), std::string::npos) << r.out;
    const testing::CommandResult x = testing::RunCli(
        "experiment " + s.images() + "--truth " + s.path("truth_dsm.tif") + " --k 1 --out " + dir);
    EXPECT_EQ(x.exit_code, 1) << x.out;
    EXPECT_NE(x.out.find(busy), std::string::npos) << x.out;
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename());
    EXPECT_EQ(names, std::vector<std::string>{"dsm.tif"});
    std::ifstream f(dir + "/dsm.tif");
    EXPECT_EQ(std::string(std::istreambuf_iterator<char>(f), {}), "the first run's product");
  }
}

TEST(RunCli, ReportHtmlRendersInChromium) {
  if (!fs::exists(testing::kChromium))
    GTEST_SKIP() << testing::kChromium
                 << " is absent (Debian package chromium, .ci/install-deps.sh)";
  // The README's main job: the learned ranking on the sample, the accuracy against the truth.
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string dir = out / "run";
  const testing::CommandResult r =
      testing::RunCli(RunArgs(s, dir, "--truth " + s.path("truth_dsm.tif")));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const std::string html = dir + "/report.html";
  ASSERT_TRUE(fs::exists(html));
  // The histogram counts the cells the run's accuracy compared (its shift applied, no new fit):
  // measured 155136 cells, 951 below -5 m, 2016 above +5 m.
  std::ifstream page(html);
  const std::string text((std::istreambuf_iterator<char>(page)), std::istreambuf_iterator<char>());
  const nlohmann::json rep = ReadJson(dir + "/report.json");
  EXPECT_NE(text.find(std::to_string(rep["accuracy"]["count"].get<int64_t>()) + " cells; "),
            std::string::npos);
  const testing::RenderedPage p = testing::RenderInChromium(html, out.path());
  EXPECT_EQ(p.log.find("Uncaught"), std::string::npos) << p.log;
  EXPECT_EQ(p.log.find(":CONSOLE"), std::string::npos) << p.log;
  EXPECT_EQ(p.log.find("ERR_"), std::string::npos) << p.log;  // a resource that failed to load
  // The DOM the browser built: every section, four decoded pictures, the SVG plots.
  for (const std::string part : {"<h2>Summary</h2>", "<h2>Pictures</h2>", "<h2>Accuracy against",
                                 "<h2>Pairs</h2>", "<h2>Time</h2>", "class=\"pair-used\""})
    EXPECT_NE(p.dom.find(part), std::string::npos) << part;
  // The error map's colour bar, the histogram, the pair graph, 3 time bars.
  EXPECT_EQ(testing::CountOf(p.dom, "<svg"), 6);
  // The screenshot is not blank. Measured: stddev 59.8, 321 colours (a blank page: 0 and 1;
  // text alone: grey shades only). Margins: a third of each.
  ASSERT_TRUE(p.screenshot) << p.log;
  EXPECT_EQ(p.width, 1280);
  EXPECT_GT(p.grey_stddev, 40);
  EXPECT_GT(p.colours, 210u);
}

TEST(RunCli, DefaultsFileIsTheEffectiveDefaultConfig) {
  // configs/run/defaults.yaml is what --print-config prints with no config: a default that
  // changes without the file fails here. The file loads back without a refused key.
  const testing::CommandResult r = testing::RunCli("run --print-config");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  std::ifstream f(testing::SourcePath("configs/run/defaults.yaml"));
  const std::string file((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_EQ(r.out, file);
  const testing::CommandResult back = testing::RunCli(
      "run --print-config --config " + testing::SourcePath("configs/run/defaults.yaml") +
      " --set fusion.gamma=0.25");
  ASSERT_EQ(back.exit_code, 0) << back.out;
  EXPECT_NE(back.out.find("  gamma: 0.25\n"), std::string::npos) << back.out;
}

TEST(RunCli, ReadmeKeyTableIsTheHelpConfig) {
  // The README's table of run keys carries --help-config's key, type and default columns, row
  // for row and in its order (the README may add notes to a description, nothing else): a key
  // or a default that changes without the README fails here.
  const testing::CommandResult r = testing::RunCli("run --help-config");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  auto columns = [](const std::string& row) {  // "| key | type | default |" of a table row
    size_t bar = 0;
    for (int k = 0; k < 3 && bar != std::string::npos; ++k) bar = row.find('|', bar + 1);
    return bar == std::string::npos ? row : row.substr(0, bar + 1);
  };
  std::vector<std::string> help, readme;
  std::istringstream hs(r.out);
  for (std::string line; std::getline(hs, line);)
    if (line.rfind("| `", 0) == 0) help.push_back(columns(line));
  ASSERT_GT(help.size(), 40u);
  std::ifstream f(testing::SourcePath("README.md"));
  bool in_table = false;
  for (std::string line; std::getline(f, line);) {
    if (line.rfind(help.front(), 0) == 0) in_table = true;
    if (in_table && line.rfind("| `", 0) != 0) break;
    if (in_table) readme.push_back(columns(line));
  }
  EXPECT_EQ(readme, help);
}

}  // namespace
}  // namespace sat2dsm

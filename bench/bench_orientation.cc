// Orientation timings: tie points per image pair (SIFT and ORB, default 4 x 4 windows) and the
// bias bundle adjustment (shift and affine) on the real Pleiades pair and triplet, and on a
// simulated 12-view scene with known per-view biases (recovered bias error vs the truth), and
// the descriptor matching (TwoNearestL2 against OpenCV's brute force, its peer).
// Run: build-orient/bin/bench_orientation            (real pair and triplet, then matching)
//      build-orient/bin/bench_orientation sim DIR [PRESET [VIEWS]]
//        (simulated scene, default small with 12 views, seed 1; written into DIR when
//        DIR/scene.json is missing, else the images there are used)
// Plain main; one line per measurement.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <opencv2/features2d.hpp>
#include <optional>
#include <string>
#include <vector>

#include "bench/bench_support.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_io.h"
#include "stages/orientation/bundle_adjustment.h"
#include "stages/orientation/tie_points.h"
#include "stages/orientation/truth_check.h"
#include "stages/simulation/simulate.h"

namespace {

using namespace sat2dsm;
using orientation::FeatureType;

std::string Data(const std::string& rel) {
  const char* env = std::getenv("SAT2DSM_TEST_DATA");
  return (env ? std::string(env) : std::string(SAT2DSM_TEST_DATA_DEFAULT)) + "/" + rel;
}

// Per-view truth of a simulated scene: true cameras and written-RPC biases (pixels).
struct Truth {
  std::vector<core::RpcCamera> cameras;
  std::vector<Eigen::Vector2d> bias_px;
  Eigen::Vector3d centre;  // lon, lat, h
};

void RunScene(const std::string& label, const std::vector<std::string>& paths,
              const std::optional<Truth>& truth = std::nullopt) {
  std::vector<core::Dataset> ds;
  std::vector<core::RpcCamera> cams;
  for (const std::string& p : paths) {
    ds.push_back(core::Dataset::Open(p).value());
    cams.push_back(core::LoadRpcCamera(p).value());
  }
  for (FeatureType f : {FeatureType::kSift, FeatureType::kOrb}) {
    const std::string fname = orientation::FeatureTypeName(f);
    orientation::TiePointOptions o;
    o.feature = f;
    std::vector<orientation::PairTiePoints> pairs;
    double cpu_total = 0, wall_total = 0, cpu_min = 1e300, cpu_max = 0;
    size_t matches_total = 0;
    for (size_t i = 0; i < paths.size(); ++i) {
      for (size_t j = i + 1; j < paths.size(); ++j) {
        const double c0 = bench::ProcessCpuSeconds();
        orientation::PairTiePoints p = orientation::MatchPair(ds[i], cams[i], ds[j], cams[j], o);
        const double cpu = bench::ProcessCpuSeconds() - c0;
        p.image1 = static_cast<int>(i);
        p.image2 = static_cast<int>(j);
        std::printf(
            "%s %s tie points %zu-%zu: %zu matches, %d/%d windows, %d hypotheses, wall "
            "%.2f s, cpu %.2f s\n",
            label.c_str(), fname.c_str(), i, j, p.matches.size(), p.windows_matched, p.windows,
            p.hypotheses_tried, p.seconds, cpu);
        cpu_total += cpu, wall_total += p.seconds, matches_total += p.matches.size();
        cpu_min = std::min(cpu_min, cpu), cpu_max = std::max(cpu_max, cpu);
        pairs.push_back(std::move(p));
      }
    }
    std::printf(
        "%s %s tie points, all %zu pairs: %zu matches, cpu %.2f s (per pair mean %.2f, min "
        "%.2f, max %.2f), wall %.2f s\n",
        label.c_str(), fname.c_str(), pairs.size(), matches_total, cpu_total,
        cpu_total / pairs.size(), cpu_min, cpu_max, wall_total);
    std::vector<orientation::ViewInput> views;
    for (size_t i = 0; i < paths.size(); ++i)
      views.push_back({&cams[i], ds[i].width(), ds[i].height(),
                       std::filesystem::path(paths[i]).stem().string()});
    for (orientation::BiasModel m :
         {orientation::BiasModel::kShift, orientation::BiasModel::kAffine}) {
      orientation::BundleOptions bo;
      bo.model = m;
      const double c0 = bench::ProcessCpuSeconds();
      const orientation::BundleResult r = orientation::AdjustBundle(views, pairs, bo);
      const double cpu = bench::ProcessCpuSeconds() - c0;
      std::printf(
          "%s %s adjustment %s: %d tie points, %d rejected, %d iterations, wall %.3f s, cpu "
          "%.3f s, residual rms %.3f -> %.3f px, median %.3f -> %.3f px; total cpu (tie "
          "points + adjustment) %.2f s\n",
          label.c_str(), fname.c_str(), orientation::Name(m).c_str(), r.tie_points, r.rejected,
          r.iterations, r.seconds, cpu, r.before.rms_px, r.after.rms_px, r.before.median_px,
          r.after.median_px, cpu_total + cpu);
      if (!truth || m != orientation::BiasModel::kShift) continue;
      std::vector<Eigen::Vector2d> corr;
      for (const orientation::ViewResult& v : r.views) corr.push_back(v.correction.b);
      const orientation::BiasTruthCheck c = orientation::CompareWithTrueBiases(
          truth->cameras, truth->bias_px, corr, r.reference, truth->centre);
      double mean = 0;
      for (double e : c.error_px) mean += e / c.error_px.size();
      int excluded = 0;
      for (const orientation::ViewResult& v : r.views) excluded += v.excluded ? 1 : 0;
      std::printf(
          "%s %s relative bias vs truth: worst %.4f px, mean %.4f px over %zu views (%d "
          "excluded; largest relative bias %.3f px, unobservable slide %.3f m removed)\n",
          label.c_str(), fname.c_str(), c.worst_px, mean, c.error_px.size(), excluded,
          c.largest_relative_bias_px, c.slide_m);
    }
  }
}

int RunSimulated(const std::string& dir, const std::string& preset, int views) {
  simulation::SimulationOptions o;
  o.preset = preset;
  o.views = views;
  o.seed = 1;
  o.out_dir = dir;
  core::Result<simulation::ScenePlan> plan = simulation::PlanScene(o);
  if (!plan.ok()) {
    std::fprintf(stderr, "%s\n", plan.message().c_str());
    return 1;
  }
  if (!std::filesystem::exists(std::filesystem::path(dir) / "scene.json")) {
    const double c0 = bench::ProcessCpuSeconds();
    simulation::WriteScene(*plan).ThrowIfError();
    std::printf("simulated %s with %d views into %s: cpu %.1f s\n", preset.c_str(), views,
                dir.c_str(), bench::ProcessCpuSeconds() - c0);
  }
  Truth t;
  std::vector<std::string> paths;
  for (const simulation::ViewPlan& v : plan->views) {
    paths.push_back(dir + "/" + v.name + ".tif");
    t.cameras.emplace_back(v.rpc_true);
    t.bias_px.emplace_back(v.bias_col, v.bias_row);
    std::printf("%s: %lld x %lld px, bias (%.3f, %.3f) px\n", v.name.c_str(),
                static_cast<long long>(v.width), static_cast<long long>(v.height), v.bias_col,
                v.bias_row);
  }
  t.centre = {plan->centre.lon, plan->centre.lat, plan->centre.h};
  RunScene(preset + std::to_string(views), paths, t);
  return 0;
}

}  // namespace

// The two nearest neighbours of 2000 SIFT-like descriptors among 2000 (one window's features
// against one resampled frame's, the orientation's default cap): TwoNearestL2 against
// cv::BFMatcher(NORM_L2).knnMatch(k = 2) in the same run, best of 5, and whether they agree.
void RunMatching() {
  cv::setNumThreads(1);  // both on one thread, as in the orientation's pair tasks
  cv::RNG rng(11);
  cv::Mat a(2000, 128, CV_32F), b(2000, 128, CV_32F);
  rng.fill(a, cv::RNG::UNIFORM, 0, 255);
  rng.fill(b, cv::RNG::UNIFORM, 0, 255);
  for (int i = 0; i < a.rows; i += 2) {
    cv::Mat noise(1, 128, CV_32F);
    rng.fill(noise, cv::RNG::NORMAL, 0, 8);
    a.row(i) = b.row((13 * i) % b.rows) + noise;
  }
  auto best_of = [](auto&& f) {
    double best = 1e300;
    for (int k = 0; k < 5; ++k) {
      const auto t0 = std::chrono::steady_clock::now();
      f();
      best = std::min(best,
                      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    return best;
  };
  std::vector<std::vector<cv::DMatch>> ref, ours;
  const double t_bf = best_of([&] {
    ref.clear();  // knnMatch appends
    cv::BFMatcher(cv::NORM_L2).knnMatch(a, b, ref, 2);
  });
  const double t_ours = best_of([&] { ours = orientation::TwoNearestL2(a, b); });
  int same = 0;
  for (size_t i = 0; i < ref.size(); ++i)
    same += ours[i].size() == 2 && ours[i][0].trainIdx == ref[i][0].trainIdx &&
            ours[i][1].trainIdx == ref[i][1].trainIdx &&
            ours[i][0].distance == ref[i][0].distance && ours[i][1].distance == ref[i][1].distance;
  std::printf(
      "matching 2000 x 2000 descriptors (128 floats), 1 thread: BFMatcher %.1f ms, TwoNearestL2 "
      "%.1f ms (%.1fx); identical neighbours and distances for %d of %zu queries\n",
      1e3 * t_bf, 1e3 * t_ours, t_bf / t_ours, same, ref.size());
}

int main(int argc, char** argv) {
  core::InitGdal();
  core::SetLogLevel(core::LogLevel::kWarn);
  if (argc >= 3 && std::string(argv[1]) == "sim")
    return RunSimulated(argv[2], argc >= 4 ? argv[3] : "small",
                        argc >= 5 ? std::atoi(argv[4]) : 12);
  RunScene("pair", {Data("pleiades-s2p/pair/img_01.tif"), Data("pleiades-s2p/pair/img_02.tif")});
  RunScene("triplet",
           {Data("pleiades-s2p/triplet/img_01.tif"), Data("pleiades-s2p/triplet/img_02.tif"),
            Data("pleiades-s2p/triplet/img_03.tif")});
  RunMatching();
  return 0;
}

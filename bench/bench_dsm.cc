// Per-pair DSM throughput on a simulated pair through the tiling engine: km2/s of output, output
// Mcells/s and left-image Mpx/s, per-stage CPU split, peak RSS, accuracy against the truth DSM.
// Plain main (one-shot timings): bench_dsm [preset=small] [view1=2] [view2=3] [tile=256]
// [size_m=preset's] [views=preset's] [plain (no visibility test, plain median)].
// The scene is simulated into /tmp/bench_dsm/<preset> when missing (run twice for a peak RSS
// without the simulator in it); the truth RPCs are used as the orientation folder.
#include <time.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>

#include "bench/bench_support.h"
#include "core/rpc_io.h"
#include "stages/dsm/dsm.h"
#include "stages/simulation/simulate.h"
#include "tiling/memory.h"

using namespace sat2dsm;

int main(int argc, char** argv) {
  const std::string preset = argc > 1 ? argv[1] : "small";
  const int i1 = argc > 2 ? std::stoi(argv[2]) : 2, i2 = argc > 3 ? std::stoi(argv[3]) : 3;
  const int64_t tile = argc > 4 ? std::stoll(argv[4]) : 256;
  const double size_m = argc > 5 ? std::stod(argv[5]) : 0;  // 0 = the preset's
  const int views = argc > 6 ? std::stoi(argv[6]) : 0;      // 0 = the preset's
  // "plain": the rasterisation before the visibility test (plain median) for comparison.
  const bool plain = argc > 7 && std::string(argv[7]) == "plain";
  const std::string dir = "/tmp/bench_dsm/" + preset +
                          (size_m > 0 ? "_" + std::to_string(static_cast<int>(size_m)) + "m" : "") +
                          (views > 0 ? "_" + std::to_string(views) + "v" : "");
  simulation::SimulationOptions so;
  so.preset = preset;
  so.seed = 1;
  so.out_dir = dir;
  so.size_m = size_m;
  so.views = views;
  const simulation::ScenePlan plan = std::move(simulation::PlanScene(so)).value();
  if (!std::filesystem::exists(dir + "/truth_dsm.tif")) {
    std::printf("simulating %s into %s ...\n", preset.c_str(), dir.c_str());
    simulation::WriteScene(plan).ThrowIfError();
  }
  const std::string orient = dir + "/truth_orientation";
  std::filesystem::create_directories(orient);
  for (const auto& v : plan.views)
    core::WriteRpb(orient + "/" + v.name + ".RPB", v.rpc_true).ThrowIfError();
  auto img = [&](int i) { return dir + "/" + plan.views[i - 1].name + ".tif"; };

  stages::dsm::DsmOptions o;
  o.image1 = img(i1);
  o.image2 = img(i2);
  o.orientation = orient;
  if (plain) {
    o.visibility_tolerance_m = 0;
    o.cell_spread_m = 0;
  }
  const double res = plan.truth_res;
  o.aoi = std::array<double, 4>{plan.truth_x_min, plan.truth_y_max - res * plan.truth_height,
                                plan.truth_x_min + res * plan.truth_width, plan.truth_y_max};
  o.epsg = plan.epsg;
  o.resolution = res;
  std::printf(
      "pair %s / %s of '%s' (%lld x %lld truth cells at %.2f m), tile %lld, heights from the "
      "RPCs\n",
      plan.views[i1 - 1].name.c_str(), plan.views[i2 - 1].name.c_str(), preset.c_str(),
      static_cast<long long>(plan.truth_width), static_cast<long long>(plan.truth_height), res,
      static_cast<long long>(tile));
  // Two timed runs (no reference: the evaluation is not part of the throughput), then one run
  // with the truth as reference for the accuracy line.
  for (int threads : {1, 2, 0}) {
    if (threads == 0) o.reference = dir + "/truth_dsm.tif";
    o.out = dir + (plain ? "_plain" : "") + "_dsm_t" + std::to_string(threads) + ".tif";
    tiling::EngineOptions e;
    e.threads = threads == 0 ? 2 : threads;
    e.tile_size = tile;
    e.progress = false;
    const double c0 = bench::ProcessCpuSeconds();
    const auto w0 = std::chrono::steady_clock::now();
    const stages::dsm::DsmRun r = std::move(stages::dsm::RunDsm(o, e)).value();
    const double wall =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count();
    const double cpu = bench::ProcessCpuSeconds() - c0;
    const double cells = static_cast<double>(r.cells);
    const double km2 = cells * res * res * 1e-6;
    const double left_mpx = cells * res * res / (r.plan.gsd1 * r.plan.gsd1) * 1e-6;
    std::printf(
        "%s: wall %.2f s (engine %.2f s), CPU %.2f s; %.4f km2/s, %.3f Mcells/s, %.3f "
        "left Mpx/s (GSD %.2f m); per core %.4f km2/CPU-s; d [%d, %d] px, %lld tiles, peak RSS "
        "%s (budget %s, tile %s x %d in flight)\n",
        threads ? ("threads " + std::to_string(threads)).c_str() : "threads 2 + reference", wall,
        r.report.wall_seconds, cpu, km2 / wall, cells / wall * 1e-6, left_mpx / wall, r.plan.gsd1,
        km2 / cpu, r.plan.pair.dmin, r.plan.pair.dmax, static_cast<long long>(r.report.tiles),
        tiling::FormatBytes(r.report.peak_rss_bytes).c_str(),
        tiling::FormatBytes(r.report.memory.budget).c_str(),
        tiling::FormatBytes(r.report.memory.tile_bytes).c_str(), r.report.memory.tokens);
    std::printf("  engine stage CPU s:");
    for (const auto& [name, s] : r.report.stage_seconds) std::printf(" %s %.2f", name.c_str(), s);
    std::printf(
        "\n  dsm steps CPU s: rectify %.2f, resample %.2f, match %.2f, triangulate %.2f, "
        "rasterize %.2f\n",
        r.steps.rectify, r.steps.resample, r.steps.match, r.steps.triangulate, r.steps.rasterize);
    if (threads != 0) continue;
    std::printf(
        "  vs truth (after lsq shift (%.3f, %.3f, %.3f) m): rmse %.3f m, nmad %.3f m, |err| < 1 m "
        "%.1f%%, valid %.1f%%\n",
        r.reference["dx"].get<double>(), r.reference["dy"].get<double>(),
        r.reference["dz"].get<double>(), r.reference["rmse"].get<double>(),
        r.reference["nmad"].get<double>(), 100 * r.reference["completeness_1m"].get<double>(),
        100.0 * static_cast<double>(r.valid_cells) / cells);
  }
  return 0;
}

// sat2dsm simulate: render a multi-view satellite scene with known ground truth (issue 3).
#include "stages/simulation/simulate.h"

#include <algorithm>
#include <chrono>

#include "apps/commands.h"
#include "core/log.h"

namespace sat2dsm::apps {

void RegisterSimulateCommand(CLI::App& app, CommandContext& ctx) {
  auto opt = std::make_shared<simulation::SimulationOptions>();
  CLI::App* sub = app.add_subcommand(
      "simulate",
      "render a simulated multi-view scene with ground truth: img_XX.tif (+ .RPB, .IMD), "
      "truth_dsm.tif, truth_sample.tif, scene.json");
  std::string presets;
  for (const auto& n : simulation::PresetNames()) presets += (presets.empty() ? "" : ", ") + n;
  sub->add_option(
         "--preset", opt->preset,
         "scene preset: " + presets + ", or FILE.json in the format of configs/simulate/*.json")
      ->capture_default_str();
  sub->add_option("--seed", opt->seed, "random seed (same seed and preset, same bytes)")
      ->capture_default_str();
  sub->add_option("--out", opt->out_dir, "output folder (created when missing)")->required();
  sub->add_option("--views", opt->views, "number of images (default: the preset's)");
  sub->add_option("--size-m", opt->size_m,
                  "side of the square truth area in metres (default: the preset's)");
  sub->add_option("--gsd", opt->gsd, "nadir ground sampling distance of the images, metres")
      ->capture_default_str();
  sub->add_option("--threads", opt->threads, "worker threads, 0 = all cores (output is the same)")
      ->capture_default_str();
  sub->add_option("--supersampling", opt->supersampling,
                  "ray samples per pixel along each axis (1-4)")
      ->capture_default_str();
  auto dry_run = std::make_shared<bool>(false);
  sub->add_flag("--dry-run", *dry_run,
                "plan only: print every view's size, angles and RPC fit, write nothing");
  SetRunner(sub, ctx, [opt, dry_run] {
    const auto t0 = std::chrono::steady_clock::now();
    core::Result<simulation::ScenePlan> plan = simulation::PlanScene(*opt);
    if (!plan.ok()) throw core::Error(plan.message());
    int64_t pixels = plan->truth_width * plan->truth_height;
    for (const auto& v : plan->views) pixels += v.width * v.height;
    core::LogInfo("simulate", "preset {} seed {}: {} views, truth {}x{} px, {:.1f} Mpixel in all",
                  plan->options.preset, plan->options.seed, plan->views.size(), plan->truth_width,
                  plan->truth_height, pixels * 1e-6);
    for (const auto& v : plan->views)
      core::LogInfo("simulate",
                    "{}: {} x {} px, off-nadir {:.1f} deg, sun elevation {:.1f} deg, RPC check "
                    "max {:.2g} px",
                    v.name, v.width, v.height, v.off_nadir_deg, v.sun_elevation_deg,
                    v.check_max_px);
    if (*dry_run) return 0;
    int last_pct = -1;
    core::Status st = simulation::WriteScene(*plan, [&](int64_t done, int64_t total) {
      const int pct = static_cast<int>(100 * done / total);
      if (pct / 10 != last_pct / 10) {
        last_pct = pct;
        core::LogInfo("simulate", "{}% ({} of {} tiles)", pct, done, total);
      }
    });
    if (!st.ok()) throw core::Error(st.message());
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    double worst = 0;
    for (const auto& v : plan->views) worst = std::max(worst, v.check_max_px);
    core::LogInfo("simulate",
                  "wrote {} in {:.1f} s ({:.2f} Mpixel/s); RPC fit max residual {:.4f} px; "
                  "intersection angles {:.1f} to {:.1f} deg",
                  opt->out_dir, s, pixels * 1e-6 / s, worst, plan->min_intersection_deg,
                  plan->max_intersection_deg);
    return 0;
  });
}

}  // namespace sat2dsm::apps

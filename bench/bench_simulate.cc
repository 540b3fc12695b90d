// Scene simulator throughput and memory: renders a preset into a temporary folder and reports
// Mpixel/s (image pixels of all views plus truth pixels) and the peak resident set size.
// Usage: bench_simulate PRESET [SIZE_M] [VIEWS] [THREADS] [OUT_DIR]
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "stages/simulation/simulate.h"

int main(int argc, char** argv) {
  using namespace sat2dsm::simulation;
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s PRESET [SIZE_M] [VIEWS] [THREADS] [OUT_DIR]\n", argv[0]);
    return 2;
  }
  SimulationOptions o;
  o.preset = argv[1];
  o.seed = 1;
  if (argc > 2) o.size_m = std::atof(argv[2]);
  if (argc > 3) o.views = std::atoi(argv[3]);
  o.threads = argc > 4 ? std::atoi(argv[4]) : 0;
  const bool keep = argc > 5;
  o.out_dir =
      keep ? argv[5] : (std::filesystem::temp_directory_path() / "sat2dsm_bench_simulate").string();
  auto t0 = std::chrono::steady_clock::now();
  sat2dsm::core::Result<ScenePlan> plan = PlanScene(o);
  if (!plan.ok()) {
    std::fprintf(stderr, "error: %s\n", plan.message().c_str());
    return 1;
  }
  const double plan_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  int64_t image_px = 0;
  for (const auto& v : plan->views) image_px += v.width * v.height;
  const int64_t truth_px = plan->truth_width * plan->truth_height;
  t0 = std::chrono::steady_clock::now();
  sat2dsm::core::Status st = WriteScene(*plan);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!st.ok()) {
    std::fprintf(stderr, "error: %s\n", st.message().c_str());
    return 1;
  }
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  // CPU seconds of the whole process: wall time alone misleads on a shared machine.
  const double cpu = ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + ru.ru_stime.tv_sec +
                     ru.ru_stime.tv_usec * 1e-6;
  std::printf(
      "preset %s size %.0f m views %zu threads %d: plan %.2f s, render+write %.2f s, "
      "%.2f Mpx images + %.2f Mpx truth, %.3f image Mpixel/s, CPU %.1f s (%.3f image Mpixel per "
      "CPU second), peak RSS %.0f MiB\n",
      o.preset.c_str(), plan->options.size_m, plan->views.size(), o.threads, plan_s, s,
      image_px * 1e-6, truth_px * 1e-6, image_px * 1e-6 / s, cpu, image_px * 1e-6 / cpu,
      ru.ru_maxrss / 1024.0);
  if (!keep) std::filesystem::remove_all(o.out_dir);
  return 0;
}

// Timing helpers shared by the benchmarks: process CPU time (what the cores spent, meaningful on
// a shared machine where wall time includes waiting for a core) and best-of-N runs.
#pragma once

#include <time.h>

#include <algorithm>
#include <chrono>
#include <functional>

namespace sat2dsm::bench {

// CPU seconds of the whole process (all threads) since it started.
inline double ProcessCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// Best wall and process-CPU seconds over `repeats` runs of `f`.
struct Timing {
  double wall = 1e30, cpu = 1e30;
};

inline Timing Best(int repeats, const std::function<void()>& f) {
  Timing best;
  for (int i = 0; i < repeats; ++i) {
    const auto w0 = std::chrono::steady_clock::now();
    const double c0 = ProcessCpuSeconds();
    f();
    best.cpu = std::min(best.cpu, ProcessCpuSeconds() - c0);
    best.wall = std::min(
        best.wall, std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count());
  }
  return best;
}

}  // namespace sat2dsm::bench

// The tiny simulated scene on disk plus its truth RPCs as an orientation folder, made once per test
// process, for the CLI tests that run `sat2dsm dsm` with exact cameras.
#pragma once

#include <filesystem>
#include <string>

#include "core/rpc_io.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"

namespace sat2dsm::testing {

struct TinyScene {
  TempDir dir;
  simulation::ScenePlan plan;
  std::string img(int i) const { return dir / ("scene/img_0" + std::to_string(i) + ".tif"); }
  std::string orientation() const { return dir / "orient"; }
  std::string truth() const { return dir / "scene/truth_dsm.tif"; }
};

// Simulates `preset` with `seed` (side `size_m` metres; 0 = the preset's) on 2 threads into
// `out_dir` (the bytes do not depend on the thread count); throws when it fails.
inline simulation::ScenePlan SimulateInto(const std::string& out_dir, const std::string& preset,
                                          uint64_t seed, double size_m = 0) {
  simulation::SimulationOptions o;
  o.preset = preset;
  o.seed = seed;
  o.size_m = size_m;
  o.threads = 2;
  o.out_dir = out_dir;
  simulation::ScenePlan plan = std::move(simulation::PlanScene(o)).value();
  simulation::WriteScene(plan).ThrowIfError();
  return plan;
}

inline const TinyScene& Tiny() {
  static const TinyScene* s = [] {
    auto* sc = new TinyScene;
    sc->plan = SimulateInto(sc->dir / "scene", "tiny", 1);
    std::filesystem::create_directories(sc->orientation());
    for (const auto& v : sc->plan.views)
      core::WriteRpb(sc->orientation() + "/" + v.name + ".RPB", v.rpc_true).ThrowIfError();
    return sc;
  }();
  return *s;
}

}  // namespace sat2dsm::testing

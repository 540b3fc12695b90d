// The simulated scene of the `run` CLI tests (200 m, 4 views with biased RPCs, seed 2, as the
// README's main job), simulated once per test process.
#pragma once

#include <stdexcept>
#include <string>

#include "tests/test_support.h"

namespace sat2dsm::testing {

struct RunScene {
  TempDir dir;
  std::string path(const std::string& f) const { return dir / ("scene/" + f); }
  // The four views, each followed by a space.
  std::string images() const {
    std::string s;
    for (int i = 1; i <= 4; ++i) s += path("img_0" + std::to_string(i) + ".tif") + " ";
    return s;
  }
};

inline const RunScene& Seed2() {
  static const RunScene* s = [] {
    auto* sc = new RunScene;
    const CommandResult r = RunCli(
        "simulate --preset tiny --size-m 200 --seed 2 --threads 2 --out " + sc->dir / "scene");
    if (r.exit_code != 0) throw std::runtime_error(r.out);
    return sc;
  }();
  return *s;
}

}  // namespace sat2dsm::testing

// The README's main job scene (simulate --preset tiny --size-m 200 --seed 2: 4 views with biased
// RPCs, two pairs in the 10-30 degree range), made once per test process through the CLI, for the
// tests of `run` and `experiment`.
#pragma once

#include <stdexcept>
#include <string>

#include "tests/test_support.h"

namespace sat2dsm::testing {

struct ReadmeScene {
  TempDir dir;
  std::string path(const std::string& f) const { return dir / ("scene/" + f); }
  // "img_01.tif ... img_04.tif " (paths, each followed by a space).
  std::string images() const {
    std::string s;
    for (int i = 1; i <= 4; ++i) s += path("img_0" + std::to_string(i) + ".tif") + " ";
    return s;
  }
};

inline const ReadmeScene& Seed2() {
  static const ReadmeScene* s = [] {
    auto* sc = new ReadmeScene;
    const CommandResult r = RunCli(
        "simulate --preset tiny --size-m 200 --seed 2 --threads 2 --out " + sc->dir / "scene");
    if (r.exit_code != 0) throw std::runtime_error(r.out);
    return sc;
  }();
  return *s;
}

}  // namespace sat2dsm::testing

// The reusable halo-seam suite: any windowed stage's test runs its pipeline once as one big tile
// and then tiled (tile sizes 64, 97, 256; 1 and 2 threads; a tiny block cache that forces
// eviction; shuffled tile order) and compares. Header-only so tests of every stage can include it
// ("tests/tiling/seam_suite.h").
#pragma once

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/raster.h"
#include "tiling/engine.h"

namespace sat2dsm::testing {

struct SeamVariant {
  int64_t tile_size = 64;
  int threads = 1;
  bool tiny_cache = false;  // block cache of a few small blocks: eviction on every tile
  uint64_t shuffle_seed = 0;
  std::string name() const {
    return "tile " + std::to_string(tile_size) + ", " + std::to_string(threads) + " thread(s)" +
           (tiny_cache ? ", tiny cache" : "") + (shuffle_seed ? ", shuffled" : "");
  }
};

// 64, 97 and 256 with 1 and 2 threads, each once plain and once with a tiny cache and a shuffled
// order: 12 variants.
inline std::vector<SeamVariant> DefaultSeamVariants() {
  std::vector<SeamVariant> v;
  for (int64_t ts : {64, 97, 256})
    for (int th : {1, 2}) {
      v.push_back({ts, th, false, 0});
      v.push_back({ts, th, true, 0x5eed0000u + static_cast<uint64_t>(ts * 10 + th)});
    }
  return v;
}

struct SeamComparison {
  std::string variant;
  int64_t pixels = 0;
  int64_t differing = 0;    // pixels not bit-identical (NaN == NaN counts as identical)
  double max_abs_diff = 0;  // over pixels finite in both
  uint64_t evictions = 0;   // cache evictions of the tiled run
  std::string error;        // the run failed (counts as a difference)
  bool identical() const { return error.empty() && differing == 0; }
};

// Compares two rasters of the same window bit for bit (NaN equal to NaN).
inline SeamComparison CompareRasters(const core::Raster<float>& ref,
                                     const core::Raster<float>& got) {
  SeamComparison c;
  c.pixels = static_cast<int64_t>(ref.size());
  if (ref.window() != got.window()) {
    c.error = "window mismatch";
    return c;
  }
  for (size_t i = 0; i < ref.size(); ++i) {
    const float a = ref.data()[i], b = got.data()[i];
    const bool same = (std::isnan(a) && std::isnan(b)) || a == b;
    if (!same) {
      ++c.differing;
      if (std::isfinite(a) && std::isfinite(b))
        c.max_abs_diff = std::max(c.max_abs_diff, static_cast<double>(std::fabs(a - b)));
    }
  }
  return c;
}

// Runs the engine into memory: `run(options, sink)` must run the pipeline with those options and
// pass every tile to `sink` (e.g. Engine::Run(pipeline, grid, sink)); the tiles are assembled
// into a raster of `grid_window`.
using SeamRunner = std::function<core::Result<tiling::RunReport>(
    const tiling::EngineOptions&, const std::function<core::Status(const core::Raster<float>&)>&)>;

inline core::Result<std::pair<core::Raster<float>, tiling::RunReport>> RunIntoRaster(
    const SeamRunner& run, const tiling::EngineOptions& options, const core::Window& grid_window) {
  core::Raster<float> full(grid_window, -12345.0f);
  core::Result<tiling::RunReport> r = run(options, [&](const core::Raster<float>& t) {
    const core::Window& w = t.window();
    for (int64_t y = 0; y < w.height; ++y)
      std::copy_n(t.row(y), w.width, full.row(w.y0 - grid_window.y0 + y) + (w.x0 - grid_window.x0));
    return core::Status::Ok();
  });
  if (!r.ok()) return r.status();
  return std::make_pair(std::move(full), *r);
}

// The suite: the reference is one tile covering the whole grid on one thread; each variant is
// compared to it. `base` carries the caller's options (e.g. drop_halo for the negative control).
inline std::vector<SeamComparison> RunSeamSuite(
    const SeamRunner& run, const core::Window& grid_window, const tiling::EngineOptions& base,
    const std::vector<SeamVariant>& variants = DefaultSeamVariants()) {
  tiling::EngineOptions ref_opts = base;
  ref_opts.tile_size = std::max<int64_t>(std::max(grid_window.width, grid_window.height), 16);
  ref_opts.threads = 1;
  ref_opts.shuffle_seed = 0;
  ref_opts.progress = false;
  std::vector<SeamComparison> out;
  auto ref = RunIntoRaster(run, ref_opts, grid_window);
  if (!ref.ok()) {
    out.push_back({"reference", 0, 0, 0, 0, ref.message()});
    return out;
  }
  for (const SeamVariant& v : variants) {
    tiling::EngineOptions o = base;
    o.tile_size = v.tile_size;
    o.threads = v.threads;
    o.shuffle_seed = v.shuffle_seed;
    o.progress = false;
    if (v.tiny_cache) {
      o.block_size = 32;
      o.cache_bytes =
          4 * (v.threads + 1) * (32 * 32 * sizeof(float) + tiling::BlockCache::kEntryOverhead);
    }
    auto got = RunIntoRaster(run, o, grid_window);
    SeamComparison c;
    if (!got.ok()) {
      c.error = got.message();
    } else {
      c = CompareRasters(ref->first, got->first);
      c.evictions = got->second.cache.evictions;
    }
    c.variant = v.name();
    out.push_back(c);
  }
  return out;
}

// gtest assertions for a stage with a finite footprint: every variant bit-identical, and the
// tiny-cache variants really evicted.
inline void ExpectSeamless(const std::vector<SeamComparison>& results) {
  ASSERT_FALSE(results.empty());
  for (const SeamComparison& c : results) {
    EXPECT_TRUE(c.error.empty()) << c.variant << ": " << c.error;
    EXPECT_EQ(c.differing, 0) << c.variant << ": " << c.differing << " of " << c.pixels
                              << " pixels differ from the single-tile run (max |diff| "
                              << c.max_abs_diff << ")";
    if (c.variant.find("tiny cache") != std::string::npos) {
      EXPECT_GT(c.evictions, 0u) << c.variant << ": the tiny cache did not evict";
    }
  }
}

// Number of variants that differ from the reference (the negative control wants > 0).
inline int CountDiffering(const std::vector<SeamComparison>& results) {
  int n = 0;
  for (const SeamComparison& c : results) n += c.identical() ? 0 : 1;
  return n;
}

}  // namespace sat2dsm::testing

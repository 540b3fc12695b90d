// Helpers shared by the fusion tests: planted inputs on a UTM grid, the sorted reference median,
// quiet engine options.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "core/raster.h"
#include "tiling/engine.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::fusion::fixtures {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();
constexpr double kX0 = 500000.0, kYMax = 4650000.0, kRes = 0.5;  // metres, UTM 31N

inline core::GeoTiffOptions GridOptions(int epsg = 32631, double x0 = kX0) {
  core::GeoTiffOptions o;
  o.wkt = tiling::WktFromEpsg(epsg).value();
  o.transform = core::GeoTransform::NorthUp(x0, kYMax, kRes);
  return o;
}

// Heights 100 .. 140 m with holes: a fraction `holes` of the cells NaN; whole metres when
// `integer` (for the Int16 input).
inline core::Raster<float> Planted(int64_t w, int64_t h, uint32_t seed, double holes,
                                   bool integer) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> z(100.0f, 140.0f);
  std::uniform_real_distribution<double> u(0, 1);
  core::Raster<float> r(w, h);
  for (float& v : r.values()) {
    v = integer ? std::round(z(rng)) : z(rng);
    if (u(rng) < holes) v = kNan;
  }
  return r;
}

// The reference: sort the finite values, middle one or mean of the two middle ones.
inline float ReferenceMedian(std::vector<float> v, int min_count) {
  std::erase_if(v, [](float x) { return !std::isfinite(x); });
  if (static_cast<int>(v.size()) < min_count || v.empty()) return kNan;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  if (n % 2 == 1) return v[n / 2];
  return static_cast<float>(0.5 * (static_cast<double>(v[n / 2 - 1]) + v[n / 2]));
}

inline core::Raster<float> ReadAll(const std::string& path) {
  core::Dataset ds = std::move(core::Dataset::Open(path)).value();
  return ds.ReadFloat(ds.full_window(), 1, kNan);
}

inline bool SameBits(float a, float b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

inline tiling::EngineOptions Quiet(int64_t tile_size = 512, int threads = 1) {
  tiling::EngineOptions e;
  e.tile_size = tile_size;
  e.threads = threads;
  e.progress = false;
  e.memory_budget = size_t{256} << 20;
  return e;
}

}  // namespace sat2dsm::stages::fusion::fixtures

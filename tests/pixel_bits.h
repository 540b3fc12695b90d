// The bits of a raster's pixels, for tests that assert bit-identical products (NaN payloads
// included, unlike a value comparison).
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "core/gdal_io.h"

namespace sat2dsm::testing {

// Every pixel of band 1 of `path`, as the bits of its float.
inline std::vector<uint32_t> PixelBits(const std::string& path) {
  core::Dataset ds = std::move(core::Dataset::Open(path)).value();
  const core::Raster<float> r = ds.ReadFloat(ds.full_window());
  std::vector<uint32_t> bits(r.size());
  std::memcpy(bits.data(), r.data(), r.bytes());
  return bits;
}

}  // namespace sat2dsm::testing

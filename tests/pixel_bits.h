// The bits of a raster's pixels, for tests that assert bit-identical products (NaN payloads
// included, unlike a value comparison).
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "core/gdal_io.h"

namespace sat2dsm::testing {

// Every pixel of every band of `path` (band after band), as the bits of its float.
inline std::vector<uint32_t> PixelBits(const std::string& path) {
  core::Dataset ds = std::move(core::Dataset::Open(path)).value();
  std::vector<uint32_t> bits;
  for (int b = 1; b <= ds.bands(); ++b) {
    const core::Raster<float> r = ds.ReadFloat(ds.full_window(), b);
    bits.resize(bits.size() + r.size());
    std::memcpy(bits.data() + bits.size() - r.size(), r.data(), r.bytes());
  }
  return bits;
}

}  // namespace sat2dsm::testing

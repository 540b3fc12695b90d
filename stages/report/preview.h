// Rasters read small for the report's pictures: at most max_px cells on a side (GDAL decimates:
// from an overview when the file has one, nearest neighbour otherwise, through its bounded block
// cache), never the whole full-resolution raster in memory; and their colour mappings.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/status.h"
#include "stages/evaluation/dem_grid.h"

namespace sat2dsm::stages::report {

// Band 1 of `path` decimated by a whole factor so that both sides are <= max_px; the band's
// nodata becomes NaN; the transform is the decimated grid's (same extent, larger cells).
struct Preview {
  evaluation::DemGrid grid;
  int64_t full_width = 0, full_height = 0;
  int factor = 1;  // full-resolution cells per preview cell along each side
};
core::Result<Preview> ReadPreview(const std::string& path, int64_t max_px = 1200);

// Grey bytes 1..255 stretched between the 0.5 and 99.5 percentiles of the finite values; 0 where
// there is none.
std::vector<uint8_t> StretchGrey(const core::Raster<float>& values);

// Count map as RGB bytes: NaN black (no data), 0 mid grey (hole-filled), 1..max_count from light
// blue (1) to dark blue (max_count), linear.
std::vector<uint8_t> CountRgb(const core::Raster<float>& count, int max_count);
// The colour CountRgb gives to `count` (1..max_count) as "#rrggbb", for the legend.
std::string CountColour(int count, int max_count);

// "data:image/png;base64,..." of PNG bytes.
std::string PngDataUri(const std::string& png);
std::string Base64(const std::string& bytes);

}  // namespace sat2dsm::stages::report

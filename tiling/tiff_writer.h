// Streaming output: a tiled, compressed BigTIFF GeoTIFF written tile by tile (never the whole
// raster in memory), turned into a Cloud Optimized GeoTIFF as the final product. Nothing appears
// under the final name until it is complete (temporary name, then rename).
#pragma once

#include <map>
#include <memory>
#include <optional>
#include <string>

#include "core/raster.h"
#include "core/status.h"
#include "tiling/tile_grid.h"

class GDALDataset;

namespace sat2dsm::tiling {

struct WriterOptions {
  bool cog = true;                   // final product as COG (else the tiled BigTIFF itself)
  std::string compress = "DEFLATE";  // GTiff/COG compression
  int block_size = 256;              // internal TIFF tile size, pixels
  std::optional<double> nodata;      // band nodata value (NaN for float products)
  std::map<std::string, std::string> metadata;  // default-domain items
};

class StreamingTiffWriter {
 public:
  // Creates `final_path`.partial.tif (Float32, 1 band) georeferenced by `grid`.
  static core::Result<std::unique_ptr<StreamingTiffWriter>> Create(const std::string& final_path,
                                                                   const OutputGrid& grid,
                                                                   const WriterOptions& options);
  ~StreamingTiffWriter();  // an unfinished writer removes its temporary files

  // Writes `tile` (its window() is where it goes in the grid). Not thread-safe: one writer node.
  core::Status Write(const core::Raster<float>& tile);
  // Closes the tiled file, converts it to a COG (when asked) and renames to the final path.
  core::Status Finish();

  // The bytes one row of output blocks occupies in GDAL's cache (for the memory plan).
  static size_t RowBytes(const OutputGrid& grid, int block_size) {
    return static_cast<size_t>(grid.width) * static_cast<size_t>(block_size) * sizeof(float);
  }

 private:
  StreamingTiffWriter() = default;
  std::string final_path_, tmp_path_;
  WriterOptions options_;
  GDALDataset* ds_ = nullptr;
  bool finished_ = false;
};

}  // namespace sat2dsm::tiling

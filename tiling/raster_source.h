// A raster input of a run (a view, a DEM) read block by block through the run's BlockCache.
// Pixels outside the raster and nodata pixels read as NaN, so stages need no border cases.
#pragma once

#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "core/gdal_io.h"
#include "core/raster.h"
#include "tiling/block_cache.h"

namespace sat2dsm::tiling {

class RasterSource {
 public:
  // Opens `path` band `band` (1-based, or core::kLuminanceBand); blocks of `block_size` x
  // `block_size` pixels. Errors name the file.
  static core::Result<std::unique_ptr<RasterSource>> Open(const std::string& path, int band = 1,
                                                          int64_t block_size = 256);

  const std::string& path() const { return path_; }
  core::Window extent() const { return {0, 0, width_, height_}; }
  const core::Dataset& dataset() const { return dataset_; }
  int64_t block_size() const { return block_size_; }
  // The blocks Read takes for `window`: their columns and rows in this source's block grid
  // (x0, y0 = the first block's, width x height blocks); empty when the window misses the raster.
  core::Window Blocks(const core::Window& window) const;

  // `window` of this source (id `source_id` in `cache`), assembled from cached blocks. A block is
  // pinned only while it is copied, so a caller never holds more than one pin at a time.
  core::Raster<float> Read(const core::Window& window, BlockCache& cache, int source_id) const;

 private:
  RasterSource(core::Dataset ds, int band, int64_t block_size);
  void LoadBlock(core::Raster<float>& block) const;

  core::Dataset dataset_;
  std::string path_;
  int band_;
  int64_t block_size_, width_, height_;
  std::optional<double> nodata_;
  bool bypass_gdal_cache_ = false;  // our blocks align with the file's: do not cache twice
  mutable std::mutex io_mutex_;     // a GDAL dataset is not thread-safe; reads are serialised
};

}  // namespace sat2dsm::tiling

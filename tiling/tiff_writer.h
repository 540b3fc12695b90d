// Streaming output: a tiled, compressed BigTIFF GeoTIFF written tile by tile (never the whole
// raster in memory), turned into a Cloud Optimized GeoTIFF as the final product. Nothing appears
// under the final name until it is complete (temporary name, then rename).
//
// The writer assembles the file's blocks itself and hands each one to the driver the moment its
// last pixel arrives (GDALRasterBand::WriteBlock, no GDAL block cache in between); a finished
// block is at once averaged 2 x 2 into the next overview level, which is assembled the same way.
// Only partly filled blocks are held, so memory is bounded by the tile band (see
// TileGrid::BandOrder), not by the scene size, and the COG step only copies finished levels.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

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
  // Creates `final_path`.partial.tif (Float32, 1 band) georeferenced by `grid`, with empty
  // overview levels (factors 2, 4, ... until a level fits in one block) when `options.cog`.
  static core::Result<std::unique_ptr<StreamingTiffWriter>> Create(const std::string& final_path,
                                                                   const OutputGrid& grid,
                                                                   const WriterOptions& options);
  ~StreamingTiffWriter();  // an unfinished writer removes its temporary files

  // Writes `tile` (its window() is where it goes in the grid). Not thread-safe: one writer node.
  core::Status Write(const core::Raster<float>& tile);
  // Closes the tiled file, converts it to a COG (when asked; its overviews are the streamed
  // ones) and renames to the final path.
  core::Status Finish();

  // The bytes one row of output blocks across the whole grid occupies.
  static size_t RowBytes(const OutputGrid& grid, int block_size) {
    return static_cast<size_t>(grid.width) * static_cast<size_t>(block_size) * sizeof(float);
  }
  // Bytes of partly filled blocks (all levels) held now / at most so far.
  size_t pending_bytes() const;
  size_t peak_pending_bytes() const { return peak_pending_; }
  // Overview levels streamed (0 without COG).
  int overview_count() const { return static_cast<int>(levels_.size()) - 1; }

 private:
  struct Pending {
    std::vector<float> pixels;  // block side^2, row-major; outside the level: the fill value
    int64_t filled = 0;         // pixels of the block inside the level written so far
  };
  // One resolution level (0 = full resolution) of the output being assembled.
  struct Level {
    int64_t width = 0, height = 0;     // pixels of this level
    int64_t block_w = 0, block_h = 0;  // the band's TIFF block size
    int64_t blocks_x = 0;
    std::unordered_map<int64_t, Pending> pending;  // by block index by * blocks_x + bx
  };
  StreamingTiffWriter() = default;
  // Copies `tile` (pixels of level `k`) into its blocks; writes every block it completes and
  // passes it on to level k + 1.
  core::Status Put(size_t k, const core::Raster<float>& tile);
  // Writes block `id` of level `k` and feeds its 2 x 2 average to level k + 1.
  core::Status Complete(size_t k, int64_t id, const std::vector<float>& pixels);

  std::string final_path_, tmp_path_;
  WriterOptions options_;
  float fill_ = 0;  // value of pixels never written (the nodata value, else 0)
  std::vector<Level> levels_;
  size_t peak_pending_ = 0;
  GDALDataset* ds_ = nullptr;
  bool finished_ = false;
};

// Stacks single-band rasters of one grid (e.g. the layers of an Engine::RunToFiles) into one
// multi-band COG at `final_path`, band k from `bands[k]`, with `options`' compression and
// metadata; the file appears only when complete, and `bands` are removed once it is.
core::Status StackAsCog(const std::vector<std::string>& bands, const std::string& final_path,
                        const WriterOptions& options);

}  // namespace sat2dsm::tiling

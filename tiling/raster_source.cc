// Block-wise cached reads of GDAL rasters.
#include "tiling/raster_source.h"

#include <gdal_priv.h>

#include <cmath>
#include <limits>

namespace sat2dsm::tiling {

core::Result<std::unique_ptr<RasterSource>> RasterSource::Open(const std::string& path, int band,
                                                               int64_t block_size) {
  core::Result<core::Dataset> ds = core::Dataset::Open(path);
  if (!ds.ok()) return ds.status();
  if (band != core::kLuminanceBand && (band < 1 || band > ds->bands()))
    return core::Status::Failure(path + ": band " + std::to_string(band) + " does not exist (" +
                                 std::to_string(ds->bands()) + " bands; 0 = the luminance)");
  if (block_size < 16) return core::Status::Failure("internal: cache block size below 16 pixels");
  return std::unique_ptr<RasterSource>(new RasterSource(std::move(ds).value(), band, block_size));
}

RasterSource::RasterSource(core::Dataset ds, int band, int64_t block_size)
    : dataset_(std::move(ds)), band_(band), block_size_(block_size) {
  path_ = dataset_.path();
  width_ = dataset_.width();
  height_ = dataset_.height();
  nodata_ = dataset_.nodata(band_);
  // When our blocks are whole multiples of the file's blocks, GDAL's own block cache would only
  // hold a second copy of what the BlockCache holds; drop it after each read (memory stays
  // within the plan). Misaligned layouts (e.g. strips) keep it, so strips are not decoded again
  // for each of our blocks.
  int nbx = 0, nby = 0;
  dataset_.get()->GetRasterBand(1)->GetBlockSize(&nbx, &nby);
  bypass_gdal_cache_ = nbx > 0 && nby > 0 && block_size_ % nbx == 0 && block_size_ % nby == 0;
}

void RasterSource::LoadBlock(core::Raster<float>& block) const {
  constexpr float kNan = std::numeric_limits<float>::quiet_NaN();
  core::Raster<float> r;
  {
    std::lock_guard<std::mutex> lock(io_mutex_);
    r = dataset_.ReadFloat(block.window(), band_, kNan);
    if (bypass_gdal_cache_)  // every band the read used (the luminance reads three)
      for (int b = std::max(band_, 1);
           b <= (band_ == core::kLuminanceBand ? std::min(3, dataset_.bands()) : band_); ++b)
        dataset_.get()->GetRasterBand(b)->FlushCache();
  }
  if (nodata_ && !std::isnan(*nodata_)) {
    const float nd = static_cast<float>(*nodata_);
    for (float& v : r.values())
      if (v == nd) v = kNan;
  }
  block.values() = std::move(r.values());
}

core::Window RasterSource::Blocks(const core::Window& window) const {
  const core::Window inside = window.Intersect(extent());
  if (inside.empty()) return {};
  const int64_t bx0 = inside.x0 / block_size_, by0 = inside.y0 / block_size_;
  return {bx0, by0, (inside.x1() - 1) / block_size_ - bx0 + 1,
          (inside.y1() - 1) / block_size_ - by0 + 1};
}

core::Raster<float> RasterSource::Read(const core::Window& window, BlockCache& cache,
                                       int source_id) const {
  core::Raster<float> out(window, std::numeric_limits<float>::quiet_NaN());
  const core::Window inside = window.Intersect(extent());
  const core::Window blocks = Blocks(window);
  for (int64_t by = blocks.y0; by < blocks.y1(); ++by) {
    for (int64_t bx = blocks.x0; bx < blocks.x1(); ++bx) {
      const core::Window bw =
          core::Window{bx * block_size_, by * block_size_, block_size_, block_size_}.Intersect(
              extent());
      BlockCache::Handle h =
          cache.Get({source_id, bx, by}, bw, [this](core::Raster<float>& b) { LoadBlock(b); });
      const core::Raster<float>& b = h.raster();
      const core::Window part = bw.Intersect(inside);
      for (int64_t y = part.y0; y < part.y1(); ++y) {
        const float* src = b.row(y - bw.y0) + (part.x0 - bw.x0);
        std::copy_n(src, part.width, out.row(y - window.y0) + (part.x0 - window.x0));
      }
    }
  }
  return out;
}

}  // namespace sat2dsm::tiling

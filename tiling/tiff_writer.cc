// Tiled BigTIFF streaming writer and COG finalisation.
#include "tiling/tiff_writer.h"

#include <cpl_string.h>
#include <gdal_priv.h>
#include <gdal_utils.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "core/gdal_io.h"

namespace sat2dsm::tiling {

core::Result<std::unique_ptr<StreamingTiffWriter>> StreamingTiffWriter::Create(
    const std::string& final_path, const OutputGrid& grid, const WriterOptions& options) {
  core::InitGdal();
  std::unique_ptr<StreamingTiffWriter> w(new StreamingTiffWriter());
  w->final_path_ = final_path;
  w->tmp_path_ = final_path + ".partial.tif";
  w->options_ = options;
  if (options.block_size < 16 || options.block_size % 16 != 0)
    return core::Status::Failure("internal: TIFF block size must be a multiple of 16 pixels");
  w->fill_ = options.nodata ? static_cast<float>(*options.nodata) : 0.0f;
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  CPLStringList co = core::TiledFloatTiffOptions(options.block_size, options.compress, "YES");
  co.SetNameValue("SPARSE_OK", "TRUE");
  w->ds_ = drv->Create(w->tmp_path_.c_str(), static_cast<int>(grid.width),
                       static_cast<int>(grid.height), 1, GDT_Float32, co.List());
  if (!w->ds_)
    return core::Status::Failure(final_path + ": cannot create the output (" +
                                 std::string(CPLGetLastErrorMsg()) +
                                 "); check that the folder exists and is writable");
  double gt[6];
  std::copy(grid.transform.c.begin(), grid.transform.c.end(), gt);
  w->ds_->SetGeoTransform(gt);
  w->ds_->SetProjection(grid.wkt.c_str());
  for (const auto& [k, v] : options.metadata) w->ds_->SetMetadataItem(k.c_str(), v.c_str());
  GDALRasterBand* band = w->ds_->GetRasterBand(1);
  if (options.nodata) band->SetNoDataValue(*options.nodata);
  // Overview levels, as the COG driver would choose them: halve until a level fits in a block.
  // "NONE" creates the (empty) overview directories; their blocks are streamed in Put.
  if (options.cog) {
    std::vector<int> factors;
    for (int64_t f = 1, side = std::max(grid.width, grid.height); side > options.block_size;) {
      f *= 2;
      side = (side + 1) / 2;
      factors.push_back(static_cast<int>(f));
    }
    if (!factors.empty()) {
      CPLErr err = CE_None;
      {
        CPLConfigOptionSetter ovr_block("GDAL_TIFF_OVR_BLOCKSIZE",
                                        std::to_string(options.block_size).c_str(), false);
        err = w->ds_->BuildOverviews("NONE", static_cast<int>(factors.size()), factors.data(), 0,
                                     nullptr, nullptr, nullptr, nullptr);
      }
      if (err != CE_None || band->GetOverviewCount() != static_cast<int>(factors.size()))
        return core::Status::Failure(final_path + ": cannot create the overview levels (" +
                                     std::string(CPLGetLastErrorMsg()) + ")");
    }
  }
  for (int k = 0; k <= band->GetOverviewCount(); ++k) {
    GDALRasterBand* b = k == 0 ? band : band->GetOverview(k - 1);
    Level l;
    l.width = b->GetXSize();
    l.height = b->GetYSize();
    int bw = 0, bh = 0;
    b->GetBlockSize(&bw, &bh);
    l.block_w = bw;
    l.block_h = bh;
    if (bw % 2 != 0 || bh % 2 != 0)
      return core::Status::Failure("internal: odd TIFF block size of an overview level");
    l.blocks_x = (l.width + bw - 1) / bw;
    w->levels_.push_back(std::move(l));
  }
  return w;
}

StreamingTiffWriter::~StreamingTiffWriter() {
  if (ds_) GDALClose(ds_);
  if (!finished_) {
    std::error_code ec;
    std::filesystem::remove(tmp_path_, ec);
    std::filesystem::remove(final_path_ + ".partial.cog.tif", ec);
  }
}

size_t StreamingTiffWriter::pending_bytes() const {
  size_t n = 0;
  for (const Level& l : levels_)
    n += l.pending.size() * static_cast<size_t>(l.block_w * l.block_h) * sizeof(float);
  return n;
}

core::Status StreamingTiffWriter::Complete(size_t k, int64_t id, const std::vector<float>& pixels) {
  const Level& l = levels_[k];
  const int64_t bx = id % l.blocks_x, by = id / l.blocks_x;
  GDALRasterBand* band = ds_->GetRasterBand(1);
  if (k > 0) band = band->GetOverview(static_cast<int>(k) - 1);
  const CPLErr err = band->WriteBlock(static_cast<int>(bx), static_cast<int>(by),
                                      const_cast<float*>(pixels.data()));
  if (err != CE_None)
    return core::Status::Failure(final_path_ + ": write failed (" +
                                 std::string(CPLGetLastErrorMsg()) +
                                 "); check that the disk has free space");
  if (k + 1 >= levels_.size()) return core::Status::Ok();
  // 2 x 2 average into the next level, nodata (NaN or the nodata value) ignored; a cell with no
  // valid source is nodata. Block origins are even, so each coarse cell's sources lie in this
  // block.
  const core::Window bw =
      core::Window{bx * l.block_w, by * l.block_h, l.block_w, l.block_h}.Intersect(
          {0, 0, l.width, l.height});
  const Level& next = levels_[k + 1];
  const core::Window cw =
      core::Window{bw.x0 / 2, bw.y0 / 2, (bw.width + 1) / 2, (bw.height + 1) / 2}.Intersect(
          {0, 0, next.width, next.height});
  if (cw.empty()) return core::Status::Ok();
  core::Raster<float> coarse(cw);
  const bool nodata_value = options_.nodata && !std::isnan(*options_.nodata);
  for (int64_t y = 0; y < cw.height; ++y)
    for (int64_t x = 0; x < cw.width; ++x) {
      double sum = 0;
      int count = 0;
      for (int64_t dy = 0; dy < 2; ++dy)
        for (int64_t dx = 0; dx < 2; ++dx) {
          const int64_t fx = 2 * (cw.x0 + x) + dx, fy = 2 * (cw.y0 + y) + dy;  // level k pixels
          if (fx >= bw.x1() || fy >= bw.y1()) continue;
          const float v = pixels[static_cast<size_t>((fy - bw.y0) * l.block_w + (fx - bw.x0))];
          if (std::isnan(v) || (nodata_value && v == fill_)) continue;
          sum += v;
          ++count;
        }
      coarse(x, y) = count ? static_cast<float>(sum / count) : fill_;
    }
  return Put(k + 1, coarse);
}

core::Status StreamingTiffWriter::Put(size_t k, const core::Raster<float>& tile) {
  Level& l = levels_[k];
  const core::Window w = tile.window().Intersect({0, 0, l.width, l.height});
  if (w.empty()) return core::Status::Ok();
  for (int64_t by = w.y0 / l.block_h; by <= (w.y1() - 1) / l.block_h; ++by) {
    for (int64_t bx = w.x0 / l.block_w; bx <= (w.x1() - 1) / l.block_w; ++bx) {
      const core::Window bw =
          core::Window{bx * l.block_w, by * l.block_h, l.block_w, l.block_h}.Intersect(
              {0, 0, l.width, l.height});
      const core::Window part = bw.Intersect(w);
      const int64_t id = by * l.blocks_x + bx;
      Pending& p = l.pending[id];
      if (p.pixels.empty()) p.pixels.assign(static_cast<size_t>(l.block_w * l.block_h), fill_);
      for (int64_t y = part.y0; y < part.y1(); ++y)
        std::copy_n(
            tile.row(y - tile.window().y0) + (part.x0 - tile.window().x0), part.width,
            p.pixels.data() + (y - by * l.block_h) * l.block_w + (part.x0 - bx * l.block_w));
      p.filled += part.area();
      peak_pending_ = std::max(peak_pending_, pending_bytes());
      if (p.filled >= bw.area()) {
        const std::vector<float> pixels = std::move(p.pixels);
        l.pending.erase(id);
        core::Status st = Complete(k, id, pixels);
        if (!st.ok()) return st;
      }
    }
  }
  return core::Status::Ok();
}

core::Status StreamingTiffWriter::Write(const core::Raster<float>& tile) {
  if (!ds_) return core::Status::Failure("internal: write after Finish");
  return Put(0, tile);
}

namespace {

// The COG driver's creation options for `o`.
CPLStringList CogOptions(const WriterOptions& o) {
  CPLStringList co;
  co.SetNameValue("COMPRESS", o.compress.c_str());
  co.SetNameValue("PREDICTOR", "YES");
  co.SetNameValue("BIGTIFF", "IF_SAFER");
  co.SetNameValue("BLOCKSIZE", std::to_string(o.block_size).c_str());
  co.SetNameValue("NUM_THREADS", "1");
  return co;
}

}  // namespace

core::Status StreamingTiffWriter::Finish() {
  if (!ds_) return core::Status::Failure("internal: Finish called twice");
  // Blocks some pixels of which were never written (not the case when the tiles cover the grid),
  // finest level first: completing one feeds the coarser levels.
  for (size_t k = 0; k < levels_.size(); ++k) {
    while (!levels_[k].pending.empty()) {
      auto it = levels_[k].pending.begin();
      const int64_t id = it->first;
      const std::vector<float> pixels = std::move(it->second.pixels);
      levels_[k].pending.erase(it);
      core::Status st = Complete(k, id, pixels);
      if (!st.ok()) return st;
    }
  }
  core::Status closed = core::CloseWritten(ds_, final_path_);
  ds_ = nullptr;
  if (!closed.ok()) return closed;
  if (!options_.cog) {
    finished_ = true;
    return core::CommitFile(tmp_path_, final_path_);
  }
  const std::string cog_tmp = final_path_ + ".partial.cog.tif";
  GDALDataset* src = static_cast<GDALDataset*>(GDALOpen(tmp_path_.c_str(), GA_ReadOnly));
  if (!src) return core::Status::Failure(tmp_path_ + ": cannot reopen the tiled output");
  GDALDriver* cog = GetGDALDriverManager()->GetDriverByName("COG");
  if (!cog) {
    GDALClose(src);
    return core::Status::Failure("GDAL has no COG driver (GDAL >= 3.1 needed)");
  }
  CPLStringList co = CogOptions(options_);
  // The overviews were streamed: copy them, never recompute (that pass reads whole block rows
  // of the full width and made memory grow with the scene).
  co.SetNameValue("OVERVIEWS", "FORCE_USE_EXISTING");
  GDALDataset* out = cog->CreateCopy(cog_tmp.c_str(), src, FALSE, co.List(), nullptr, nullptr);
  GDALClose(src);
  if (!out)
    return core::Status::Failure(final_path_ + ": COG conversion failed (" +
                                 std::string(CPLGetLastErrorMsg()) + ")");
  if (core::Status st = core::CloseWritten(out, final_path_); !st.ok()) return st;
  std::error_code ec;
  std::filesystem::remove(tmp_path_, ec);
  finished_ = true;
  return core::CommitFile(cog_tmp, final_path_);
}

core::Status StackAsCog(const std::vector<std::string>& bands, const std::string& final_path,
                        const WriterOptions& options) {
  core::InitGdal();
  std::vector<const char*> names;
  for (const std::string& b : bands) names.push_back(b.c_str());
  CPLStringList args;
  args.AddString("-separate");
  GDALBuildVRTOptions* vo = GDALBuildVRTOptionsNew(args.List(), nullptr);
  int usage_error = 0;
  GDALDatasetH vrt =
      GDALBuildVRT("", static_cast<int>(names.size()), nullptr, names.data(), vo, &usage_error);
  GDALBuildVRTOptionsFree(vo);
  if (!vrt)
    return core::Status::Failure(final_path + ": cannot stack the bands (" +
                                 std::string(CPLGetLastErrorMsg()) + ")");
  for (const auto& [k, v] : options.metadata) GDALSetMetadataItem(vrt, k.c_str(), v.c_str(), "");
  GDALDriver* cog = GetGDALDriverManager()->GetDriverByName("COG");
  const std::string tmp = final_path + ".partial.cog.tif";
  // The bands' streamed overviews are the VRT's implicit ones: the COG copies them.
  GDALDataset* out = cog ? cog->CreateCopy(tmp.c_str(), GDALDataset::FromHandle(vrt), FALSE,
                                           CogOptions(options).List(), nullptr, nullptr)
                         : nullptr;
  GDALClose(vrt);
  if (!out)
    return core::Status::Failure(final_path + ": COG conversion of the stacked bands failed (" +
                                 std::string(CPLGetLastErrorMsg()) + ")");
  if (core::Status st = core::CloseWritten(out, final_path); !st.ok()) return st;
  if (core::Status st = core::CommitFile(tmp, final_path); !st.ok()) return st;
  std::error_code ec;
  for (const std::string& b : bands) std::filesystem::remove(b, ec);
  return core::Status::Ok();
}

}  // namespace sat2dsm::tiling

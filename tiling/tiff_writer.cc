// Tiled BigTIFF streaming writer and COG finalisation.
#include "tiling/tiff_writer.h"

#include <cpl_string.h>
#include <gdal_priv.h>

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
  if (options.nodata) w->ds_->GetRasterBand(1)->SetNoDataValue(*options.nodata);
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

core::Status StreamingTiffWriter::Write(const core::Raster<float>& tile) {
  if (!ds_) return core::Status::Failure("internal: write after Finish");
  const core::Window& w = tile.window();
  const CPLErr err = ds_->GetRasterBand(1)->RasterIO(
      GF_Write, static_cast<int>(w.x0), static_cast<int>(w.y0), static_cast<int>(w.width),
      static_cast<int>(w.height), const_cast<float*>(tile.data()), static_cast<int>(w.width),
      static_cast<int>(w.height), GDT_Float32, 0, 0, nullptr);
  if (err != CE_None)
    return core::Status::Failure(final_path_ + ": write failed (" +
                                 std::string(CPLGetLastErrorMsg()) + "); is the disk full?");
  return core::Status::Ok();
}

core::Status StreamingTiffWriter::Finish() {
  if (!ds_) return core::Status::Failure("internal: Finish called twice");
  ds_->FlushCache();
  const CPLErr flush = CPLGetLastErrorType();
  GDALClose(ds_);
  ds_ = nullptr;
  if (flush == CE_Failure)
    return core::Status::Failure(final_path_ + ": write failed (" +
                                 std::string(CPLGetLastErrorMsg()) + ")");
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
  CPLStringList co;
  co.SetNameValue("COMPRESS", options_.compress.c_str());
  co.SetNameValue("PREDICTOR", "YES");
  co.SetNameValue("BIGTIFF", "IF_SAFER");
  co.SetNameValue("BLOCKSIZE", std::to_string(options_.block_size).c_str());
  co.SetNameValue("NUM_THREADS", "1");
  GDALDataset* out = cog->CreateCopy(cog_tmp.c_str(), src, FALSE, co.List(), nullptr, nullptr);
  GDALClose(src);
  if (!out)
    return core::Status::Failure(final_path_ + ": COG conversion failed (" +
                                 std::string(CPLGetLastErrorMsg()) + ")");
  GDALClose(out);
  std::error_code ec;
  std::filesystem::remove(tmp_path_, ec);
  finished_ = true;
  return core::CommitFile(cog_tmp, final_path_);
}

}  // namespace sat2dsm::tiling

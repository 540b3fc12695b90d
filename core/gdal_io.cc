// GDAL access for the whole engine.
#include "core/gdal_io.h"

#include <cpl_conv.h>
#include <cpl_string.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <mutex>

namespace sat2dsm::core {

void InitGdal() {
  static std::once_flag once;
  std::call_once(once, [] {
    GDALAllRegister();
    // Errors are reported through our own messages; keep GDAL's own console output quiet.
    CPLSetErrorHandler(CPLQuietErrorHandler);
  });
}

Result<Dataset> Dataset::Open(const std::string& path) {
  InitGdal();
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    if (path.rfind("/vsi", 0) != 0)
      return Status::Failure(path + ": no such file (check the path)");
  }
  CPLErrorReset();
  auto* ds = static_cast<GDALDataset*>(
      GDALOpenEx(path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, nullptr, nullptr, nullptr));
  if (ds == nullptr) {
    std::string why = CPLGetLastErrorMsg();
    if (why.empty()) why = "not a raster format GDAL can read";
    return Status::Failure(
        path + ": cannot open as a raster (" + why +
        "); give a GeoTIFF or another image GDAL reads (check it with gdalinfo)");
  }
  if (ds->GetRasterCount() < 1) {
    GDALClose(ds);
    return Status::Failure(path + ": the file has no raster band");
  }
  return Dataset(ds, path);
}

Dataset::Dataset(Dataset&& o) noexcept : ds_(o.ds_), path_(std::move(o.path_)) { o.ds_ = nullptr; }
Dataset& Dataset::operator=(Dataset&& o) noexcept {
  if (this != &o) {
    if (ds_) GDALClose(ds_);
    ds_ = o.ds_;
    path_ = std::move(o.path_);
    o.ds_ = nullptr;
  }
  return *this;
}
Dataset::~Dataset() {
  if (ds_) GDALClose(ds_);
}

int64_t Dataset::width() const { return ds_->GetRasterXSize(); }
int64_t Dataset::height() const { return ds_->GetRasterYSize(); }
int Dataset::bands() const { return ds_->GetRasterCount(); }

std::string Dataset::data_type() const {
  return GDALGetDataTypeName(ds_->GetRasterBand(1)->GetRasterDataType());
}

int Dataset::bit_depth() const {
  const char* nbits = ds_->GetRasterBand(1)->GetMetadataItem("NBITS", "IMAGE_STRUCTURE");
  if (nbits) return std::atoi(nbits);
  return GDALGetDataTypeSizeBits(ds_->GetRasterBand(1)->GetRasterDataType());
}

bool Dataset::has_geotransform() const {
  double gt[6];
  return ds_->GetGeoTransform(gt) == CE_None;
}

GeoTransform Dataset::geotransform() const {
  GeoTransform g;
  if (ds_->GetGeoTransform(g.c.data()) != CE_None)
    throw Error(path_ + ": the raster has no geotransform (it must be georeferenced)");
  return g;
}

std::string Dataset::projection_wkt() const {
  const char* wkt = ds_->GetProjectionRef();
  return wkt ? wkt : "";
}

int Dataset::epsg() const {
  const OGRSpatialReference* srs = ds_->GetSpatialRef();
  if (!srs) return 0;
  OGRSpatialReference copy(*srs);
  copy.AutoIdentifyEPSG();
  const char* code = copy.GetAuthorityCode(nullptr);
  return code ? std::atoi(code) : 0;
}

std::optional<double> Dataset::nodata(int band) const {
  int has = 0;
  const double v = ds_->GetRasterBand(std::max(band, 1))->GetNoDataValue(&has);
  if (!has) return std::nullopt;
  return v;
}

std::map<std::string, std::string> Dataset::metadata(const std::string& domain) const {
  std::map<std::string, std::string> out;
  char** md = ds_->GetMetadata(domain.empty() ? nullptr : domain.c_str());
  for (int i = 0; md && md[i]; ++i) {
    char* key = nullptr;
    const char* value = CPLParseNameValue(md[i], &key);
    if (key) {
      out[key] = value ? value : "";
      CPLFree(key);
    }
  }
  return out;
}

Raster<float> Dataset::ReadFloat(const Window& window, int band, float fill) const {
  if (band == kLuminanceBand) {
    Raster<float> r = ReadFloat(window, 1, fill);
    if (bands() < 3) return r;
    const Raster<float> g = ReadFloat(window, 2, fill);
    const Raster<float> b = ReadFloat(window, 3, fill);
    for (size_t i = 0; i < r.size(); ++i)
      r.data()[i] = Luminance(r.data()[i], g.data()[i], b.data()[i]);
    return r;
  }
  if (band < 1 || band > bands())
    throw Error(path_ + ": band " + std::to_string(band) + " does not exist");
  Raster<float> out(window, fill);
  const Window inside = window.Intersect(full_window());
  if (inside.empty()) return out;
  std::vector<float> buf(static_cast<size_t>(inside.area()));
  const CPLErr err = ds_->GetRasterBand(band)->RasterIO(
      GF_Read, static_cast<int>(inside.x0), static_cast<int>(inside.y0),
      static_cast<int>(inside.width), static_cast<int>(inside.height), buf.data(),
      static_cast<int>(inside.width), static_cast<int>(inside.height), GDT_Float32, 0, 0, nullptr);
  if (err != CE_None) throw Error(ReadFailedMessage(path_));
  for (int64_t y = 0; y < inside.height; ++y) {
    float* dst = out.row(inside.y0 - window.y0 + y) + (inside.x0 - window.x0);
    std::copy_n(buf.data() + y * inside.width, inside.width, dst);
  }
  return out;
}

std::string ReadFailedMessage(const std::string& path) {
  return path + ": read failed (" + std::string(CPLGetLastErrorMsg()) +
         "); the file is truncated or corrupt: check it with gdalinfo -checksum and copy it again";
}

Status SampledPercentiles(const std::vector<BandWindow>& bands, double q_lo, double q_hi,
                          double* lo, double* hi) {
  std::vector<float> v;
  std::string names;
  for (const BandWindow& bw : bands) {
    names += (names.empty() ? "" : ", ") + bw.path;
    const Window& w = bw.window;
    if (w.empty()) continue;
    Result<Dataset> ds = Dataset::Open(bw.path);
    if (!ds.ok()) return ds.status();
    const bool luminance = bw.band == kLuminanceBand && ds->bands() >= 3;
    const int sw = static_cast<int>(std::min<int64_t>(w.width, 1024));
    const int sh = static_cast<int>(std::min<int64_t>(w.height, 1024));
    // A decimated read decodes every block the sampled rows cross, i.e. the whole window: cheap
    // up to kDecimatedMaxPixels, minutes of one core for a 40000-px scene. Beyond, a grid of
    // kPatches x kPatches patches of kPatchPx pixels (the same 1 M samples, a few % of the
    // blocks).
    constexpr int64_t kDecimatedMaxPixels = int64_t{8192} * 8192;
    constexpr int kPatches = 16, kPatchPx = 64;
    const bool patches = w.area() > kDecimatedMaxPixels;
    const int pw = static_cast<int>(std::min<int64_t>(w.width, kPatchPx));
    const int ph = static_cast<int>(std::min<int64_t>(w.height, kPatchPx));
    // The window's samples, nodata as NaN.
    auto read = [&](int band, std::vector<float>& buf) {
      GDALRasterBand* b = ds->get()->GetRasterBand(band);
      if (!b) return Status::Failure(bw.path + ": no band " + std::to_string(band));
      if (!patches) {
        buf.resize(static_cast<size_t>(sw) * sh);
        if (b->RasterIO(GF_Read, static_cast<int>(w.x0), static_cast<int>(w.y0),
                        static_cast<int>(w.width), static_cast<int>(w.height), buf.data(), sw, sh,
                        GDT_Float32, 0, 0, nullptr) != CE_None)
          return Status::Failure(ReadFailedMessage(bw.path));
      } else {
        buf.resize(static_cast<size_t>(kPatches) * kPatches * pw * ph);
        float* dst = buf.data();
        for (int j = 0; j < kPatches; ++j)
          for (int i = 0; i < kPatches; ++i, dst += static_cast<size_t>(pw) * ph) {
            const int64_t x0 = std::clamp<int64_t>(
                w.x0 + (2 * i + 1) * w.width / (2 * kPatches) - pw / 2, w.x0, w.x1() - pw);
            const int64_t y0 = std::clamp<int64_t>(
                w.y0 + (2 * j + 1) * w.height / (2 * kPatches) - ph / 2, w.y0, w.y1() - ph);
            if (b->RasterIO(GF_Read, static_cast<int>(x0), static_cast<int>(y0), pw, ph, dst, pw,
                            ph, GDT_Float32, 0, 0, nullptr) != CE_None)
              return Status::Failure(ReadFailedMessage(bw.path));
          }
      }
      int has_nodata = 0;
      const double nd = b->GetNoDataValue(&has_nodata);
      if (has_nodata)
        for (float& x : buf)
          if (x == static_cast<float>(nd)) x = std::numeric_limits<float>::quiet_NaN();
      return Status::Ok();
    };
    std::vector<float> buf, g, b;
    if (Status st = read(luminance ? 1 : std::max(bw.band, 1), buf); !st.ok()) return st;
    if (luminance) {
      if (Status st = read(2, g); !st.ok()) return st;
      if (Status st = read(3, b); !st.ok()) return st;
      for (size_t i = 0; i < buf.size(); ++i) buf[i] = Luminance(buf[i], g[i], b[i]);
    }
    for (float x : buf)
      if (std::isfinite(x)) v.push_back(x);
  }
  if (v.size() < 16)
    return Status::Failure(names + ": no valid pixels over the area (all nodata?)");
  auto pct = [&](double q) {
    const size_t k =
        std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size() - 1)));
    std::nth_element(v.begin(), v.begin() + static_cast<ptrdiff_t>(k), v.end());
    return static_cast<double>(v[k]);
  };
  *lo = pct(q_lo);
  *hi = pct(q_hi);
  return Status::Ok();
}

Status CloseWritten(GDALDataset* ds, const std::string& path) {
  CPLErrorReset();
  GDALClose(ds);
  if (CPLGetLastErrorType() == CE_Failure || CPLGetLastErrorType() == CE_Fatal)
    return Status::Failure(path + ": write failed (" + std::string(CPLGetLastErrorMsg()) +
                           "); check that the disk has free space");
  return Status::Ok();
}

Status CommitFile(const std::string& from, const std::string& to) {
  std::error_code ec;
  std::filesystem::rename(from, to, ec);
  if (ec) return Status::Failure("cannot rename " + from + " to " + to + ": " + ec.message());
  const std::string aux_from = from + ".aux.xml";
  if (std::filesystem::exists(aux_from, ec)) std::filesystem::rename(aux_from, to + ".aux.xml", ec);
  return Status::Ok();
}

CPLStringList TiledFloatTiffOptions(int block_size, const std::string& compress,
                                    const char* bigtiff) {
  CPLStringList co;
  co.SetNameValue("TILED", "YES");
  co.SetNameValue("BLOCKXSIZE", std::to_string(block_size).c_str());
  co.SetNameValue("BLOCKYSIZE", std::to_string(block_size).c_str());
  co.SetNameValue("COMPRESS", compress.c_str());
  if (compress == "DEFLATE" || compress == "ZSTD" || compress == "LZW")
    co.SetNameValue("PREDICTOR", "3");
  co.SetNameValue("BIGTIFF", bigtiff);
  return co;
}

Status WriteGeoTiff(const std::string& path, const Raster<float>& raster,
                    const GeoTiffOptions& options) {
  InitGdal();
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  const std::string tmp = path + ".partial.tif";
  CPLStringList co = TiledFloatTiffOptions(options.block_size, options.compress, "IF_SAFER");
  GDALDataset* ds = drv->Create(tmp.c_str(), static_cast<int>(raster.width()),
                                static_cast<int>(raster.height()), 1, GDT_Float32, co.List());
  if (!ds)
    return Status::Failure(path + ": cannot create output (" + std::string(CPLGetLastErrorMsg()) +
                           "); check that the folder exists and is writable");
  if (options.transform) ds->SetGeoTransform(const_cast<double*>(options.transform->c.data()));
  if (!options.wkt.empty()) ds->SetProjection(options.wkt.c_str());
  for (const auto& [k, v] : options.metadata) ds->SetMetadataItem(k.c_str(), v.c_str());
  GDALRasterBand* band = ds->GetRasterBand(1);
  if (options.nodata) band->SetNoDataValue(*options.nodata);
  CPLErr err = band->RasterIO(GF_Write, 0, 0, static_cast<int>(raster.width()),
                              static_cast<int>(raster.height()), const_cast<float*>(raster.data()),
                              static_cast<int>(raster.width()), static_cast<int>(raster.height()),
                              GDT_Float32, 0, 0, nullptr);
  const std::string why = err != CE_None ? CPLGetLastErrorMsg() : "";
  Status closed = CloseWritten(ds, path);
  if (err != CE_None || !closed.ok()) {
    std::error_code ec;
    std::filesystem::remove(tmp, ec);
    return err != CE_None ? Status::Failure(path + ": write failed (" + why +
                                            "); check that the disk has free space")
                          : closed;
  }
  return CommitFile(tmp, path);
}

}  // namespace sat2dsm::core

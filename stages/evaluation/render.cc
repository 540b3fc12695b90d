// PNG output through GDAL's PNG driver (an in-memory raster encoded into /vsimem/, then written
// atomically).
#include "stages/evaluation/render.h"

#include <cpl_vsi.h>
#include <gdal_priv.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <vector>

#include "core/file_io.h"
#include "core/gdal_io.h"

namespace sat2dsm::evaluation {

core::Result<std::string> EncodePng(int64_t w, int64_t h, int bands,
                                    const std::vector<uint8_t>& pixels) {
  if ((bands != 1 && bands != 3) || w <= 0 || h <= 0 ||
      pixels.size() != static_cast<size_t>(w * h * bands))
    return core::Status::Failure("internal: a PNG needs 1 or 3 bands of w x h bytes");
  core::InitGdal();
  GDALDriver* mem = GetGDALDriverManager()->GetDriverByName("MEM");
  GDALDriver* png = GetGDALDriverManager()->GetDriverByName("PNG");
  if (!png) return core::Status::Failure("GDAL has no PNG driver; cannot encode a picture");
  GDALDataset* ds =
      mem->Create("", static_cast<int>(w), static_cast<int>(h), bands, GDT_Byte, nullptr);
  int band_list[3] = {1, 2, 3};
  CPLErr err =
      ds->RasterIO(GF_Write, 0, 0, static_cast<int>(w), static_cast<int>(h),
                   const_cast<uint8_t*>(pixels.data()), static_cast<int>(w), static_cast<int>(h),
                   GDT_Byte, bands, band_list, bands, bands * w, 1, nullptr);
  if (err != CE_None) {
    GDALClose(ds);
    return core::Status::Failure("internal: cannot fill the picture");
  }
  // A name of its own per call: /vsimem/ is one namespace for the whole process.
  static std::atomic<int64_t> serial{0};
  const std::string name = "/vsimem/sat2dsm_png_" + std::to_string(serial++) + ".png";
  CPLErrorReset();
  GDALDataset* out = png->CreateCopy(name.c_str(), ds, FALSE, nullptr, nullptr, nullptr);
  GDALClose(ds);
  if (!out) {
    const std::string why = CPLGetLastErrorMsg();
    VSIUnlink(name.c_str());
    return core::Status::Failure("cannot encode the PNG (" + why + ")");
  }
  GDALClose(out);
  vsi_l_offset size = 0;
  GByte* bytes = VSIGetMemFileBuffer(name.c_str(), &size, FALSE);
  std::string result(reinterpret_cast<const char*>(bytes), static_cast<size_t>(size));
  VSIUnlink(name.c_str());
  VSIUnlink((name + ".aux.xml").c_str());
  return result;
}

namespace {

core::Status WriteRgbPng(const std::string& path, int64_t w, int64_t h,
                         const std::vector<uint8_t>& rgb) {
  core::Result<std::string> png = EncodePng(w, h, 3, rgb);
  if (!png.ok()) return core::Status::Failure(path + ": " + png.message());
  return core::WriteFileAtomic(path, *png);
}

}  // namespace

core::Raster<float> Hillshade(const DemGrid& grid, double azimuth_deg, double altitude_deg) {
  const SlopeAspect sa = ComputeSlopeAspect(grid);
  core::Raster<float> out(grid.width(), grid.height(), NAN);
  const double zen = (90 - altitude_deg) * M_PI / 180, az = azimuth_deg * M_PI / 180;
  for (size_t k = 0; k < out.size(); ++k) {
    const float s = sa.slope_deg.data()[k];
    if (std::isnan(s)) continue;
    const double sl = s * M_PI / 180, asp = sa.aspect_deg.data()[k] * M_PI / 180;
    const double v =
        std::cos(zen) * std::cos(sl) + std::sin(zen) * std::sin(sl) * std::cos(az - asp);
    out.data()[k] = static_cast<float>(std::clamp(v, 0.0, 1.0));
  }
  return out;
}

std::vector<uint8_t> ErrorMapRgb(const core::Raster<float>& error, double range_m) {
  std::vector<uint8_t> rgb(error.size() * 3, 0);
  for (size_t k = 0; k < error.size(); ++k) {
    const float e = error.data()[k];
    if (std::isnan(e)) continue;
    const double t = std::clamp(e / range_m, -1.0, 1.0);
    const auto fade = static_cast<uint8_t>(std::lround(255 * (1 - std::fabs(t))));
    uint8_t* px = &rgb[3 * k];
    if (t >= 0) {
      px[0] = 255, px[1] = fade, px[2] = fade;  // red above the truth
    } else {
      px[0] = fade, px[1] = fade, px[2] = 255;  // blue below
    }
  }
  return rgb;
}

core::Status WriteErrorMapPng(const std::string& path, const core::Raster<float>& error,
                              double range_m) {
  if (!(range_m > 0)) return core::Status::Failure("error map range must be > 0 metres");
  return WriteRgbPng(path, error.width(), error.height(), ErrorMapRgb(error, range_m));
}

std::vector<uint8_t> HillshadeRgb(const DemGrid& grid) {
  const core::Raster<float> hs = Hillshade(grid);
  std::vector<uint8_t> rgb(hs.size() * 3, 0);
  for (size_t k = 0; k < hs.size(); ++k) {
    const float v = hs.data()[k];
    if (std::isnan(v)) continue;
    const auto g = static_cast<uint8_t>(1 + std::lround(254 * v));
    rgb[3 * k] = rgb[3 * k + 1] = rgb[3 * k + 2] = g;
  }
  return rgb;
}

core::Status WriteHillshadePng(const std::string& path, const DemGrid& grid) {
  return WriteRgbPng(path, grid.width(), grid.height(), HillshadeRgb(grid));
}

}  // namespace sat2dsm::evaluation

// PNG output through GDAL's PNG driver (an in-memory RGB raster copied out, temp + rename).
#include "stages/evaluation/render.h"

#include <gdal_priv.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <vector>

#include "core/gdal_io.h"

namespace sat2dsm::evaluation {
namespace {

core::Status WriteRgbPng(const std::string& path, int64_t w, int64_t h,
                         const std::vector<uint8_t>& rgb) {
  core::InitGdal();
  GDALDriver* mem = GetGDALDriverManager()->GetDriverByName("MEM");
  GDALDriver* png = GetGDALDriverManager()->GetDriverByName("PNG");
  if (!png) return core::Status::Failure("GDAL has no PNG driver; cannot write " + path);
  GDALDataset* ds = mem->Create("", static_cast<int>(w), static_cast<int>(h), 3, GDT_Byte, nullptr);
  int bands[3] = {1, 2, 3};
  CPLErr err = ds->RasterIO(GF_Write, 0, 0, static_cast<int>(w), static_cast<int>(h),
                            const_cast<uint8_t*>(rgb.data()), static_cast<int>(w),
                            static_cast<int>(h), GDT_Byte, 3, bands, 3, 3 * w, 1, nullptr);
  if (err != CE_None) {
    GDALClose(ds);
    return core::Status::Failure("internal: cannot fill the picture for " + path);
  }
  const std::string tmp = path + ".partial.png";
  CPLErrorReset();
  GDALDataset* out = png->CreateCopy(tmp.c_str(), ds, FALSE, nullptr, nullptr, nullptr);
  GDALClose(ds);
  std::error_code ec;
  if (!out) {
    const std::string why = CPLGetLastErrorMsg();
    std::filesystem::remove(tmp, ec);
    return core::Status::Failure(path + ": cannot write the PNG (" + why +
                                 "); check that the folder exists, is writable and has free space");
  }
  if (core::Status st = core::CloseWritten(out, path); !st.ok()) {
    std::filesystem::remove(tmp, ec);
    return st;
  }
  std::filesystem::remove(tmp + ".aux.xml", ec);
  return core::CommitFile(tmp, path);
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

core::Status WriteErrorMapPng(const std::string& path, const core::Raster<float>& error,
                              double range_m) {
  if (!(range_m > 0)) return core::Status::Failure("error map range must be > 0 metres");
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
  return WriteRgbPng(path, error.width(), error.height(), rgb);
}

core::Status WriteHillshadePng(const std::string& path, const DemGrid& grid) {
  const core::Raster<float> hs = Hillshade(grid);
  std::vector<uint8_t> rgb(hs.size() * 3, 0);
  for (size_t k = 0; k < hs.size(); ++k) {
    const float v = hs.data()[k];
    if (std::isnan(v)) continue;
    const auto g = static_cast<uint8_t>(1 + std::lround(254 * v));
    rgb[3 * k] = rgb[3 * k + 1] = rgb[3 * k + 2] = g;
  }
  return WriteRgbPng(path, hs.width(), hs.height(), rgb);
}

}  // namespace sat2dsm::evaluation

// Decimated reads through GDAL's RasterIO (buffer smaller than the window) and colour mappings.
#include "stages/report/preview.h"

#include <fmt/format.h>
#include <gdal_priv.h>

#include <algorithm>
#include <array>
#include <cmath>

#include "core/gdal_io.h"

namespace sat2dsm::stages::report {

core::Result<Preview> ReadPreview(const std::string& path, int64_t max_px) {
  core::Result<core::Dataset> ds = core::Dataset::Open(path);
  if (!ds.ok()) return ds.status();
  if (!ds->has_geotransform())
    return core::Status::Failure(path +
                                 ": the raster has no geotransform; the report needs "
                                 "georeferenced rasters");
  Preview p;
  p.full_width = ds->width();
  p.full_height = ds->height();
  p.factor = static_cast<int>(
      std::max<int64_t>(1, (std::max(p.full_width, p.full_height) + max_px - 1) / max_px));
  const int64_t w = std::max<int64_t>(1, p.full_width / p.factor);
  const int64_t h = std::max<int64_t>(1, p.full_height / p.factor);
  // The whole raster into a w x h buffer: cells of factor x factor, the remainder columns/rows
  // of the last cells are dropped from the extent by the transform below.
  p.grid.z = core::Raster<float>(w, h, 0.0f);
  GDALRasterIOExtraArg extra;
  INIT_RASTERIO_EXTRA_ARG(extra);
  extra.eResampleAlg = GRIORA_NearestNeighbour;
  const CPLErr err = ds->get()->GetRasterBand(1)->RasterIO(
      GF_Read, 0, 0, static_cast<int>(w * p.factor), static_cast<int>(h * p.factor),
      p.grid.z.data(), static_cast<int>(w), static_cast<int>(h), GDT_Float32, 0, 0, &extra);
  if (err != CE_None) return core::Status::Failure(core::ReadFailedMessage(path));
  if (const std::optional<double> nd = ds->nodata(); nd && !std::isnan(*nd))
    for (float& z : p.grid.z.values())
      if (z == static_cast<float>(*nd)) z = std::numeric_limits<float>::quiet_NaN();
  p.grid.transform = ds->geotransform();
  for (const int k : {1, 2, 4, 5}) p.grid.transform.c[static_cast<size_t>(k)] *= p.factor;
  p.grid.wkt = ds->projection_wkt();
  p.grid.name = path;
  return p;
}

std::vector<uint8_t> StretchGrey(const core::Raster<float>& values) {
  std::vector<float> finite;
  for (const float v : values.values())
    if (std::isfinite(v)) finite.push_back(v);
  std::vector<uint8_t> grey(values.size(), 0);
  if (finite.empty()) return grey;
  auto pct = [&](double q) {
    const size_t i = static_cast<size_t>(q * static_cast<double>(finite.size() - 1));
    std::nth_element(finite.begin(), finite.begin() + static_cast<std::ptrdiff_t>(i), finite.end());
    return static_cast<double>(finite[i]);
  };
  const double lo = pct(0.005), hi = pct(0.995);
  const double gain = hi > lo ? 254.0 / (hi - lo) : 0;
  for (size_t i = 0; i < values.size(); ++i) {
    const float v = values.data()[i];
    if (std::isfinite(v))
      grey[i] = static_cast<uint8_t>(1 + std::lround(std::clamp((v - lo) * gain, 0.0, 254.0)));
  }
  return grey;
}

namespace {

// Light (1 pair) to dark blue (max_count pairs): the luminance falls with the count, so the map
// reads in grey print too.
std::array<uint8_t, 3> CountColourRgb(int count, int max_count) {
  static constexpr std::array<double, 3> kLight = {198, 219, 239}, kDark = {8, 48, 107};
  const double t = max_count <= 1 ? 0.5 : static_cast<double>(count - 1) / (max_count - 1);
  std::array<uint8_t, 3> c{};
  for (size_t k = 0; k < 3; ++k)
    c[k] = static_cast<uint8_t>(
        std::lround(kLight[k] + std::clamp(t, 0.0, 1.0) * (kDark[k] - kLight[k])));
  return c;
}

}  // namespace

std::vector<uint8_t> CountRgb(const core::Raster<float>& count, int max_count) {
  std::vector<uint8_t> rgb(count.size() * 3, 0);
  for (size_t i = 0; i < count.size(); ++i) {
    const float c = count.data()[i];
    if (!std::isfinite(c)) continue;
    const int n = static_cast<int>(std::lround(c));
    const std::array<uint8_t, 3> col =
        n <= 0 ? std::array<uint8_t, 3>{150, 150, 150} : CountColourRgb(n, max_count);
    std::copy(col.begin(), col.end(), rgb.begin() + static_cast<std::ptrdiff_t>(3 * i));
  }
  return rgb;
}

std::string CountColour(int count, int max_count) {
  const std::array<uint8_t, 3> c = CountColourRgb(count, max_count);
  return fmt::format("#{:02x}{:02x}{:02x}", c[0], c[1], c[2]);
}

std::string Base64(const std::string& bytes) {
  static constexpr char kAlphabet[] =
      "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v = static_cast<uint8_t>(bytes[i]) << 16 |
                       static_cast<uint8_t>(bytes[i + 1]) << 8 | static_cast<uint8_t>(bytes[i + 2]);
    for (const int s : {18, 12, 6, 0}) out += kAlphabet[(v >> s) & 63];
  }
  if (i < bytes.size()) {
    uint32_t v = static_cast<uint8_t>(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= static_cast<uint8_t>(bytes[i + 1]) << 8;
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

std::string PngDataUri(const std::string& png) { return "data:image/png;base64," + Base64(png); }

}  // namespace sat2dsm::stages::report

// Thin RAII layer over GDAL: open with clear errors, windowed reads, safe (temp + rename) writes.
#pragma once

#include <cpl_string.h>

#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/geotransform.h"
#include "core/raster.h"
#include "core/status.h"
#include "core/window.h"

class GDALDataset;

namespace sat2dsm::core {

// Registers GDAL drivers once per process; every entry point that touches GDAL calls it.
void InitGdal();

// The band number that reads an image's luminance (every band argument below accepts it):
// 0.299 R + 0.587 G + 0.114 B of bands 1-3 (Rec. 601) for images of 3 or more bands, band 1 for
// one or two bands. Multi-band views (e.g. WorldView RGB crops) are matched on it.
inline constexpr int kLuminanceBand = 0;
inline float Luminance(float r, float g, float b) {
  return static_cast<float>(0.299 * r + 0.587 * g + 0.114 * b);
}

class Dataset {
 public:
  // Opens a raster read-only. Errors name the file and say why it is not usable.
  static Result<Dataset> Open(const std::string& path);

  Dataset(Dataset&&) noexcept;
  Dataset& operator=(Dataset&&) noexcept;
  ~Dataset();

  const std::string& path() const { return path_; }
  int64_t width() const;
  int64_t height() const;
  int bands() const;
  // GDAL data type name of band 1 (e.g. "UInt16").
  std::string data_type() const;
  // Bits per sample: NBITS metadata when present (e.g. 11 or 12), else the type's size.
  int bit_depth() const;
  bool has_geotransform() const;
  GeoTransform geotransform() const;
  std::string projection_wkt() const;
  // EPSG code of the CRS when it has one, else 0.
  int epsg() const;
  std::optional<double> nodata(int band = 1) const;  // kLuminanceBand: band 1's
  std::map<std::string, std::string> metadata(const std::string& domain = "") const;
  Window full_window() const { return {0, 0, width(), height()}; }

  // Reads `window` of `band` (1-based, or kLuminanceBand) as float; parts outside the image are
  // `fill`. A failed read (truncated or corrupt file) throws core::Error with ReadFailedMessage.
  Raster<float> ReadFloat(const Window& window, int band = 1, float fill = 0.0f) const;

  GDALDataset* get() const { return ds_; }

 private:
  Dataset(GDALDataset* ds, std::string path) : ds_(ds), path_(std::move(path)) {}
  GDALDataset* ds_ = nullptr;
  std::string path_;
};

// The error for a failed pixel read of `path` (just after the GDAL call): GDAL's reason and what
// to do about a file that opens but whose pixels cannot be decoded.
std::string ReadFailedMessage(const std::string& path);

struct GeoTiffOptions {
  std::string wkt;  // CRS as WKT; empty for none
  std::optional<GeoTransform> transform;
  std::optional<double> nodata;  // written as the band's nodata value
  int block_size = 256;          // internal tile size in pixels
  std::string compress = "DEFLATE";
  std::map<std::string, std::string> metadata;  // default-domain metadata items
};

// Writes a single-band float32 tiled GeoTIFF. The file appears under `path` only when complete
// (written to a temporary name in the same folder, then renamed).
Status WriteGeoTiff(const std::string& path, const Raster<float>& raster,
                    const GeoTiffOptions& options);

// GTiff creation options for a tiled single-band float output: square `block_size` tiles,
// `compress` (with the floating-point predictor for DEFLATE/ZSTD/LZW) and BIGTIFF=`bigtiff`.
// The one place that knows how the engine's float GeoTIFFs are laid out.
CPLStringList TiledFloatTiffOptions(int block_size, const std::string& compress,
                                    const char* bigtiff);

// One band of a raster over a window, for SampledPercentiles.
struct BandWindow {
  std::string path;
  int band = 1;   // 1-based, or kLuminanceBand
  Window window;  // pixels of that raster; empty = left out
};

// Joint percentiles `q_lo` and `q_hi` (fractions, 0..1) of the valid values (finite, not the
// band's nodata) of every band over its window, each read decimated to at most 1024 x 1024
// samples (windows above 8192 x 8192 pixels: 16 x 16 patches of 64 x 64 pixels, so that a
// WorldView-size scene is not decoded whole): a scene-wide grey-level range in one cheap pass (a
// per-tile range would seam).
Status SampledPercentiles(const std::vector<BandWindow>& bands, double q_lo, double q_hi,
                          double* lo, double* hi);

// Closes a dataset opened for writing and reports whether its last blocks reached the disk
// (GDALClose flushes them; a full disk or a file size limit shows up only there). The error names
// `path` (the product the dataset becomes).
Status CloseWritten(GDALDataset* ds, const std::string& path);

// Renames `from` to `to` (and GDAL sidecars such as .aux.xml) atomically where possible.
Status CommitFile(const std::string& from, const std::string& to);

}  // namespace sat2dsm::core

// Orthorectification: an image resampled onto a UTM grid through its RPC and a DEM, tile by tile
// through the tiling engine. The same product as `gdalwarp -rpc -to RPC_DEM=DEM.tif` (bilinear
// DEM interpolation, the chosen image kernel); later the fusion's orthophoto.
#pragma once

#include <array>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "core/rpc.h"
#include "core/status.h"
#include "tiling/engine.h"
#include "tiling/footprint.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::ortho {

enum class Resampling { kNearest, kBilinear };

// Kernel radius in source pixels beyond the whole-pixel bounding box of the sample points: the
// halo the footprint adds. Bilinear reads floor(c - 0.5) .. floor(c - 0.5) + 1, one pixel beyond
// the box; nearest reads floor(c), which leaves the box only when c lands on its far edge, so it
// also needs 1.
int64_t KernelRadius(Resampling r);
core::Result<Resampling> ParseResampling(const std::string& name);

// Bilinear at continuous position (c, r) of `img` (a window of a grid of extent `extent`), GDAL
// convention (pixel centres at k + 0.5), with renormalised weights over the valid neighbours as
// GDAL's warper does. NaN when (c, r) lies outside `extent` or no neighbour has a value.
float Bilinear(const core::Raster<float>& img, const core::Window& extent, double c, double r);

struct OrthoOptions {
  std::string image;  // input image with an RPC (GeoTIFF tags, .RPB, ...)
  int band = 1;       // 1-based band of `image`, or 0: its luminance
  // Every band of `image` (colours kept): `out` has as many bands (`band` is then unused).
  bool all_bands = false;
  std::string dem;        // DEM GeoTIFF; heights above the WGS84 ellipsoid (what RPCs use)
  std::string out;        // output COG (Float32, NaN = no value)
  double resolution = 0;  // metres per output pixel; 0 = the DEM's own pixel size
  // Output grid extent in metres in `epsg`; unset = the DEM's extent and grid.
  std::optional<std::array<double, 4>> aoi;  // xmin, ymin, xmax, ymax
  int epsg = 0;  // output CRS; 0 = the DEM's (which must then be projected)
  Resampling resampling = Resampling::kBilinear;
  std::string report;  // run report JSON path; empty = next to `out` (.report.json)
  // Folder with <image stem>.RPB (`sat2dsm orient --out DIR`): the corrected RPC is used instead
  // of the image's own. Empty = the image's own RPC.
  std::string orientation;

  core::Status Validate() const;
};

// The stage proper. Sources: the image (id `image_source`) and the DEM (id `dem_source`), both
// registered with the engine. Heights are the DEM bilinearly interpolated at each output pixel
// centre (GDAL's RPC_DEMINTERPOLATION=bilinear, pixel-centre convention); the image value is the
// chosen kernel at the projected position. A pixel is NaN when the DEM has no value there or the
// position falls outside the image.
class OrthoStage : public tiling::SourceStage {
 public:
  struct Geometry {
    tiling::OutputGrid grid;
    core::RpcCamera camera;
    int image_source = 0;
    core::Window image_extent;
    int dem_source = 1;
    core::GeoTransform dem_transform;
    core::Window dem_extent;
    std::string dem_wkt;
    double h_min = 0, h_max = 0;  // metres: the DEM's range over the scene (planning pass)
  };
  OrthoStage(Geometry geometry, Resampling resampling);

  std::string name() const override { return "ortho"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;
  size_t ScratchBytes(const core::Window& out) const override;

 private:
  Geometry g_;
  Resampling resampling_;
  // Footprints are computed in the single-threaded planning pass; keep the transforms for it.
  mutable std::mutex plan_mutex_;
  std::unique_ptr<tiling::CrsTransform> plan_lonlat_, plan_dem_;
};

// Everything `sat2dsm ortho` does: grid from the options, planning, engine run, COG, report.
core::Result<tiling::RunReport> RunOrtho(const OrthoOptions& options,
                                         const tiling::EngineOptions& engine);

// Builds the engine sources and the stage for `options` (shared by RunOrtho and the tests, which
// run the same pipeline into memory).
struct OrthoSetup {
  std::unique_ptr<tiling::Engine> engine;
  std::unique_ptr<OrthoStage> stage;
  // With all_bands on an image of several bands: bands 2.. (`stage` is band 1), and the node
  // that stacks the bands of a tile as layers.
  std::vector<std::unique_ptr<OrthoStage>> band_stages;
  std::unique_ptr<tiling::FusionStage> stack;
  tiling::OutputGrid grid;
};
core::Result<OrthoSetup> PrepareOrtho(const OrthoOptions& options,
                                      const tiling::EngineOptions& engine);

}  // namespace sat2dsm::stages::ortho

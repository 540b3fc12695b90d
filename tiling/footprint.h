// Footprint propagation from ground to image: which window of a view (through its RPC) or of a
// georeferenced raster (a DEM) a window of the output grid needs. GDAL-warper style: sample the
// window's edges and an interior grid through the transform, take the bounding box, and let the
// caller pad by its kernel radius (SourceRequest::halo).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "core/geotransform.h"
#include "core/rpc.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

class OGRCoordinateTransformation;

namespace sat2dsm::tiling {

// One CRS -> another, x/y order in both; an empty WKT on either side is WGS84 lon/lat degrees
// (the default target). Not thread-safe (PROJ contexts): keep one per thread, e.g. in
// Scratch::Object.
class CrsTransform {
 public:
  // Throws core::Error naming the CRS when PROJ cannot build the transformation.
  explicit CrsTransform(const std::string& from_wkt, const std::string& to_wkt = "");
  ~CrsTransform();
  CrsTransform(const CrsTransform&) = delete;
  CrsTransform& operator=(const CrsTransform&) = delete;
  // In place; points that fail become NaN. Identity transformations copy nothing.
  void Transform(size_t n, double* x, double* y) const;
  bool identity() const { return identity_; }

 private:
  std::unique_ptr<OGRCoordinateTransformation> ct_;
  bool identity_ = false;
};

// Pixel centres of `out` sampled for footprints: every edge pixel up to `edge_step` apart (corners
// always included) plus an interior grid `interior_step` apart, where the mapping may bend.
void SampleWindowCentres(const OutputGrid& grid, const core::Window& out, int edge_step,
                         int interior_step, std::vector<double>& x, std::vector<double>& y);

// Bounding box (pixels, GDAL convention) of continuous coordinates, as whole pixels
// [floor(min), ceil(max)); NaN samples are ignored; empty when none is finite.
core::Window BoundingWindow(const std::vector<double>& col, const std::vector<double>& row);

// The image window of `camera` that output window `out` needs for heights in [h_min, h_max]
// metres: the sampled pixel centres projected at h_min, the middle and h_max. `lonlat` maps the
// grid CRS to WGS84 lon/lat. `image` is the view's extent: the request is clipped to it, and its
// core is empty when the view does not see the window (all projections outside or invalid).
SourceRequest RpcFootprint(const core::RpcCamera& camera, const OutputGrid& grid,
                           const CrsTransform& lonlat, const core::Window& out, double h_min,
                           double h_max, int64_t kernel_radius, const core::Window& image,
                           int source);

// The window of a georeferenced raster (geotransform `raster_gt`, extent `raster`) that output
// window `out` needs; `to_raster` maps the grid CRS to the raster's CRS.
SourceRequest RasterFootprint(const core::GeoTransform& raster_gt, const core::Window& raster,
                              const OutputGrid& grid, const CrsTransform& to_raster,
                              const core::Window& out, int64_t kernel_radius, int source);

}  // namespace sat2dsm::tiling

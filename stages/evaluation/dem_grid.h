// DemGrid: a georeferenced height raster in memory (NaN = no data), and the GDAL operations the
// evaluation needs on it: loading, resampling onto another grid with a planimetric shift, and
// ground-metric slope/aspect.
#pragma once

#include <string>

#include "core/geotransform.h"
#include "core/raster.h"
#include "core/status.h"

namespace sat2dsm::evaluation {

struct DemGrid {
  core::Raster<float> z;  // heights in metres; NaN marks cells without a value
  core::GeoTransform transform;
  std::string wkt;   // CRS as WKT; empty when the grid has no CRS (a pure pixel grid)
  std::string name;  // file path or label, used in error messages

  int64_t width() const { return z.width(); }
  int64_t height() const { return z.height(); }
};

// Reads band 1 of a georeferenced raster as float; the band's nodata value becomes NaN.
core::Result<DemGrid> LoadDem(const std::string& path);

// Like LoadDem, but only the part of the raster under `over` (its footprint in this raster's CRS,
// grown by `margin_cells` of `over`'s cells), the transform moved to that window: all that
// ResampleOnto(result, *over, shift) reads for any shift within the margin (the evaluation's
// alignment searches +-10 cells, then refines), so a whole-scene DSM compared with a 1 km truth
// reads 1 km, not the scene (a 40000-px DSM is 6.7 GB as float). No overlap, or `over` null or
// empty: the whole raster.
core::Result<DemGrid> LoadDemOver(const std::string& path, const DemGrid* over,
                                  int margin_cells = 64);

// A planimetric shift in the target grid's CRS units (x east, y north for north-up grids).
struct GeoShift {
  double x = 0;
  double y = 0;
};

// Resamples `src` onto the grid of `target` (same size, transform and CRS as `target`; values of
// `target` are not used) after moving `src` by `shift`: out(p) = src(p - shift), bilinear between
// source cell centres. Target cell centres are mapped to source pixels by GDAL's transformer
// (GDALCreateGenImgProjTransformer3: reprojection through PROJ when both CRSs are known and
// differ; the two geotransforms otherwise). Missing or outside source cells drop out and the
// valid neighbours' weights are renormalised; a cell is NaN when they carry less than half the
// bilinear weight. On the same grid, or one offset by whole cells, nothing is interpolated: each
// cell is its source cell's value (NaN where that is missing).
core::Result<DemGrid> ResampleOnto(const DemGrid& src, const DemGrid& target,
                                   const GeoShift& shift = {});

// Checks that `dsm` can be compared with `truth`: CRSs compatible (both known, or both absent)
// and extents overlapping. The messages name both grids and say what to do.
core::Status CheckComparable(const DemGrid& dsm, const DemGrid& truth);

// Ground size of one pixel in metres (x along columns, y along rows) at row `row`, for grids in a
// geographic CRS (degrees) or a projected one (its linear unit); pixel units when no CRS.
struct PixelMetres {
  double x = 1;
  double y = 1;
};
PixelMetres GroundPixelSize(const DemGrid& grid, double row);

// Fills the grid's cells without a value by GDAL's FillNodata (inverse distance weighting of the
// valid cells found along rays out to `max_distance_cells`, no smoothing), in place. Cells with no
// valid cell within that distance stay NaN. Returns how many cells were filled. For evaluating a
// DSM on every truth cell, as the seed does ("the RMSE of all the points"): a DSM with holes is
// otherwise scored on its valid cells only, which leaves its hardest cells out.
core::Result<int64_t> FillHoles(DemGrid& grid, double max_distance_cells);

// True when the grid's CRS is geographic (units are degrees).
bool IsGeographic(const DemGrid& grid);

// Slope (degrees) and aspect (degrees clockwise from north, the downslope direction) by Horn's
// 3x3 operator on ground metres. NaN only where the cell itself has no height; missing
// neighbours (edges, nodata) take the centre value.
struct SlopeAspect {
  core::Raster<float> slope_deg;
  core::Raster<float> aspect_deg;
};
SlopeAspect ComputeSlopeAspect(const DemGrid& grid);

}  // namespace sat2dsm::evaluation

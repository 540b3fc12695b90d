// The output grid (a north-up UTM raster chosen from an AOI or taken from a DEM) and its cut into
// tiles: core windows that partition the grid, each grown by the halo its stages' footprints need.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/geotransform.h"
#include "core/status.h"
#include "core/window.h"

namespace sat2dsm::tiling {

// A georeferenced raster grid: pixel (col, row) -> CRS coordinates through `transform`.
struct OutputGrid {
  core::GeoTransform transform;
  int64_t width = 0;
  int64_t height = 0;
  int epsg = 0;     // EPSG code of the CRS (0 when only `wkt` is known)
  std::string wkt;  // CRS as WKT (always set)

  core::Window full_window() const { return {0, 0, width, height}; }
  // CRS coordinates of the centre of pixel (col, row).
  void PixelCentre(int64_t col, int64_t row, double& x, double& y) const {
    transform.PixelToGeo(col + 0.5, row + 0.5, x, y);
  }
};

// The UTM (or any projected EPSG) grid of [xmin, xmax] x [ymin, ymax] metres at `resolution`
// metres: exactly the AOI, from its origin (xmin, ymax): a 256 m AOI at 0.5 m is 512 cells (a
// side that is not a whole number of cells is rounded up, so the grid covers the AOI). Grids of
// AOIs whose origins differ by whole cells line up cell for cell.
core::Result<OutputGrid> GridFromAoi(double xmin, double ymin, double xmax, double ymax,
                                     double resolution, int epsg);

// The UTM zone EPSG code (WGS84, 326xx north / 327xx south) containing lon, lat (degrees).
int UtmEpsgForLonLat(double lon_deg, double lat_deg);

// WKT of an EPSG code; Error naming the code when PROJ does not know it.
core::Result<std::string> WktFromEpsg(int epsg);

struct Tile {
  int64_t id = 0;   // row-major index in the tile grid
  int64_t col = 0;  // tile column / row in the tile grid
  int64_t row = 0;
  core::Window core;  // the pixels this tile writes (the cores partition the grid)
};

// The regular cut of a grid into tiles of `tile_size` x `tile_size` pixels (the last row and
// column are smaller). Halos are not stored here: they come from the stages' footprints of each
// core window (see Engine), so they are never hand-set.
class TileGrid {
 public:
  TileGrid(int64_t width, int64_t height, int64_t tile_size);
  int64_t tiles_x() const { return tiles_x_; }
  int64_t tiles_y() const { return tiles_y_; }
  int64_t count() const { return tiles_x_ * tiles_y_; }
  int64_t tile_size() const { return tile_size_; }
  Tile At(int64_t id) const;
  std::vector<Tile> All() const;
  // Tile ids in band order: the grid is cut into vertical bands of `band_tiles` tile columns
  // (the last one narrower), walked band after band, row-major inside a band. The tiles in flight
  // then reuse the blocks of a band at most `band_tiles` wide, so the blocks worth caching (and the
  // writer's partial blocks) are bounded whatever the scene width. band_tiles <= 0 or >= tiles_x()
  // is plain row-major order.
  std::vector<int64_t> BandOrder(int64_t band_tiles) const;

 private:
  int64_t width_, height_, tile_size_, tiles_x_, tiles_y_;
};

}  // namespace sat2dsm::tiling

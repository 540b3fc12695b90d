// Output grids from AOIs and their regular tiling.
#include "tiling/tile_grid.h"

#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>

#include "core/gdal_io.h"

namespace sat2dsm::tiling {

core::Result<std::string> WktFromEpsg(int epsg) {
  core::InitGdal();
  OGRSpatialReference srs;
  if (epsg <= 0 || srs.importFromEPSG(epsg) != OGRERR_NONE)
    return core::Status::Failure("--epsg " + std::to_string(epsg) +
                                 ": unknown EPSG code (use e.g. 32631 for UTM zone 31N)");
  if (!srs.IsProjected())
    return core::Status::Failure("--epsg " + std::to_string(epsg) +
                                 ": not a projected CRS in metres (use the UTM zone, e.g. 326xx)");
  char* wkt = nullptr;
  srs.exportToWkt(&wkt);
  std::string out = wkt ? wkt : "";
  CPLFree(wkt);
  return out;
}

int UtmEpsgForLonLat(double lon_deg, double lat_deg) {
  int zone = static_cast<int>(std::floor((lon_deg + 180.0) / 6.0)) + 1;
  zone = std::clamp(zone, 1, 60);
  return (lat_deg >= 0 ? 32600 : 32700) + zone;
}

core::Result<OutputGrid> GridFromAoi(double xmin, double ymin, double xmax, double ymax,
                                     double resolution, int epsg) {
  if (!(resolution > 0) || !std::isfinite(resolution))
    return core::Status::Failure("--resolution must be a positive number of metres");
  if (!(xmax > xmin) || !(ymax > ymin) || !std::isfinite(xmin + xmax + ymin + ymax))
    return core::Status::Failure(
        "--aoi-utm XMIN YMIN XMAX YMAX: need XMAX > XMIN and YMAX > YMIN (metres)");
  core::Result<std::string> wkt = WktFromEpsg(epsg);
  if (!wkt.ok()) return wkt.status();
  // Cells: the side over the resolution, rounded up, but a side within 1e-6 cell of a whole
  // number is that number (decimal AOIs such as 256.0 / 0.5 must not gain a cell by rounding).
  const auto cells = [&](double side) {
    return static_cast<int64_t>(std::ceil(side / resolution - 1e-6));
  };
  OutputGrid g;
  g.transform = core::GeoTransform::NorthUp(xmin, ymax, resolution);
  g.width = cells(xmax - xmin);
  g.height = cells(ymax - ymin);
  g.epsg = epsg;
  g.wkt = *wkt;
  if (g.width * g.height > (int64_t{1} << 36))
    return core::Status::Failure("--aoi-utm/--resolution: the grid would have " +
                                 std::to_string(g.width) + " x " + std::to_string(g.height) +
                                 " cells; choose a smaller AOI or a coarser resolution");
  return g;
}

TileGrid::TileGrid(int64_t width, int64_t height, int64_t tile_size)
    : width_(width), height_(height), tile_size_(tile_size) {
  if (tile_size <= 0) throw core::Error("internal: tile size must be positive");
  tiles_x_ = (width + tile_size - 1) / tile_size;
  tiles_y_ = (height + tile_size - 1) / tile_size;
}

Tile TileGrid::At(int64_t id) const {
  Tile t;
  t.id = id;
  t.col = id % tiles_x_;
  t.row = id / tiles_x_;
  const int64_t x0 = t.col * tile_size_, y0 = t.row * tile_size_;
  t.core = {x0, y0, std::min(tile_size_, width_ - x0), std::min(tile_size_, height_ - y0)};
  return t;
}

std::vector<Tile> TileGrid::All() const {
  std::vector<Tile> out;
  out.reserve(static_cast<size_t>(count()));
  for (int64_t i = 0; i < count(); ++i) out.push_back(At(i));
  return out;
}

std::vector<int64_t> TileGrid::BandOrder(int64_t band_tiles) const {
  if (band_tiles <= 0 || band_tiles > tiles_x_) band_tiles = tiles_x_;
  std::vector<int64_t> out;
  out.reserve(static_cast<size_t>(count()));
  for (int64_t b0 = 0; b0 < tiles_x_; b0 += band_tiles)
    for (int64_t row = 0; row < tiles_y_; ++row)
      for (int64_t col = b0; col < std::min(b0 + band_tiles, tiles_x_); ++col)
        out.push_back(row * tiles_x_ + col);
  return out;
}

}  // namespace sat2dsm::tiling

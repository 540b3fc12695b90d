// GeoTransform: GDAL's affine pixel <-> georeferenced mapping, (0,0) = top-left pixel corner.
#pragma once

#include <array>

#include "core/status.h"

namespace sat2dsm::core {

struct GeoTransform {
  // GDAL order: x = c[0] + col*c[1] + row*c[2]; y = c[3] + col*c[4] + row*c[5].
  std::array<double, 6> c{0, 1, 0, 0, 0, 1};

  static GeoTransform NorthUp(double x_min, double y_max, double pixel_size) {
    return {{x_min, pixel_size, 0, y_max, 0, -pixel_size}};
  }
  void PixelToGeo(double col, double row, double& x, double& y) const {
    x = c[0] + col * c[1] + row * c[2];
    y = c[3] + col * c[4] + row * c[5];
  }
  void GeoToPixel(double x, double y, double& col, double& row) const {
    const double det = c[1] * c[5] - c[2] * c[4];
    if (det == 0) throw Error("internal: singular geotransform");
    const double dx = x - c[0], dy = y - c[3];
    col = (c[5] * dx - c[2] * dy) / det;
    row = (-c[4] * dx + c[1] * dy) / det;
  }
  bool IsNorthUp() const { return c[2] == 0 && c[4] == 0 && c[5] < 0; }
  double PixelSizeX() const { return c[1]; }
  double PixelSizeY() const { return -c[5]; }
};

}  // namespace sat2dsm::core

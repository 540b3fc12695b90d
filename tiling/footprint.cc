// Ground -> image footprints by sampling through the RPC (or a CRS transform and geotransform).
#include "tiling/footprint.h"

#include <ogr_spatialref.h>

#include <cmath>
#include <limits>

#include "core/gdal_io.h"

namespace sat2dsm::tiling {

CrsTransform::CrsTransform(const std::string& from_wkt, const std::string& to_wkt) {
  core::InitGdal();
  OGRSpatialReference from, to;
  from.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  to.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  if (from_wkt.empty()) {
    from.SetWellKnownGeogCS("WGS84");
  } else if (from.importFromWkt(from_wkt.c_str()) != OGRERR_NONE) {
    throw core::Error("cannot read the output CRS (WKT): " + from_wkt.substr(0, 80));
  }
  if (to_wkt.empty()) {
    to.SetWellKnownGeogCS("WGS84");
  } else if (to.importFromWkt(to_wkt.c_str()) != OGRERR_NONE) {
    throw core::Error("cannot read the CRS (WKT): " + to_wkt.substr(0, 80));
  }
  if (from.IsSame(&to)) {
    identity_ = true;
    return;
  }
  ct_.reset(OGRCreateCoordinateTransformation(&from, &to));
  if (!ct_)
    throw core::Error("PROJ cannot transform between the output CRS and " +
                      (to_wkt.empty() ? std::string("WGS84") : to_wkt.substr(0, 80)));
}

CrsTransform::~CrsTransform() = default;

void CrsTransform::Transform(size_t n, double* x, double* y) const {
  if (identity_ || n == 0) return;
  std::vector<int> ok(n);
  ct_->Transform(n, x, y, nullptr, ok.data());
  for (size_t i = 0; i < n; ++i)
    if (!ok[i]) x[i] = y[i] = std::numeric_limits<double>::quiet_NaN();
}

void SampleWindowCentres(const OutputGrid& grid, const core::Window& out, int edge_step,
                         int interior_step, std::vector<double>& x, std::vector<double>& y) {
  x.clear();
  y.clear();
  if (out.empty()) return;
  auto add = [&](int64_t c, int64_t r) {
    double gx, gy;
    grid.PixelCentre(c, r, gx, gy);
    x.push_back(gx);
    y.push_back(gy);
  };
  auto steps = [](int64_t first, int64_t last, int step) {
    std::vector<int64_t> v;
    for (int64_t i = first; i < last; i += step) v.push_back(i);
    v.push_back(last);
    return v;
  };
  const std::vector<int64_t> cols = steps(out.x0, out.x1() - 1, edge_step);
  const std::vector<int64_t> rows = steps(out.y0, out.y1() - 1, edge_step);
  for (int64_t c : cols) {
    add(c, out.y0);
    add(c, out.y1() - 1);
  }
  for (int64_t r : rows) {
    add(out.x0, r);
    add(out.x1() - 1, r);
  }
  for (int64_t r : steps(out.y0, out.y1() - 1, interior_step))
    for (int64_t c : steps(out.x0, out.x1() - 1, interior_step)) add(c, r);
}

core::Window BoundingWindow(const std::vector<double>& col, const std::vector<double>& row) {
  double c0 = std::numeric_limits<double>::infinity(), r0 = c0, c1 = -c0, r1 = -c0;
  for (size_t i = 0; i < col.size(); ++i) {
    if (!std::isfinite(col[i]) || !std::isfinite(row[i])) continue;
    c0 = std::min(c0, col[i]);
    c1 = std::max(c1, col[i]);
    r0 = std::min(r0, row[i]);
    r1 = std::max(r1, row[i]);
  }
  if (!(c1 >= c0)) return {};
  // Beyond +-2^40 pixels the numbers are garbage from an RPC far outside its validity.
  constexpr double kFar = 1e12;
  if (c0 < -kFar || r0 < -kFar || c1 > kFar || r1 > kFar) return {};
  const int64_t x0 = static_cast<int64_t>(std::floor(c0)),
                y0 = static_cast<int64_t>(std::floor(r0));
  const int64_t x1 = static_cast<int64_t>(std::ceil(c1)), y1 = static_cast<int64_t>(std::ceil(r1));
  // A degenerate box (all samples on one pixel edge) still covers one pixel.
  return {x0, y0, std::max<int64_t>(1, x1 - x0), std::max<int64_t>(1, y1 - y0)};
}

namespace {
constexpr int kEdgeStep = 8;       // output pixels between edge samples
constexpr int kInteriorStep = 32;  // output pixels between interior samples

// The request for the sampled box of `col, row`; its core stays empty when nothing of the box
// (with the kernel) is inside `bounds` (the source does not see the window).
SourceRequest BoxRequest(const std::vector<double>& col, const std::vector<double>& row,
                         int64_t kernel_radius, const core::Window& bounds, int source) {
  SourceRequest req;
  req.source = source;
  req.halo = kernel_radius;
  req.bounds = bounds;
  const core::Window box = BoundingWindow(col, row);
  if (!box.empty() && !box.Expanded(kernel_radius).Intersect(bounds).empty()) req.core = box;
  return req;
}
}  // namespace

SourceRequest RpcFootprint(const core::RpcCamera& camera, const OutputGrid& grid,
                           const CrsTransform& lonlat, const core::Window& out, double h_min,
                           double h_max, int64_t kernel_radius, const core::Window& image,
                           int source) {
  std::vector<double> x, y;
  SampleWindowCentres(grid, out, kEdgeStep, kInteriorStep, x, y);
  lonlat.Transform(x.size(), x.data(), y.data());
  const double hs[3] = {h_min, 0.5 * (h_min + h_max), h_max};
  const size_t n = x.size();
  std::vector<double> lon, lat, h, col(3 * n), row(3 * n);
  for (double hv : hs) {
    lon.insert(lon.end(), x.begin(), x.end());
    lat.insert(lat.end(), y.begin(), y.end());
    h.insert(h.end(), n, hv);
  }
  camera.Project(lon.data(), lat.data(), h.data(), lon.size(), col.data(), row.data());
  return BoxRequest(col, row, kernel_radius, image, source);
}

SourceRequest RasterFootprint(const core::GeoTransform& raster_gt, const core::Window& raster,
                              const OutputGrid& grid, const CrsTransform& to_raster,
                              const core::Window& out, int64_t kernel_radius, int source) {
  std::vector<double> x, y;
  SampleWindowCentres(grid, out, kEdgeStep, kInteriorStep, x, y);
  to_raster.Transform(x.size(), x.data(), y.data());
  std::vector<double> col(x.size()), row(x.size());
  for (size_t i = 0; i < x.size(); ++i) {
    if (std::isfinite(x[i]) && std::isfinite(y[i])) {
      raster_gt.GeoToPixel(x[i], y[i], col[i], row[i]);
    } else {
      col[i] = row[i] = std::numeric_limits<double>::quiet_NaN();
    }
  }
  return BoxRequest(col, row, kernel_radius, raster, source);
}

}  // namespace sat2dsm::tiling

// GDAL-backed operations on in-memory DEM grids: load, resample with a shift, slope and aspect.
#include "stages/evaluation/dem_grid.h"

#include <cpl_string.h>
#include <fmt/format.h>
#include <gdal_alg.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <vector>

#include "core/gdal_io.h"
#include "core/rpc.h"

namespace sat2dsm::evaluation {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

std::unique_ptr<OGRSpatialReference> ParseSrs(const std::string& wkt) {
  if (wkt.empty()) return nullptr;
  auto srs = std::make_unique<OGRSpatialReference>();
  if (srs->importFromWkt(wkt.c_str()) != OGRERR_NONE) return nullptr;
  srs->SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  return srs;
}

std::string CrsLabel(const std::string& wkt) {
  auto srs = ParseSrs(wkt);
  if (!srs) return "none";
  OGRSpatialReference copy(*srs);
  copy.AutoIdentifyEPSG();
  const char* auth = copy.GetAuthorityName(nullptr);
  const char* code = copy.GetAuthorityCode(nullptr);
  if (auth && code) return std::string(auth) + ":" + code;
  const char* name = copy.GetName();
  return name ? name : "unnamed CRS";
}

struct Box {
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0;
  double x1 = -std::numeric_limits<double>::infinity(), y1 = x1;
  void Add(double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
  }
  bool valid() const { return x0 <= x1 && y0 <= y1; }
  std::string Str() const {
    return fmt::format("[{:.6f}, {:.6f}] x [{:.6f}, {:.6f}]", x0, x1, y0, y1);
  }
};

// Footprint of `grid` in the CRS of `into` (edges sampled, so curved reprojections are covered).
Box Footprint(const DemGrid& grid, const DemGrid& into) {
  auto s = ParseSrs(grid.wkt), t = ParseSrs(into.wkt);
  std::unique_ptr<OGRCoordinateTransformation> ct;
  if (s && t && !s->IsSame(t.get())) ct.reset(OGRCreateCoordinateTransformation(s.get(), t.get()));
  Box box;
  constexpr int kSamples = 32;
  for (int i = 0; i <= kSamples; ++i) {
    const double f = static_cast<double>(i) / kSamples;
    const std::array<std::array<double, 2>, 4> px = {{{f * grid.width(), 0},
                                                      {f * grid.width(), double(grid.height())},
                                                      {0, f * grid.height()},
                                                      {double(grid.width()), f * grid.height()}}};
    for (const auto& p : px) {
      double x, y;
      grid.transform.PixelToGeo(p[0], p[1], x, y);
      if (ct && !ct->Transform(1, &x, &y)) continue;
      box.Add(x, y);
    }
  }
  return box;
}

// Bilinear between the four source cell centres around source pixel (u, v), on the valid
// neighbours only with their weights renormalised: a hole next to a cell must not remove it (5 %
// of scattered holes removed 19 % of the cells when any missing neighbour did). The cell has no
// value when the valid neighbours carry less than half the weight, so that near a whole-cell
// offset a missing nearest cell stays missing instead of taking a neighbour's height one cell
// away. Weights below 1e-9 are dropped: on the same grid, or one offset by whole cells, the
// value is the source cell's, bit for bit.
float BilinearValidWeights(const core::Raster<float>& z, double u, double v) {
  const double fu = u - 0.5, fv = v - 0.5;
  const double x0 = std::floor(fu), y0 = std::floor(fv);
  if (!(std::fabs(x0) < 1e15 && std::fabs(y0) < 1e15)) return kNaN;  // NaN or absurd position
  const double ax = fu - x0, ay = fv - y0;
  const int64_t i = static_cast<int64_t>(x0), j = static_cast<int64_t>(y0);
  const double wts[4] = {(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay};
  const int64_t di[4] = {0, 1, 0, 1}, dj[4] = {0, 0, 1, 1};
  double acc = 0, weight = 0;
  bool complete = true;  // every neighbour with weight has a value: plain bilinear
  for (int k = 0; k < 4; ++k) {
    if (wts[k] <= 1e-9) continue;
    const int64_t x = i + di[k], y = j + dj[k];
    const float s = x < 0 || y < 0 || x >= z.width() || y >= z.height() ? kNaN : z(x, y);
    if (std::isnan(s)) {
      complete = false;
      continue;
    }
    acc += wts[k] * s;
    weight += wts[k];
  }
  if (complete) return static_cast<float>(acc);
  // Half the weight, less rounding: two of four neighbours at an exact half-cell offset count.
  if (weight < 0.5 - 1e-9) return kNaN;
  return static_cast<float>(acc / weight);
}

}  // namespace

core::Result<DemGrid> LoadDem(const std::string& path) { return LoadDemOver(path, nullptr); }

core::Result<int64_t> FillHoles(DemGrid& grid, double max_distance_cells) {
  if (!(max_distance_cells > 0))
    return core::Status::Failure(fmt::format(
        "hole fill: the search distance must be > 0 cells (got {})", max_distance_cells));
  const int w = static_cast<int>(grid.width()), h = static_cast<int>(grid.height());
  const size_t n = static_cast<size_t>(w) * static_cast<size_t>(h);
  std::vector<uint8_t> valid(n);
  int64_t holes = 0;
  for (size_t i = 0; i < n; ++i) {
    valid[i] = std::isfinite(grid.z.data()[i]) ? 255 : 0;
    holes += valid[i] == 0;
  }
  if (holes == 0 || holes == static_cast<int64_t>(n)) return int64_t{0};
  core::InitGdal();
  GDALDriver* mem = GetGDALDriverManager()->GetDriverByName("MEM");
  auto close = [](GDALDataset* d) { GDALClose(d); };
  std::unique_ptr<GDALDataset, decltype(close)> z(mem->Create("", w, h, 1, GDT_Float32, nullptr),
                                                  close);
  std::unique_ptr<GDALDataset, decltype(close)> m(mem->Create("", w, h, 1, GDT_Byte, nullptr),
                                                  close);
  if (!z || !m) return core::Status::Failure(grid.name + ": hole fill: out of memory");
  GDALRasterBand* zb = z->GetRasterBand(1);
  if (zb->RasterIO(GF_Write, 0, 0, w, h, grid.z.data(), w, h, GDT_Float32, 0, 0, nullptr) !=
          CE_None ||
      m->GetRasterBand(1)->RasterIO(GF_Write, 0, 0, w, h, valid.data(), w, h, GDT_Byte, 0, 0,
                                    nullptr) != CE_None ||
      GDALFillNodata(zb, m->GetRasterBand(1), max_distance_cells, 0, 0, nullptr, nullptr,
                     nullptr) != CE_None ||
      zb->RasterIO(GF_Read, 0, 0, w, h, grid.z.data(), w, h, GDT_Float32, 0, 0, nullptr) != CE_None)
    return core::Status::Failure(grid.name + ": hole fill failed: " + CPLGetLastErrorMsg());
  int64_t left = 0;
  for (size_t i = 0; i < n; ++i) left += !std::isfinite(grid.z.data()[i]);
  return holes - left;
}

core::Result<DemGrid> LoadDemOver(const std::string& path, const DemGrid* over, int margin_cells) {
  auto ds = core::Dataset::Open(path);
  if (!ds.ok()) return ds.status();
  if (!ds->has_geotransform())
    return core::Status::Failure(path +
                                 ": the raster has no geotransform (a DEM must be georeferenced)");
  DemGrid g;
  g.name = path;
  g.transform = ds->geotransform();
  g.wkt = ds->projection_wkt();
  core::Window w = ds->full_window();
  // The part under `over`: its footprint in this raster's CRS, as pixels of this raster, grown
  // by margin_cells of `over` (in this raster's pixels). No overlap: one cell spanning the whole
  // raster (its first pixel's value), so that CheckComparable's message gives its extent
  // without reading a raster that may be far larger than memory.
  if (over && !over->z.empty()) {
    const Box b = Footprint(*over, g);
    core::Window part;
    if (b.valid()) {
      double u[4], v[4];
      const double xs[4] = {b.x0, b.x1, b.x0, b.x1}, ys[4] = {b.y0, b.y0, b.y1, b.y1};
      for (int k = 0; k < 4; ++k) g.transform.GeoToPixel(xs[k], ys[k], u[k], v[k]);
      const double cell = std::max((b.x1 - b.x0) / static_cast<double>(over->width()),
                                   (b.y1 - b.y0) / static_cast<double>(over->height()));
      const double m = std::ceil(margin_cells * cell / std::abs(g.transform.PixelSizeX())) + 2;
      const double u0 = std::floor(*std::min_element(u, u + 4) - m),
                   v0 = std::floor(*std::min_element(v, v + 4) - m);
      const double u1 = std::ceil(*std::max_element(u, u + 4) + m),
                   v1 = std::ceil(*std::max_element(v, v + 4) + m);
      const double big = static_cast<double>(std::max(w.width, w.height)) + 1;
      const auto clamp = [&](double x) {
        return static_cast<int64_t>(std::clamp(x, -big, 2 * big));
      };
      part = core::Window{clamp(u0), clamp(v0), clamp(u1) - clamp(u0), clamp(v1) - clamp(v0)}
                 .Intersect(w);
    }
    if (!part.empty()) {
      w = part;
      g.transform.c[0] += static_cast<double>(w.x0) * g.transform.c[1] +
                          static_cast<double>(w.y0) * g.transform.c[2];
      g.transform.c[3] += static_cast<double>(w.x0) * g.transform.c[4] +
                          static_cast<double>(w.y0) * g.transform.c[5];
    } else {
      for (const int k : {1, 4}) g.transform.c[k] *= static_cast<double>(w.width);
      for (const int k : {2, 5}) g.transform.c[k] *= static_cast<double>(w.height);
      w = core::Window{0, 0, 1, 1};
    }
  }
  g.z = ds->ReadFloat(w, 1, kNaN);
  g.z.set_origin(0, 0);  // the grid is the window: its transform starts there
  if (const auto nd = ds->nodata()) {
    const float v = static_cast<float>(*nd);
    if (!std::isnan(v))
      for (float& z : g.z.values())
        if (z == v) z = kNaN;
  }
  return g;
}

core::Status CheckComparable(const DemGrid& dsm, const DemGrid& truth) {
  if (dsm.z.empty()) return core::Status::Failure(dsm.name + ": the DSM is empty");
  if (truth.z.empty()) return core::Status::Failure(truth.name + ": the truth is empty");
  auto s = ParseSrs(dsm.wkt), t = ParseSrs(truth.wkt);
  if (!dsm.wkt.empty() && !s)
    return core::Status::Failure(dsm.name + ": its CRS cannot be parsed; fix or reassign it");
  if (!truth.wkt.empty() && !t)
    return core::Status::Failure(truth.name + ": its CRS cannot be parsed; fix or reassign it");
  if (static_cast<bool>(s) != static_cast<bool>(t)) {
    const DemGrid& without = s ? truth : dsm;
    const DemGrid& with = s ? dsm : truth;
    return core::Status::Failure(
        fmt::format("{} has no CRS but {} is in {}: the two cannot be put on one grid; assign "
                    "the missing CRS (e.g. gdal_edit.py -a_srs EPSG:...)",
                    without.name, with.name, CrsLabel(with.wkt)));
  }
  const Box d = Footprint(dsm, truth), tb = Footprint(truth, truth);
  if (!d.valid())
    return core::Status::Failure(
        fmt::format("{} (in {}) cannot be transformed into the CRS of {} ({}); check both CRSs",
                    dsm.name, CrsLabel(dsm.wkt), truth.name, CrsLabel(truth.wkt)));
  if (d.x1 <= tb.x0 || d.x0 >= tb.x1 || d.y1 <= tb.y0 || d.y0 >= tb.y1)
    return core::Status::Failure(fmt::format(
        "{} does not overlap {}: DSM extent {} vs truth extent {} (in {}); check that both cover "
        "the same area and that their CRSs are right",
        dsm.name, truth.name, d.Str(), tb.Str(), CrsLabel(truth.wkt)));
  return core::Status::Ok();
}

core::Result<DemGrid> ResampleOnto(const DemGrid& src, const DemGrid& target,
                                   const GeoShift& shift) {
  const core::Status ok = CheckComparable(src, target);
  if (!ok.ok()) return ok;
  // out(p) = src(p - shift): the output grid's origin moves by -shift in the target CRS.
  core::GeoTransform moved = target.transform;
  moved.c[0] -= shift.x;
  moved.c[3] -= shift.y;
  const int64_t w = target.width(), h = target.height();
  DemGrid out;
  out.name = src.name;
  out.wkt = target.wkt;
  out.transform = target.transform;
  out.z = core::Raster<float>(w, h, kNaN);

  // GDAL's transformer maps target pixels to source pixels (reprojecting when the CRSs differ);
  // the bilinear kernel below does no I/O and knows the nodata rule.
  auto ss = ParseSrs(src.wkt), ts = ParseSrs(target.wkt);
  const bool reproject = ss && ts && !ss->IsSame(ts.get());
  void* tr = nullptr;
  if (reproject) {
    std::array<double, 6> sg = src.transform.c, dg = moved.c;
    tr =
        GDALCreateGenImgProjTransformer3(src.wkt.c_str(), sg.data(), target.wkt.c_str(), dg.data());
    if (!tr)
      return core::Status::Failure(fmt::format("cannot map {} onto the grid of {} ({})", src.name,
                                               target.name, CPLGetLastErrorMsg()));
  }
  std::vector<double> u(static_cast<size_t>(w)), v(static_cast<size_t>(w)), zz(u.size());
  std::vector<int> success(u.size());
  const auto& z = src.z;
  for (int64_t r = 0; r < h; ++r) {
    // Source pixel coordinates of the target cell centres of this row.
    if (reproject) {
      for (int64_t c = 0; c < w; ++c) u[c] = c + 0.5, v[c] = r + 0.5, zz[c] = 0;
      GDALGenImgProjTransform(tr, TRUE, static_cast<int>(w), u.data(), v.data(), zz.data(),
                              success.data());
    } else {
      for (int64_t c = 0; c < w; ++c) {
        double x, y;
        moved.PixelToGeo(c + 0.5, r + 0.5, x, y);
        src.transform.GeoToPixel(x, y, u[c], v[c]);
        success[c] = 1;
      }
    }
    float* row = out.z.row(r);
    for (int64_t c = 0; c < w; ++c) {
      if (!success[c]) continue;
      row[c] = BilinearValidWeights(z, u[c], v[c]);
    }
  }
  if (tr) GDALDestroyGenImgProjTransformer(tr);
  return out;
}

bool IsGeographic(const DemGrid& grid) {
  auto srs = ParseSrs(grid.wkt);
  return srs && srs->IsGeographic();
}

namespace {
// CRS facts needed for ground sizes, parsed once per grid.
struct CrsScale {
  bool geographic = false;
  double unit = 1;  // metres per CRS unit (projected), 1 when there is no CRS
};
CrsScale ScaleOf(const DemGrid& grid) {
  auto srs = ParseSrs(grid.wkt);
  if (!srs) return {};
  if (srs->IsGeographic()) return {true, 1};
  return {false, srs->GetLinearUnits()};
}
PixelMetres GroundPixelSize(const DemGrid& grid, const CrsScale& s, double row) {
  const auto& c = grid.transform.c;
  const double sx = std::hypot(c[1], c[4]), sy = std::hypot(c[2], c[5]);
  if (s.geographic) {
    double lon, lat;
    grid.transform.PixelToGeo(grid.width() / 2.0, row, lon, lat);
    const Eigen::Vector2d mpd = core::MetresPerDegree(lat);
    return {sx * mpd.x(), sy * mpd.y()};
  }
  return {sx * s.unit, sy * s.unit};
}
}  // namespace

PixelMetres GroundPixelSize(const DemGrid& grid, double row) {
  return GroundPixelSize(grid, ScaleOf(grid), row);
}

SlopeAspect ComputeSlopeAspect(const DemGrid& grid) {
  const int64_t w = grid.width(), h = grid.height();
  SlopeAspect out{core::Raster<float>(w, h, kNaN), core::Raster<float>(w, h, kNaN)};
  // Rows run south when c[5] < 0 (north-up); flip the sign of the north gradient otherwise.
  const double row_sign = grid.transform.c[5] < 0 ? 1.0 : -1.0;
  const double col_sign = grid.transform.c[1] >= 0 ? 1.0 : -1.0;
  const auto& z = grid.z;
  const CrsScale scale = ScaleOf(grid);
  for (int64_t y = 0; y < h; ++y) {
    const PixelMetres px = GroundPixelSize(grid, scale, y + 0.5);
    for (int64_t x = 0; x < w; ++x) {
      const float centre = z(x, y);
      if (std::isnan(centre)) continue;
      // Missing neighbours (edges, nodata) take the centre value, as gdaldem -compute_edges does.
      auto at = [&](int64_t i, int64_t j) {
        if (i < 0 || j < 0 || i >= w || j >= h) return centre;
        const float v = z(i, j);
        return std::isnan(v) ? centre : v;
      };
      const double a = at(x - 1, y - 1), b = at(x, y - 1), c = at(x + 1, y - 1);
      const double d = at(x - 1, y), f = at(x + 1, y);
      const double g = at(x - 1, y + 1), hh = at(x, y + 1), i = at(x + 1, y + 1);
      // Horn's operator: dz/dcol and dz/drow in metres per metre.
      const double dzde = ((c + 2 * f + i) - (a + 2 * d + g)) / (8 * px.x) * col_sign;
      const double dzdrow = ((g + 2 * hh + i) - (a + 2 * b + c)) / (8 * px.y);
      const double dzdn = -dzdrow * row_sign;  // towards north
      out.slope_deg(x, y) = static_cast<float>(std::atan(std::hypot(dzde, dzdn)) * 180.0 / M_PI);
      // Downslope direction, clockwise from north.
      double asp = std::atan2(-dzde, -dzdn) * 180.0 / M_PI;
      if (asp < 0) asp += 360.0;
      out.aspect_deg(x, y) = static_cast<float>(asp);
    }
  }
  return out;
}

}  // namespace sat2dsm::evaluation

// The per-pair DSM through the tiling engine (dsm.h).
#include "stages/dsm/dsm.h"

#include <fmt/format.h>
#include <gdal_priv.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <mutex>
#include <numeric>
#include <opencv2/imgproc.hpp>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_io.h"
#include "stages/dsm/discontinuity.h"
#include "stages/evaluation/evaluate.h"
#include "tiling/footprint.h"
#include "tiling/raster_source.h"

namespace sat2dsm::stages::dsm {

namespace {

constexpr float kNanF = std::numeric_limits<float>::quiet_NaN();
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
// Height above a point up to which the visibility test follows its lines of sight, metres (walls
// up to this height are handled; it sets the stage's rasterisation halo).
constexpr double kVisibilityHeightM = 25;

using tiling::CpuTimer;

std::string Stem(const std::string& path) { return std::filesystem::path(path).stem().string(); }

bool Inside(const core::Window& w, const Eigen::Vector2d& p) {
  return p.allFinite() && p.x() >= w.x0 && p.y() >= w.y0 && p.x() <= w.x1() && p.y() <= w.y1();
}

// Shifts a rectification's epipolar coordinates by (s, s) pixels.
void ShiftRectification(epipolar::Rectification& r, double s) {
  r.img1_to_epi.col(2) += Eigen::Vector2d(s, s);
  r.img2_to_epi.col(2) += Eigen::Vector2d(s, s);
  auto inverse = [](const epipolar::Affine23& a) {
    epipolar::Affine23 b;
    const Eigen::Matrix2d li = a.leftCols<2>().inverse();
    b.leftCols<2>() = li;
    b.col(2) = -li * a.col(2);
    return b;
  };
  r.epi_to_img1 = inverse(r.img1_to_epi);
  r.epi_to_img2 = inverse(r.img2_to_epi);
  r.window.x0 += static_cast<int64_t>(s);
  r.window.y0 += static_cast<int64_t>(s);
}

// Marks invalid the pixels of `img` whose `w` x `h` window (centred, clipped to the image) holds a
// single grey level: there every disparity has the same census, SGM only spreads the neighbours'
// disparities into them and nothing is matched (flat, saturated or zero-filled areas). Sensor
// noise keeps real surfaces off this test. Box sums of "differs from the left / upper neighbour".
void DropFlatPixels(const core::Raster<float>& img, int w, int h, core::Raster<uint8_t>& valid) {
  const int64_t nx = img.width(), ny = img.height(), stride = nx + 1;
  std::vector<int32_t> dh(static_cast<size_t>(stride * (ny + 1)), 0), dv(dh.size(), 0);
  for (int64_t y = 0; y < ny; ++y)
    for (int64_t x = 0; x < nx; ++x) {
      const size_t i = static_cast<size_t>((y + 1) * stride + x + 1);
      const int32_t ch = x > 0 && img(x, y) != img(x - 1, y);
      const int32_t cv = y > 0 && img(x, y) != img(x, y - 1);
      dh[i] = ch + dh[i - 1] + dh[i - stride] - dh[i - stride - 1];
      dv[i] = cv + dv[i - 1] + dv[i - stride] - dv[i - stride - 1];
    }
  // Sum over pixels [x0, x1) x [y0, y1).
  auto box = [&](const std::vector<int32_t>& a, int64_t x0, int64_t y0, int64_t x1, int64_t y1) {
    if (x1 <= x0 || y1 <= y0) return 0;
    auto at = [&](int64_t x, int64_t y) { return a[static_cast<size_t>(y * stride + x)]; };
    return at(x1, y1) - at(x0, y1) - at(x1, y0) + at(x0, y0);
  };
  const int64_t rx = w / 2, ry = h / 2;
  for (int64_t y = 0; y < ny; ++y)
    for (int64_t x = 0; x < nx; ++x) {
      const int64_t x0 = std::max<int64_t>(0, x - rx), x1 = std::min(nx, x + rx + 1);
      const int64_t y0 = std::max<int64_t>(0, y - ry), y1 = std::min(ny, y + ry + 1);
      if (box(dh, x0 + 1, y0, x1, y1) == 0 && box(dv, x0, y0 + 1, x1, y1) == 0) valid(x, y) = 0;
    }
}

// Gives the pixels of `img` that `valid` marks as no data (outside the image, flat) a grey level
// 0..255 hashed from their epipolar coordinates and `seed`. A flat no-data area gives every
// disparity the same cost, so an SGM path crossing it keeps the state it entered with, and that
// state depends on where the tile's window starts (a grid reaching past the images: 641 of 271816
// cells differed between tiles 256 and 1024, with sgm's RangesFromCoarse fixed). Over noise the
// paths forget their start within the halo as over any texture; the noise is a function of the
// pixel (the block's epipolar frame is the same for every tile), so it is the same in every tile.
// No disparity of a no-data pixel is triangulated.
void FillNodataWithNoise(const core::Raster<uint8_t>& valid, uint64_t seed,
                         core::Raster<float>& img) {
  const core::Window& w = img.window();
  for (int64_t y = 0; y < w.height; ++y)
    for (int64_t x = 0; x < w.width; ++x) {
      if (valid(x, y)) continue;
      // splitmix64 finaliser of (seed, column, row).
      uint64_t z = seed ^ (static_cast<uint64_t>(w.x0 + x) * 0x9E3779B97F4A7C15ULL) ^
                   (static_cast<uint64_t>(w.y0 + y) * 0xC2B2AE3D27D4EB4FULL);
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
      img(x, y) = static_cast<float>((z ^ (z >> 31)) & 0xFF);
    }
}

// The largest margin of `outer` beyond `inner` on any side (0 when inside).
int64_t Margin(const core::Window& inner, const core::Window& outer) {
  return std::max<int64_t>({0, inner.x0 - outer.x0, inner.y0 - outer.y0, outer.x1() - inner.x1(),
                            outer.y1() - inner.y1()});
}

}  // namespace

double GsdAt(const core::RpcCamera& cam, double lon, double lat, double h) {
  const Eigen::Matrix<double, 2, 3> j = cam.Jacobian(lon, lat, h);  // pixels per degree / metre
  const Eigen::Vector2d mpd = core::MetresPerDegree(lat, h);
  Eigen::Matrix2d m;
  m.col(0) = j.col(0) / mpd.x();
  m.col(1) = j.col(1) / mpd.y();
  const double det = std::abs(m.determinant());  // pixels^2 per m^2
  return det > 0 ? 1.0 / std::sqrt(det) : kNan;
}

std::vector<Eigen::Vector2d> ImageFootprint(const core::RpcCamera& cam, const core::Window& e,
                                            double h) {
  std::vector<Eigen::Vector2d> out;
  const int n = 16;
  for (int i = 0; i <= n; ++i) {
    const double t = static_cast<double>(i) / n;
    for (const Eigen::Vector2d& p :
         {Eigen::Vector2d(e.x0 + t * e.width, e.y0), Eigen::Vector2d(e.x0 + t * e.width, e.y1()),
          Eigen::Vector2d(e.x0, e.y0 + t * e.height),
          Eigen::Vector2d(e.x1(), e.y0 + t * e.height)}) {
      const core::LocalizeResult r = cam.Localize(p.x(), p.y(), h);
      if (r.converged) out.emplace_back(r.lon, r.lat);
    }
  }
  return out;
}

core::Status DsmOptions::Validate() const {
  if (image1.empty() || image2.empty())
    return core::Status::Failure("dsm: two images IMG1 IMG2 are required");
  if (out.empty()) return core::Status::Failure("dsm: --out DSM.tif is required");
  if (std::filesystem::absolute(image1) == std::filesystem::absolute(image2))
    return core::Status::Failure("dsm: IMG1 and IMG2 are the same file (" + image1 +
                                 "); a stereo pair needs two images");
  if (resolution < 0 || !std::isfinite(resolution))
    return core::Status::Failure("--resolution must be a positive number of metres");
  if (aoi && epsg == 0)
    return core::Status::Failure("--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32611)");
  if (aoi && (!((*aoi)[2] > (*aoi)[0]) || !((*aoi)[3] > (*aoi)[1])))
    return core::Status::Failure(
        fmt::format("--aoi-utm {} {} {} {}: needs XMIN < XMAX and YMIN < YMAX (metres)", (*aoi)[0],
                    (*aoi)[1], (*aoi)[2], (*aoi)[3]));
  if (height_range && !((*height_range)[1] > (*height_range)[0]))
    return core::Status::Failure(fmt::format("--height-range {} {}: needs HMIN < HMAX (metres)",
                                             (*height_range)[0], (*height_range)[1]));
  if (band < 0) return core::Status::Failure("--band must be 0 (the luminance) or a 1-based band");
  if (fill_radius < 0 || fill_radius > 32)
    return core::Status::Failure("--fill-radius must be 0..32 cells (got " +
                                 std::to_string(fill_radius) + ")");
  if (!(visibility_tolerance_m >= 0))
    return core::Status::Failure(
        "--visibility-tolerance must be >= 0 metres (0 disables the visibility test)");
  if (!(min_confidence >= 0 && min_confidence < 1))
    return core::Status::Failure(fmt::format(
        "--min-confidence {}: must be in [0, 1) (0 keeps every disparity the matcher passed)",
        min_confidence));
  if (confidence_radius_px < 0 || confidence_radius_px > 16)
    return core::Status::Failure(fmt::format(
        "--confidence-radius {}: must be 0..16 epipolar pixels (0 applies --min-confidence "
        "everywhere)",
        confidence_radius_px));
  if (!(visibility_quantile == 0 || (visibility_quantile >= 0.5 && visibility_quantile <= 1)))
    return core::Status::Failure(
        "the visibility quantile must be 0 (the cell rule) or in [0.5, 1]");
  if (visibility_dilate_cells < 0 || visibility_dilate_cells > 3)
    return core::Status::Failure("the visibility dilation must be 0..3 cells");
  if (visibility_passes < 1 || visibility_passes > 4)
    return core::Status::Failure("the visibility passes must be 1..4");
  if (!(cell_spread_m >= 0))
    return core::Status::Failure("--cell-spread must be >= 0 metres (0 = median always)");
  if (!(cell_upper_quantile >= 0.5 && cell_upper_quantile <= 1))
    return core::Status::Failure("the cell upper quantile must be in [0.5, 1]");
  if (!(fill_step_m >= 0))
    return core::Status::Failure("--fill-step-m must be >= 0 metres (0 interpolates across steps)");
  if (edge_band_px < 0 || edge_band_px > 16)
    return core::Status::Failure("--edge-band must be 0..16 epipolar pixels (got " +
                                 std::to_string(edge_band_px) + ")");
  if (edge_max_gap_px < 0 || edge_max_gap_px > 24)
    return core::Status::Failure("--edge-max-gap must be 0..24 epipolar pixels (got " +
                                 std::to_string(edge_max_gap_px) + ")");
  if (!(edge_step_m > 0))
    return core::Status::Failure("--edge-step-m must be a positive number of metres");
  if (min_intersection_deg < 0 || min_intersection_deg >= 90)
    return core::Status::Failure("--min-intersection-deg must be in [0, 90) degrees");
  if (!(rectification_block_m >= 10))
    return core::Status::Failure("the rectification block must be >= 10 metres");
  if (lattice_step_px < 1 || lattice_step_d < 1)
    return core::Status::Failure("triangulation lattice steps must be >= 1 pixel");
  if (core::Status s = sgm.Validate(); !s.ok()) return s;
  return core::Status::Ok();
}

nlohmann::json DsmPlan::ToJson() const {
  return {{"image1", name1},
          {"image2", name2},
          {"rpc1", rpc_source1},
          {"rpc2", rpc_source2},
          {"grid",
           {{"width", grid.width},
            {"height", grid.height},
            {"epsg", grid.epsg},
            {"resolution_m", grid.transform.PixelSizeX()},
            {"xmin", grid.transform.c[0]},
            {"ymax", grid.transform.c[3]}}},
          {"height_range_m", {h_min, h_max}},
          {"gsd_m", {gsd1, gsd2}},
          {"dmin", pair.dmin},
          {"dmax", pair.dmax},
          {"k_px_per_m", {pair.k_min, pair.k_max}},
          {"h_ref_m", pair.h_ref},
          {"intersection_deg", pair.intersection_deg},
          {"overlap_fraction", pair.overlap_fraction},
          {"stretch", {{"lo", stretch_lo}, {"gain", stretch_gain}}},
          {"sgm",
           {{"pyramid_levels", sgm.Levels()},
            {"halo_px", sgm::HaloPixels(sgm)},
            {"num_paths", sgm.num_paths},
            {"p1", sgm.p1},
            {"p2", sgm.p2},
            {"census", fmt::format("{}x{}", sgm.census_width, sgm.census_height)}}}};
}

nlohmann::json StepSeconds::ToJson() const {
  return {{"rectify", rectify},
          {"resample", resample},
          {"match", match},
          {"triangulate", triangulate},
          {"rasterize", rasterize}};
}

namespace {

// A given --height-range against the RPCs' validity (height offset +- scale): outside either
// RPC's range it is an error (every height would be extrapolated, usually a typo or a geoid /
// ellipsoid mix-up); partly outside, a warning.
core::Status CheckHeightRange(const DsmPlan& p) {
  for (int k = 0; k < 2; ++k) {
    const core::RpcCamera& cam = k == 0 ? *p.camera1 : *p.camera2;
    const std::string& name = k == 0 ? p.name1 : p.name2;
    if (p.h_max < cam.min_height() || p.h_min > cam.max_height())
      return core::Status::Failure(fmt::format(
          "--height-range {:g} {:g}: outside the heights where the RPC of {} is valid ([{:g}, "
          "{:g}] m, height offset +- scale; heights are above the WGS84 ellipsoid); give a range "
          "that overlaps it, or drop --height-range",
          p.h_min, p.h_max, name, cam.min_height(), cam.max_height()));
    if (p.h_min < cam.min_height() || p.h_max > cam.max_height())
      core::LogWarn("dsm",
                    "--height-range {:g} {:g} extends beyond the heights where the RPC of {} is "
                    "valid ([{:g}, {:g}] m): heights there are extrapolated",
                    p.h_min, p.h_max, name, cam.min_height(), cam.max_height());
  }
  return core::Status::Ok();
}

// Sample type and bit depth of each image of a pair.
struct SampleTypes {
  int bits[2] = {0, 0};
  std::string types[2];
};

// Opens both images and their RPCs (through the orientation folder when given): the plan's
// names, cameras, extents and RPC sources.
core::Result<SampleTypes> OpenPair(const DsmOptions& o, DsmPlan* p) {
  p->name1 = Stem(o.image1);
  p->name2 = Stem(o.image2);
  SampleTypes t;
  for (int k = 0; k < 2; ++k) {
    const std::string& path = k == 0 ? o.image1 : o.image2;
    core::Result<core::Dataset> ds = core::Dataset::Open(path);
    if (!ds.ok()) return ds.status();
    if (o.band > ds->bands())
      return core::Status::Failure(
          fmt::format("{}: --band {} but the image has {} band(s)", path, o.band, ds->bands()));
    t.bits[k] = ds->bit_depth();
    t.types[k] = ds->data_type();
    core::Result<core::RpcCamera> cam = core::LoadRpcCamera(path, o.orientation);
    if (!cam.ok()) return cam.status();
    (k == 0 ? p->camera1 : p->camera2).emplace(*cam);
    (k == 0 ? p->extent1 : p->extent2) = ds->full_window();
    (k == 0 ? p->rpc_source1 : p->rpc_source2) = cam->source();
  }
  if (p->name1 == p->name2 && !o.orientation.empty())
    return core::Status::Failure("dsm: both images have the stem '" + p->name1 +
                                 "': --orientation cannot tell their RPBs apart");
  return t;
}

// Heights: given, or where both RPCs are valid.
core::Status PlanHeights(const DsmOptions& o, DsmPlan* p) {
  if (o.height_range) {
    p->h_min = (*o.height_range)[0];
    p->h_max = (*o.height_range)[1];
    return CheckHeightRange(*p);
  }
  p->h_min = std::max(p->camera1->min_height(), p->camera2->min_height());
  p->h_max = std::min(p->camera1->max_height(), p->camera2->max_height());
  if (!(p->h_max > p->h_min))
    return core::Status::Failure(
        fmt::format("the RPC height ranges of {} [{}, {}] m and {} [{}, {}] m do not overlap; give "
                    "--height-range HMIN HMAX",
                    p->name1, p->camera1->min_height(), p->camera1->max_height(), p->name2,
                    p->camera2->min_height(), p->camera2->max_height()));
  return core::Status::Ok();
}

// Bounding box {xmin, ymin, xmax, ymax} in the grid CRS of a footprint in longitude, latitude.
std::array<double, 4> GridBox(const tiling::CrsTransform& to_grid,
                              const std::vector<Eigen::Vector2d>& f) {
  std::vector<double> x, y;
  for (const auto& q : f) x.push_back(q.x()), y.push_back(q.y());
  to_grid.Transform(x.size(), x.data(), y.data());
  std::array<double, 4> b = {1e300, 1e300, -1e300, -1e300};
  for (size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i])) continue;
    b = {std::min(b[0], x[i]), std::min(b[1], y[i]), std::max(b[2], x[i]), std::max(b[3], y[i])};
  }
  return b;
}

// Where the DSM grid lies: its CRS and the area {xmin, ymin, xmax, ymax} in it (metres).
struct GroundArea {
  int epsg = 0;
  std::string wkt;
  std::array<double, 4> aoi;
};

// The CRS (given, else the UTM zone of the footprints' centre) and the area: --aoi-utm, else the
// bounding box common to both footprints at the middle height `h_mid`.
core::Result<GroundArea> CommonFootprint(const DsmOptions& o, const DsmPlan& p, double h_mid) {
  const std::vector<Eigen::Vector2d> f1 = ImageFootprint(*p.camera1, p.extent1, h_mid);
  const std::vector<Eigen::Vector2d> f2 = ImageFootprint(*p.camera2, p.extent2, h_mid);
  if (f1.empty() || f2.empty())
    return core::Status::Failure(
        fmt::format("{}: the RPC cannot localise the image corners at "
                    "h = {} m; check the RPC or give --height-range",
                    f1.empty() ? o.image1 : o.image2, h_mid));
  Eigen::Vector2d c1 = Eigen::Vector2d::Zero(), c2 = Eigen::Vector2d::Zero();
  for (const auto& q : f1) c1 += q / static_cast<double>(f1.size());
  for (const auto& q : f2) c2 += q / static_cast<double>(f2.size());
  const Eigen::Vector2d centre = 0.5 * (c1 + c2);
  GroundArea a;
  a.epsg = o.aoi ? o.epsg : (o.epsg ? o.epsg : tiling::UtmEpsgForLonLat(centre.x(), centre.y()));
  core::Result<std::string> wkt = tiling::WktFromEpsg(a.epsg);
  if (!wkt.ok()) return wkt.status();
  a.wkt = *wkt;
  const tiling::CrsTransform to_grid("", a.wkt);  // WGS84 -> grid
  const std::array<double, 4> b1 = GridBox(to_grid, f1), b2 = GridBox(to_grid, f2);
  a.aoi = {std::max(b1[0], b2[0]), std::max(b1[1], b2[1]), std::min(b1[2], b2[2]),
           std::min(b1[3], b2[3])};
  const std::array<double, 4>& c = a.aoi;
  if (!(c[2] > c[0]) || !(c[3] > c[1]))
    return core::Status::Failure(fmt::format(
        "pair {} / {}: the images do not overlap on the ground (footprints at h = {:.0f} m: "
        "x [{:.0f}, {:.0f}] y [{:.0f}, {:.0f}] and x [{:.0f}, {:.0f}] y [{:.0f}, {:.0f}] m, "
        "EPSG:{}); choose two images of the same area",
        p.name1, p.name2, h_mid, b1[0], b1[2], b1[1], b1[3], b2[0], b2[2], b2[1], b2[3], a.epsg));
  if (o.aoi) {
    const std::array<double, 4>& g = *o.aoi;
    if (g[0] >= c[2] || g[2] <= c[0] || g[1] >= c[3] || g[3] <= c[1])
      return core::Status::Failure(fmt::format(
          "--aoi-utm {} {} {} {} (EPSG:{}) lies outside the pair's common footprint x [{:.0f}, "
          "{:.0f}] y [{:.0f}, {:.0f}] m; give an AOI that overlaps it, or drop --aoi-utm for all "
          "of it",
          g[0], g[1], g[2], g[3], a.epsg, c[0], c[2], c[1], c[3]));
    a.aoi = g;
  }
  return a;
}

// One grey stretch serves both images (a per-image one would change with the content): with
// different sample types (8-bit Byte and 11-bit UInt16, say) one image would come out nearly
// black and match badly. The same type with different NBITS runs (NBITS is often missing).
core::Status CheckSampleTypes(const DsmOptions& o, const SampleTypes& t) {
  if (t.types[0] == t.types[1]) return core::Status::Ok();
  return core::Status::Failure(fmt::format(
      "{} has {}-bit {} samples but {} has {}-bit {}: dsm stretches the pair with one grey "
      "mapping, so both need the same sample type; convert one (e.g. gdal_translate -ot {} "
      "-scale)",
      o.image1, t.bits[0], t.types[0], o.image2, t.bits[1], t.types[1],
      t.types[t.bits[0] > t.bits[1] ? 0 : 1]));
}

// The plan's GSDs at the area's centre and its grid: --resolution, else the mean GSD (rounded to
// the centimetre).
core::Status PlanGrid(const DsmOptions& o, const GroundArea& area, double h_mid, DsmPlan* p) {
  std::array<double, 4> aoi = area.aoi;
  {
    std::vector<double> x = {0.5 * (aoi[0] + aoi[2])}, y = {0.5 * (aoi[1] + aoi[3])};
    tiling::CrsTransform(area.wkt).Transform(1, x.data(), y.data());
    p->gsd1 = GsdAt(*p->camera1, x[0], y[0], h_mid);
    p->gsd2 = GsdAt(*p->camera2, x[0], y[0], h_mid);
  }
  double res = o.resolution;
  if (res == 0) {
    if (!std::isfinite(p->gsd1) || !std::isfinite(p->gsd2))
      return core::Status::Failure("cannot derive the GSD from the RPCs; give --resolution M");
    res = std::max(0.01, std::round(50.0 * (p->gsd1 + p->gsd2)) / 100.0);
  }
  if (!o.aoi) {
    // A derived AOI is widened to whole multiples of the resolution, so that the DSMs of pairs
    // over the same area line up cell for cell; a given AOI is taken exactly.
    aoi = {std::floor(aoi[0] / res) * res, std::floor(aoi[1] / res) * res,
           std::ceil(aoi[2] / res) * res, std::ceil(aoi[3] / res) * res};
  }
  core::Result<tiling::OutputGrid> grid =
      tiling::GridFromAoi(aoi[0], aoi[1], aoi[2], aoi[3], res, area.epsg);
  if (!grid.ok()) return grid.status();
  p->grid = *grid;
  return core::Status::Ok();
}

// The pair plan over the whole grid (never per tile), and the matcher options with its range.
core::Status PlanPairAndMatcher(const DsmOptions& o, DsmPlan* p) {
  const epipolar::View v1{&*p->camera1, p->extent1, p->name1};
  const epipolar::View v2{&*p->camera2, p->extent2, p->name2};
  double gx0, gy0, gx1, gy1;
  p->grid.transform.PixelToGeo(0, 0, gx0, gy1);
  p->grid.transform.PixelToGeo(static_cast<double>(p->grid.width),
                               static_cast<double>(p->grid.height), gx1, gy0);
  const epipolar::GroundTile scene{p->grid.epsg, gx0, gy0, gx1, gy1, p->h_min, p->h_max};
  core::Result<epipolar::PairPlan> plan = epipolar::PlanPair(v1, v2, scene);
  if (!plan.ok()) return plan.status();
  p->pair = *plan;
  if (p->pair.intersection_deg < o.min_intersection_deg)
    return core::Status::Failure(fmt::format(
        "pair {} / {}: the lines of sight meet at {:.2f} degrees at the scene centre, below the "
        "minimum {:g} degrees (--min-intersection-deg): heights would be too noisy; choose a pair "
        "with a wider baseline",
        p->name1, p->name2, p->pair.intersection_deg, o.min_intersection_deg));
  p->sgm = o.sgm;
  p->sgm.dmin = p->pair.dmin;
  p->sgm.dmax = p->pair.dmax;
  // The confidence filter thresholds SGM's peak ratio, which depends on where the paths enter a
  // tile more than the winning disparity does: with 48 px of aggregation context 3 of 543 632
  // cells of run's seam suite differed between tilings, with 64 px none.
  if (o.min_confidence > 0) p->sgm.aggregation_halo = std::max(p->sgm.aggregation_halo, 64);
  if (core::Status s = p->sgm.Validate(); !s.ok())
    return core::Status::Failure(fmt::format(
        "pair {} / {}: disparity range [{}, {}] px from heights [{}, {}] m: {} (narrow "
        "--height-range)",
        p->name1, p->name2, p->pair.dmin, p->pair.dmax, p->h_min, p->h_max, s.message()));
  return core::Status::Ok();
}

// Scene-wide grey stretch from both images over the grid (a per-tile stretch would seam): the
// joint 0.5 / 99.5 percentiles of the image windows the grid projects to at `h_mid`.
core::Status PlanStretch(const DsmOptions& o, double h_mid, DsmPlan* p) {
  std::vector<core::Window> windows;
  for (int k = 0; k < 2; ++k) {
    const core::RpcCamera& cam = k == 0 ? *p->camera1 : *p->camera2;
    tiling::CrsTransform to_ll(p->grid.wkt);
    std::vector<double> x, y;
    tiling::SampleWindowCentres(p->grid, p->grid.full_window(), 64, 256, x, y);
    to_ll.Transform(x.size(), x.data(), y.data());
    std::vector<double> col, row;
    for (size_t i = 0; i < x.size(); ++i) {
      const Eigen::Vector2d q = cam.Project(x[i], y[i], h_mid);
      col.push_back(q.x());
      row.push_back(q.y());
    }
    windows.push_back(tiling::BoundingWindow(col, row).Intersect(k == 0 ? p->extent1 : p->extent2));
  }
  double lo = 0, hi = 0;
  if (core::Status s = core::SampledPercentiles(
          {{o.image1, o.band, windows[0]}, {o.image2, o.band, windows[1]}}, 0.005, 0.995, &lo, &hi);
      !s.ok())
    return s;
  if (!(hi > lo))
    return core::Status::Failure(fmt::format(
        "pair {} / {}: the images are flat over the area (grey levels {} .. {}): nothing to match",
        p->name1, p->name2, lo, hi));
  p->stretch_lo = lo;
  p->stretch_gain = 255.0 / (hi - lo);
  return core::Status::Ok();
}

}  // namespace

core::Result<DsmPlan> PlanDsm(const DsmOptions& o) {
  if (core::Status s = o.Validate(); !s.ok()) return s;
  DsmPlan p;
  const core::Result<SampleTypes> types = OpenPair(o, &p);
  if (!types.ok()) return types.status();
  if (core::Status s = PlanHeights(o, &p); !s.ok()) return s;
  const double h_mid = 0.5 * (p.h_min + p.h_max);
  const core::Result<GroundArea> area = CommonFootprint(o, p, h_mid);
  if (!area.ok()) return area.status();
  if (core::Status s = CheckSampleTypes(o, *types); !s.ok()) return s;
  if (core::Status s = PlanGrid(o, *area, h_mid, &p); !s.ok()) return s;
  if (core::Status s = PlanPairAndMatcher(o, &p); !s.ok()) return s;
  if (core::Status s = PlanStretch(o, h_mid, &p); !s.ok()) return s;
  return p;
}

PairDsmStage::PairDsmStage(DsmPlan plan, const DsmOptions& o, int source1, int source2)
    : plan_(std::move(plan)), options_(o), source1_(source1), source2_(source2) {
  view1_ = {&*plan_.camera1, plan_.extent1, plan_.name1};
  view2_ = {&*plan_.camera2, plan_.extent2, plan_.name2};
  plan_lonlat_ = std::make_unique<tiling::CrsTransform>(plan_.grid.wkt);
  // Lines of sight at the grid centre: the ground point seen at the same pixel 10 m higher.
  const tiling::CrsTransform to_grid("", plan_.grid.wkt);
  const double h0 = 0.5 * (plan_.h_min + plan_.h_max);
  for (int k = 0; k < 2; ++k) {
    const core::RpcCamera& cam = k == 0 ? *plan_.camera1 : *plan_.camera2;
    double gx, gy;
    plan_.grid.PixelCentre(plan_.grid.width / 2, plan_.grid.height / 2, gx, gy);
    double x[2] = {gx, 0}, y[2] = {gy, 0};
    plan_lonlat_->Transform(1, x, y);
    const Eigen::Vector2d p = cam.Project(x[0], y[0], h0);
    const core::LocalizeResult q = cam.Localize(p.x(), p.y(), h0 + 10);
    x[1] = q.lon;
    y[1] = q.lat;
    x[0] = gx;
    y[0] = gy;
    to_grid.Transform(1, x + 1, y + 1);
    toward_sat_[k] = Eigen::Vector2d((x[1] - x[0]) / 10 / plan_.grid.transform.PixelSizeX(),
                                     -(y[1] - y[0]) / 10 / plan_.grid.transform.PixelSizeY());
    if (!toward_sat_[k].allFinite()) toward_sat_[k].setZero();
  }
  if (options_.visibility_tolerance_m > 0)
    vis_margin_ = options_.visibility_passes *
                      static_cast<int64_t>(std::ceil(
                          kVisibilityHeightM *
                          std::max({std::abs(toward_sat_[0].x()), std::abs(toward_sat_[0].y()),
                                    std::abs(toward_sat_[1].x()), std::abs(toward_sat_[1].y())}))) +
                  options_.visibility_passes + options_.visibility_dilate_cells;
  edge_step_px_ = static_cast<float>(
      options_.edge_step_m * std::min(std::abs(plan_.pair.k_min), std::abs(plan_.pair.k_max)));
}

StepSeconds PairDsmStage::step_seconds() const {
  return {ns_[0] * 1e-9, ns_[1] * 1e-9, ns_[2] * 1e-9, ns_[3] * 1e-9, ns_[4] * 1e-9};
}

namespace {

// Ground box samples of grid window `w` as lon/lat: every edge cell boundary up to 8 cells apart
// and a 5 x 5 interior grid (the mapping bends little over a tile).
void BoxSamples(const tiling::OutputGrid& grid, const core::Window& w,
                const tiling::CrsTransform& lonlat, std::vector<double>& x,
                std::vector<double>& y) {
  x.clear();
  y.clear();
  auto add = [&](double c, double r) {
    double gx, gy;
    grid.transform.PixelToGeo(c, r, gx, gy);
    x.push_back(gx);
    y.push_back(gy);
  };
  const int nx = static_cast<int>(std::max<int64_t>(1, (w.width + 7) / 8));
  const int ny = static_cast<int>(std::max<int64_t>(1, (w.height + 7) / 8));
  for (int i = 0; i <= nx; ++i) {
    const double c = w.x0 + static_cast<double>(w.width) * i / nx;
    add(c, static_cast<double>(w.y0));
    add(c, static_cast<double>(w.y1()));
  }
  for (int j = 1; j < ny; ++j) {
    const double r = w.y0 + static_cast<double>(w.height) * j / ny;
    add(static_cast<double>(w.x0), r);
    add(static_cast<double>(w.x1()), r);
  }
  for (int j = 1; j < 4; ++j)
    for (int i = 1; i < 4; ++i) add(w.x0 + w.width * i / 4.0, w.y0 + w.height * j / 4.0);
  lonlat.Transform(x.size(), x.data(), y.data());
}

struct Transforms {
  std::unique_ptr<tiling::CrsTransform> lonlat, to_grid;
};

}  // namespace

PairDsmStage::TileGeometry PairDsmStage::Geometry(const core::Window& out) const {
  std::lock_guard<std::mutex> lock(plan_mutex_);
  return GeometryWith(out, *plan_lonlat_);
}

PairDsmStage::TileGeometry PairDsmStage::GeometryWith(const core::Window& tile_window,
                                                      const tiling::CrsTransform& lonlat) const {
  // The visibility test's context: points are made for the tile plus the margin its lines of
  // sight cross (the only place that knows this halo).
  const core::Window out = tile_window.Expanded(vis_margin_).Intersect(plan_.grid.full_window());
  std::vector<double> x, y;
  BoxSamples(plan_.grid, out, lonlat, x, y);
  TileGeometry g;
  // Visibility: nothing to do when no sample is seen by both views at some height.
  bool both = false;
  for (size_t i = 0; i < x.size() && !both; ++i)
    for (double h : {plan_.h_min, plan_.h_max})
      both = both || (Inside(plan_.extent1, plan_.camera1->Project(x[i], y[i], h)) &&
                      Inside(plan_.extent2, plan_.camera2->Project(x[i], y[i], h)));
  if (!both) return g;
  double gx0, gy0, gx1, gy1;
  plan_.grid.transform.PixelToGeo(static_cast<double>(out.x0), static_cast<double>(out.y1()), gx0,
                                  gy0);
  plan_.grid.transform.PixelToGeo(static_cast<double>(out.x1()), static_cast<double>(out.y0), gx1,
                                  gy1);
  const epipolar::GroundTile tile{plan_.grid.epsg, gx0, gy0, gx1, gy1, plan_.h_min, plan_.h_max};
  // The rectification is that of the fixed ground block (rectification_block_m, on the grid's
  // origin, clipped to the grid) holding the window: every tile of a block resamples the same
  // epipolar pixels, so the tiling changes nothing.
  const core::GeoTransform& gt = plan_.grid.transform;
  const double ox = gt.c[0], oy = gt.c[3];
  const double ex = ox + gt.PixelSizeX() * plan_.grid.width;
  const double ey = oy - gt.PixelSizeY() * plan_.grid.height;
  // The block of the window's own centre (Process hands over pieces that each lie in one
  // block), not of the window grown by the visibility margin, whose clipped centre may not.
  double cx, cy;
  gt.PixelToGeo(tile_window.x0 + 0.5 * tile_window.width, tile_window.y0 + 0.5 * tile_window.height,
                cx, cy);
  const double bx = std::floor((cx - ox) / options_.rectification_block_m);
  const double by = std::floor((oy - cy) / options_.rectification_block_m);
  const epipolar::GroundTile block{plan_.grid.epsg,
                                   std::max(ox, ox + bx * options_.rectification_block_m),
                                   std::max(ey, oy - (by + 1) * options_.rectification_block_m),
                                   std::min(ex, ox + (bx + 1) * options_.rectification_block_m),
                                   std::min(oy, oy - by * options_.rectification_block_m),
                                   plan_.h_min,
                                   plan_.h_max};
  core::Result<epipolar::Rectification> rect =
      epipolar::RectifyTile(plan_.pair, view1_, view2_, block);
  if (!rect.ok()) rect = epipolar::RectifyTile(plan_.pair, view1_, view2_, tile);
  if (!rect.ok()) {
    // At the edges of the common footprint a window seen by both views at a few samples may
    // still be refused (too little overlap to rectify): no value there, as outside the overlap.
    core::LogDebug("dsm", "window {},{} {}x{}: {}", out.x0, out.y0, out.width, out.height,
                   rect.message());
    return g;
  }
  g.rect = *rect;
  // Epipolar origin moved far from 0 so that no tile's window (the tile may reach past its
  // block) nor its SGM footprint leaves the virtual epipolar images [0, 2^22)^2; a multiple of
  // the coarsest pyramid step, so pyramid grids are the same for every tile.
  const int64_t shift = int64_t{1} << 21;
  ShiftRectification(g.rect, static_cast<double>(shift));
  const int64_t vw = 2 * shift, vh = 2 * shift;
  // Left pixels whose ground points can fall in the window: the box at the plan's heights.
  std::vector<double> col, row;
  for (size_t i = 0; i < x.size(); ++i)
    for (double h : {plan_.h_min, plan_.pair.h_ref, plan_.h_max}) {
      const Eigen::Vector2d e = g.rect.ToEpi1(plan_.camera1->Project(x[i], y[i], h));
      col.push_back(e.x());
      row.push_back(e.y());
    }
  g.left_out = tiling::BoundingWindow(col, row).Expanded(2).Intersect({0, 0, vw, vh});
  if (g.left_out.empty()) return g;
  g.sgm = sgm::Footprint(plan_.sgm, g.left_out, vw, vh, vw, vh);
  // Image requests: the core is what the output window needs without SGM context, the halo
  // the SGM context (plus the bicubic kernel), so the seam suite's negative control can drop it.
  const core::Window right_core{g.left_out.x0 - plan_.sgm.dmax, g.left_out.y0,
                                g.left_out.width + plan_.sgm.dmax - plan_.sgm.dmin,
                                g.left_out.height};
  auto request = [&](const epipolar::Affine23& m, const core::Window& core_epi,
                     const core::Window& full_epi, const core::Window& extent, int source) {
    tiling::SourceRequest c = epipolar::EpipolarFootprint(m, core_epi, extent, source);
    const tiling::SourceRequest f = epipolar::EpipolarFootprint(m, full_epi, extent, source);
    if (c.core.empty()) c.core = f.core;
    if (!c.core.empty()) c.halo = Margin(c.core, f.core) + epipolar::kBicubicHalo;
    return c;
  };
  g.image1 = request(g.rect.epi_to_img1, g.left_out, g.sgm.left, plan_.extent1, source1_);
  g.image2 = request(g.rect.epi_to_img2, right_core, g.sgm.right, plan_.extent2, source2_);
  g.seen = !g.image1.core.empty() && !g.image2.core.empty();
  return g;
}

std::vector<core::Window> PairDsmStage::BlockPieces(const core::Window& out) const {
  // A cell belongs to the block holding its centre; blocks start at the grid's origin.
  const double cells_per_block = options_.rectification_block_m / plan_.grid.transform.PixelSizeX();
  const double rows_per_block = options_.rectification_block_m / plan_.grid.transform.PixelSizeY();
  auto runs = [](int64_t a, int64_t n, double per_block) {
    std::vector<std::pair<int64_t, int64_t>> r;  // [first, end) of each block's run of cells
    for (int64_t i = a; i < a + n; ++i) {
      const int64_t b = static_cast<int64_t>(std::floor((i + 0.5) / per_block));
      if (r.empty() || b != static_cast<int64_t>(std::floor((r.back().first + 0.5) / per_block)))
        r.emplace_back(i, i + 1);
      else
        r.back().second = i + 1;
    }
    return r;
  };
  std::vector<core::Window> pieces;
  for (const auto& [y0, y1] : runs(out.y0, out.height, rows_per_block))
    for (const auto& [x0, x1] : runs(out.x0, out.width, cells_per_block))
      pieces.push_back({x0, y0, x1 - x0, y1 - y0});
  return pieces;
}

std::vector<tiling::SourceRequest> PairDsmStage::Footprint(const core::Window& out) const {
  tiling::SourceRequest a, b;
  a.source = source1_;
  b.source = source2_;
  try {
    // The union of the pieces' requests: their bounding window with the largest halo.
    for (const core::Window& piece : BlockPieces(out)) {
      const TileGeometry g = Geometry(piece);
      if (!g.seen) continue;
      for (auto [acc, r] : {std::pair{&a, &g.image1}, std::pair{&b, &g.image2}}) {
        acc->core = acc->core.empty() ? r->core : acc->core.Union(r->core);
        acc->halo = std::max(acc->halo, r->halo);
        acc->bounds = r->bounds;
      }
    }
  } catch (const std::exception&) {
    // Process recomputes the geometry and reports the error as a tile error.
    a.core = b.core = {};
  }
  if (a.core.empty() || b.core.empty()) a.core = b.core = {};
  return {a, b};
}

std::vector<PairDsmStage::TileGeometry> PairDsmStage::SeenPieces(const core::Window& out) const {
  std::vector<TileGeometry> seen;
  for (const core::Window& piece : BlockPieces(out)) {
    try {
      TileGeometry g = Geometry(piece);
      if (g.seen) seen.push_back(std::move(g));
    } catch (const std::exception&) {
      // Process recomputes the geometry and reports the error as a tile error.
    }
  }
  return seen;
}

size_t PairDsmStage::ScratchBytes(const core::Window& out) const {
  // The state the pieces of a window hold between the steps (the pieces of a window are at a
  // step together), from their geometry: both epipolar images (float) and their masks (uint8),
  // the disparities (and confidences) over the left window plus the filters' context.
  size_t state = 0;
  for (const TileGeometry& g : SeenPieces(out)) {
    const size_t disp =
        static_cast<size_t>(g.left_out.Expanded(DisparityContext()).Intersect(g.sgm.left).area());
    state += static_cast<size_t>(g.sgm.left.area() + g.sgm.right.area()) * (sizeof(float) + 1) +
             disp * sizeof(float) * (options_.min_confidence > 0 ? 2 : 1);
  }
  return state;
}

size_t PairDsmStage::ThreadScratchBytes(const core::Window& out) const {
  // Per thread, shared by every pair stage (MatcherScratch, scratch.Doubles): SGM's context for
  // the largest piece (sgm::MatchBytesBound, only the left pixels inside image 1 with the whole
  // range: the others are no data to the matcher) and triangulation's points, at most one per
  // left pixel: x, y, h (24 bytes) and the rasterisation's cells, positions, own and kept copies
  // (16 bytes each).
  size_t most = 0;
  for (const TileGeometry& g : SeenPieces(out))
    most =
        std::max(most, sgm::MatchBytesBound(
                           plan_.sgm, g.sgm.left.width, g.sgm.left.height, g.sgm.right.width,
                           epipolar::PixelsInside(g.rect.epi_to_img1, g.sgm.left, plan_.extent1)) +
                           static_cast<size_t>(g.left_out.area()) * (24 + 4 * 16));
  return most;
}

sgm::SgmContext& PairDsmStage::MatcherScratch(tiling::Scratch& scratch) {
  // One per thread for all pair stages (owner: this function), not one per stage: a run of K
  // pairs would otherwise keep K contexts per thread, each grown to its largest tile.
  static const int kOwner = 0;
  return scratch.Object<sgm::SgmContext>(&kOwner,
                                         [] { return std::make_unique<sgm::SgmContext>(); });
}

// One rectification block's part of an output window on its way through the steps.
struct PairDsmStage::Piece {
  core::Window window;  // output cells of the piece (inside one rectification block)
  TileGeometry g;
  bool active = false;  // seen by both views and both image windows read
  // Resample -> match: both views on their epipolar windows (g.sgm.left / right), grey levels
  // stretched; the masks of the pixels that came from the images, kept until triangulation.
  core::Raster<float> left, right;
  core::Raster<uint8_t> left_valid, right_valid;
  core::Raster<float> disp;  // match -> triangulate: left epipolar pixels, NaN = no match
};

struct PairDsmStage::Work : tiling::StepState {
  std::vector<Piece> pieces;
};

void PairDsmStage::Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
                           tiling::Scratch& scratch) const {
  RunSteps(inputs, out, scratch);
}

std::string PairDsmStage::step_name(int k) const {
  static const char* const kNames[kSteps] = {"resample", "match", "triangulate"};
  return kNames[k];
}

void PairDsmStage::Step(int k, tiling::StepData& data, tiling::Scratch& scratch) const {
  if (k == 0) {
    // A tile across block borders: each piece through its own block's rectification, so that a
    // cell's value never depends on which tile holds it.
    auto work = std::make_unique<Work>();
    for (const core::Window& w : BlockPieces(data.out->window())) {
      work->pieces.emplace_back();
      work->pieces.back().window = w;
      Resample(data.inputs, work->pieces.back(), scratch);
    }
    data.state = std::move(work);
    return;
  }
  Work& work = static_cast<Work&>(*data.state);
  if (k == 1) {
    for (Piece& p : work.pieces) Match(p, scratch);
    return;
  }
  core::Raster<float>& out = *data.out;
  if (work.pieces.size() == 1) return Triangulate(work.pieces[0], out, scratch);
  for (const Piece& p : work.pieces) {
    core::Raster<float> part(p.window);
    Triangulate(p, part, scratch);
    for (int64_t y = 0; y < p.window.height; ++y)
      std::copy_n(part.row(y), p.window.width,
                  out.row(p.window.y0 - out.window().y0 + y) + (p.window.x0 - out.window().x0));
  }
}

void PairDsmStage::Resample(std::span<const core::Raster<float>> inputs, Piece& p,
                            tiling::Scratch& scratch) const {
  {
    CpuTimer t(ns_[0]);
    const tiling::CrsTransform& lonlat = scratch.Object<tiling::CrsTransform>(
        &plan_lonlat_, [&] { return std::make_unique<tiling::CrsTransform>(plan_.grid.wkt); });
    p.g = GeometryWith(p.window, lonlat);
  }
  p.active = p.g.seen && inputs.size() >= 2 && !inputs[0].empty() && !inputs[1].empty();
  if (!p.active) return;
  const epipolar::Rectification& rect = p.g.rect;
  // NaN (outside the image or the read window) becomes 0 for the matcher and invalidates the
  // pixels it touches.
  p.left = core::Raster<float>(p.g.sgm.left);
  p.right = core::Raster<float>(p.g.sgm.right);
  {
    CpuTimer t(ns_[1]);
    epipolar::ResampleEpipolar(rect.epi_to_img1, inputs[0], p.left);
    epipolar::ResampleEpipolar(rect.epi_to_img2, inputs[1], p.right);
  }
  p.right_valid = core::Raster<uint8_t>(p.g.sgm.right, 0);
  p.left_valid = core::Raster<uint8_t>(p.g.sgm.left, 0);
  const float lo = static_cast<float>(plan_.stretch_lo),
              gain = static_cast<float>(plan_.stretch_gain);
  for (auto [img, valid] : {std::pair{&p.left, &p.left_valid}, std::pair{&p.right, &p.right_valid}})
    for (size_t i = 0; i < img->size(); ++i) {
      float& v = img->data()[i];
      const bool ok = std::isfinite(v);
      valid->data()[i] = ok;
      v = ok ? (v - lo) * gain : 0.0f;
    }
  DropFlatPixels(p.left, plan_.sgm.census_width, plan_.sgm.census_height, p.left_valid);
  DropFlatPixels(p.right, plan_.sgm.census_width, plan_.sgm.census_height, p.right_valid);
  FillNodataWithNoise(p.left_valid, 0x1ef7, p.left);
  FillNodataWithNoise(p.right_valid, 0x5167, p.right);
}

int64_t PairDsmStage::DisparityContext() const {
  return (options_.edge_band_px > 0 ? options_.edge_band_px + options_.edge_max_gap_px + 1 : 0) +
         (options_.wall_slope_m > 0 ? options_.wall_radius_px : 0) + options_.guided_radius +
         options_.ramp_radius_px +
         (options_.min_confidence > 0 ? options_.confidence_radius_px : 0);
}

void PairDsmStage::Match(Piece& p, tiling::Scratch& scratch) const {
  if (!p.active) return;
  // Disparities over the left window plus the disparity filters' context (inside SGM's halo).
  p.disp = core::Raster<float>(p.g.left_out.Expanded(DisparityContext()).Intersect(p.g.sgm.left));
  {
    CpuTimer t(ns_[2]);
    sgm::SgmContext& ctx = MatcherScratch(scratch);
    core::Raster<float> conf;
    if (options_.min_confidence > 0) conf = core::Raster<float>(p.disp.window());
    if (core::Status s = sgm::MatchTile(plan_.sgm, p.left, p.right, &p.disp,
                                        options_.min_confidence > 0 ? &conf : nullptr, &ctx,
                                        &p.left_valid, &p.right_valid);
        !s.ok())
      throw core::Error(s.message());
    FilterDisparities(p.disp, conf, p.left);
  }
  // The grey levels are matched; triangulation needs the masks only.
  p.left = {};
  p.right = {};
}

void PairDsmStage::FilterDisparities(core::Raster<float>& disp, const core::Raster<float>& conf,
                                     const core::Raster<float>& left) const {
  if (options_.min_confidence > 0)
    RemoveUnconfident(disp, conf, static_cast<float>(options_.min_confidence),
                      options_.confidence_radius_px, edge_step_px_);
  if (options_.guided_radius > 0)
    GuidedMedian(disp, left, options_.guided_radius,
                 static_cast<float>(options_.guided_sigma_grey));
  if (options_.ramp_radius_px > 0)
    RemoveRamps(disp, options_.ramp_radius_px, edge_step_px_,
                static_cast<float>(options_.ramp_tolerance_px));
  if (options_.edge_band_px > 0) {
    FatteningOptions f;
    f.band = options_.edge_band_px;
    f.step_px = edge_step_px_;
    f.max_gap = options_.edge_max_gap_px;
    f.occluded_side_only = options_.edge_occluded_side_only;
    f.higher_is_larger = plan_.pair.k_min + plan_.pair.k_max > 0;
    RemoveFatteningBand(disp, f);
  }
  if (options_.wall_slope_m > 0) {
    // Metres per pixel to disparity pixels per pixel: the larger |disparity per metre|, so
    // that nowhere in the scene a wall passes the limit.
    const double k = std::max(std::abs(plan_.pair.k_min), std::abs(plan_.pair.k_max));
    RemoveSteepDisparities(disp, options_.wall_radius_px,
                           static_cast<float>(options_.wall_slope_m * k));
  }
}

void PairDsmStage::Triangulate(const Piece& p, core::Raster<float>& out,
                               tiling::Scratch& scratch) const {
  std::fill(out.values().begin(), out.values().end(), kNanF);
  if (!p.active) return;
  // Valid disparities -> ground points (grid CRS x, y and height).
  Points pts{scratch.Doubles(0), scratch.Doubles(1), scratch.Doubles(2)};
  pts.x.clear();
  pts.y.clear();
  pts.h.clear();
  Transforms& tr = scratch.Object<Transforms>(&ns_[3], [&] {
    auto t = std::make_unique<Transforms>();
    t->to_grid = std::make_unique<tiling::CrsTransform>("", plan_.grid.wkt);  // WGS84 -> grid
    return t;
  });
  {
    CpuTimer t(ns_[3]);
    if (options_.exact_triangulation) {
      TriangulateExact(p, pts);
      tr.to_grid->Transform(pts.x.size(), pts.x.data(), pts.y.data());
    } else {
      TriangulateLattice(p, *tr.to_grid, scratch, pts);
    }
  }
  CpuTimer t(ns_[4]);
  Rasterize(pts, out);
}

bool PairDsmStage::ValidMatch(const Piece& p, int64_t u, int64_t v, float d) {
  const core::Window& lw = p.left_valid.window();
  const core::Window& rw = p.g.sgm.right;
  if (!std::isfinite(d) || !p.left_valid(u - lw.x0, v - lw.y0)) return false;
  const int64_t xr = static_cast<int64_t>(std::floor(u + 0.5 - d));
  return xr >= rw.x0 && xr < rw.x1() && p.right_valid(xr - rw.x0, v - rw.y0);
}

void PairDsmStage::TriangulateExact(const Piece& p, Points& pts) const {
  const core::Window& lw = p.g.left_out;
  const core::Window& dw = p.disp.window();
  for (int64_t v = lw.y0; v < lw.y1(); ++v)
    for (int64_t u = lw.x0; u < lw.x1(); ++u) {
      const float d = p.disp(u - dw.x0, v - dw.y0);
      if (!ValidMatch(p, u, v, d)) continue;
      const epipolar::GroundPoint q =
          epipolar::Triangulate(p.g.rect, *plan_.camera1, *plan_.camera2, u + 0.5, v + 0.5, d);
      if (!q.ok) continue;
      pts.x.push_back(q.lon);
      pts.y.push_back(q.lat);
      pts.h.push_back(q.h);
    }
}

void PairDsmStage::TriangulateLattice(const Piece& p, const tiling::CrsTransform& to_grid,
                                      tiling::Scratch& scratch, Points& pts) const {
  // Lattice of exact triangulations, trilinear in between: nodes every options_.lattice_step_px
  // epipolar pixels (u, v, on pixel centres) and options_.lattice_step_d disparities spanning
  // [dmin, dmax]. The nodes sit on multiples of the step in the block's epipolar frame, not
  // at the tile's corner, so that a pixel's point is the same whatever tile computes it
  // (anchored at the tile, 59 % of the cells differed by millimetres between tilings).
  const core::Window& lw = p.g.left_out;
  const core::Window& dw = p.disp.window();
  const int64_t step = options_.lattice_step_px;
  const int64_t ua = lw.x0 / step * step, va = lw.y0 / step * step;  // lw.x0, y0 > 0
  const double u0 = ua + 0.5, v0 = va + 0.5;
  const int nu = static_cast<int>((lw.x1() - 1 - ua + step - 1) / step) + 1;
  const int nv = static_cast<int>((lw.y1() - 1 - va + step - 1) / step) + 1;
  const int nd =
      (plan_.sgm.dmax - plan_.sgm.dmin + options_.lattice_step_d - 1) / options_.lattice_step_d + 1;
  const size_t nn = static_cast<size_t>(nu) * nv * nd;
  std::vector<double>& nx = scratch.Doubles(3);
  std::vector<double>& ny = scratch.Doubles(4);
  std::vector<double>& nh = scratch.Doubles(5);
  nx.assign(nn, kNan);
  ny.assign(nn, kNan);
  nh.assign(nn, kNan);
  auto node = [&](int i, int j, int k) { return (static_cast<size_t>(j) * nu + i) * nd + k; };
  for (int j = 0; j < nv; ++j)
    for (int i = 0; i < nu; ++i)
      for (int k = 0; k < nd; ++k) {
        const epipolar::GroundPoint q = epipolar::Triangulate(
            p.g.rect, *plan_.camera1, *plan_.camera2, u0 + i * options_.lattice_step_px,
            v0 + j * options_.lattice_step_px, plan_.sgm.dmin + k * options_.lattice_step_d);
        if (!q.ok) continue;
        const size_t n = node(i, j, k);
        nx[n] = q.lon;
        ny[n] = q.lat;
        nh[n] = q.h;
      }
  to_grid.Transform(nn, nx.data(), ny.data());
  for (int64_t v = lw.y0; v < lw.y1(); ++v) {
    const double fv = (v + 0.5 - v0) / options_.lattice_step_px;
    const int j = std::min(static_cast<int>(fv), std::max(nv - 2, 0));
    const double bv = nv > 1 ? fv - j : 0;
    for (int64_t u = lw.x0; u < lw.x1(); ++u) {
      const float d = p.disp(u - dw.x0, v - dw.y0);
      if (!ValidMatch(p, u, v, d)) continue;
      const double fu = (u + 0.5 - u0) / options_.lattice_step_px;
      const int i = std::min(static_cast<int>(fu), std::max(nu - 2, 0));
      const double bu = nu > 1 ? fu - i : 0;
      const double fd = (d - plan_.sgm.dmin) / options_.lattice_step_d;
      const int k = std::clamp(static_cast<int>(std::floor(fd)), 0, std::max(nd - 2, 0));
      const double bd = nd > 1 ? fd - k : 0;
      double acc[3] = {0, 0, 0};
      for (int c = 0; c < 8; ++c) {
        const int di = c & 1, dj = (c >> 1) & 1, dk = (c >> 2) & 1;
        const double w = (di ? bu : 1 - bu) * (dj ? bv : 1 - bv) * (dk ? bd : 1 - bd);
        if (w == 0) continue;
        const size_t n =
            node(std::min(i + di, nu - 1), std::min(j + dj, nv - 1), std::min(k + dk, nd - 1));
        acc[0] += w * nx[n];
        acc[1] += w * ny[n];
        acc[2] += w * nh[n];
      }
      pts.x.push_back(acc[0]);
      pts.y.push_back(acc[1]);
      pts.h.push_back(acc[2]);
    }
  }
}

void PairDsmStage::Rasterize(const Points& pts, core::Raster<float>& out) const {
  // Per cell, the median height of its points (RasterizeCells), over the tile plus the
  // visibility margin; the tile's cells are written.
  const core::Window& tw = out.window();
  const core::Window w = tw.Expanded(vis_margin_).Intersect(plan_.grid.full_window());
  std::vector<std::pair<int64_t, float>> cells;
  std::vector<Eigen::Vector2d> at;  // cell-relative column, row of each entry of `cells`
  cells.reserve(pts.x.size());
  for (size_t i = 0; i < pts.x.size(); ++i) {
    if (!std::isfinite(pts.x[i]) || !std::isfinite(pts.y[i]) || !std::isfinite(pts.h[i])) continue;
    double c, r;
    plan_.grid.transform.GeoToPixel(pts.x[i], pts.y[i], c, r);
    c -= static_cast<double>(w.x0);
    r -= static_cast<double>(w.y0);
    const int64_t ci = static_cast<int64_t>(std::floor(c));
    const int64_t ri = static_cast<int64_t>(std::floor(r));
    if (ci < 0 || ri < 0 || ci >= w.width || ri >= w.height) continue;
    cells.emplace_back(ri * w.width + ci, static_cast<float>(pts.h[i]));
    at.emplace_back(c, r);
  }
  if (options_.visibility_tolerance_m > 0) DropHidden(tw, w, at, cells);
  // Keep the tile's cells, indexed in the tile.
  std::vector<std::pair<int64_t, float>> own;
  own.reserve(cells.size());
  for (const auto& [idx, h] : cells) {
    const int64_t ci = idx % w.width + w.x0 - tw.x0, ri = idx / w.width + w.y0 - tw.y0;
    if (ci < 0 || ri < 0 || ci >= tw.width || ri >= tw.height) continue;
    own.emplace_back(ri * tw.width + ci, h);
  }
  RasterizeCells(own, options_.cell_spread_m, options_.cell_upper_quantile, out.data());
}

void PairDsmStage::OccludingSurface(const core::Window& w,
                                    std::vector<std::pair<int64_t, float>> kept,
                                    std::vector<float>& surface) const {
  std::fill(surface.begin(), surface.end(), kNanF);
  if (options_.visibility_quantile > 0)
    RasterizeCells(kept, 1e-9, options_.visibility_quantile, surface.data());
  else
    RasterizeCells(kept, options_.cell_spread_m, options_.cell_upper_quantile, surface.data());
  const int dr = options_.visibility_dilate_cells;
  if (dr <= 0) return;
  // Upper envelope: the (2 dr + 1)^2 maximum, no-data cells (as -inf) taking no part.
  constexpr float kLow = -std::numeric_limits<float>::infinity();
  for (float& v : surface)
    if (!std::isfinite(v)) v = kLow;
  std::vector<float> dilated(surface.size());
  const int rows = static_cast<int>(w.height), cols = static_cast<int>(w.width);
  cv::dilate(cv::Mat(rows, cols, CV_32F, surface.data()),
             cv::Mat(rows, cols, CV_32F, dilated.data()),
             cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * dr + 1, 2 * dr + 1)));
  for (float& v : dilated)
    if (v == kLow) v = kNanF;
  surface.swap(dilated);
}

void PairDsmStage::DropHidden(const core::Window& tw, const core::Window& w,
                              const std::vector<Eigen::Vector2d>& at,
                              std::vector<std::pair<int64_t, float>>& cells) const {
  // Occluding surface (the first DSM, or an upper envelope), then every point whose line of
  // sight to a satellite passes more than the tolerance under it is dropped; repeated against
  // the surface of the kept points. A pass tests the points within `margin` cells of the tile
  // (the last pass the tile's only): each pass's lines of sight then stay inside the context.
  const int64_t pass_margin = vis_margin_ / options_.visibility_passes;
  std::vector<float> surface(static_cast<size_t>(w.width * w.height));
  float top = 0;  // highest cell of `surface`
  // The highest cell of `surface` in each kBlock x kBlock block (-inf: none): a step whose block
  // is nowhere above the line of sight by the tolerance cannot be hidden there, and neither can
  // the next steps in that block, which are higher. They are skipped up to the last step that
  // is surely still inside the block (a step's position is computed from s alone, as before, so
  // the steps tested and their outcome are the same as testing every one).
  constexpr int64_t kBlock = 16;
  const int64_t bw = (w.width + kBlock - 1) / kBlock, bh = (w.height + kBlock - 1) / kBlock;
  std::vector<float> block_top(static_cast<size_t>(bw * bh));
  const double tol = options_.visibility_tolerance_m;
  // Whether point k's line of sight to either satellite passes more than the tolerance under
  // `surface` (followed in half-cell steps up to kVisibilityHeightM above the point).
  auto hidden = [&](size_t k) {
    const double c = at[k].x(), r = at[k].y();
    for (const Eigen::Vector2d& t : toward_sat_) {
      const double per_cell = std::max(std::abs(t.x()), std::abs(t.y()));
      if (per_cell <= 0) continue;
      const double dh = 0.5 / per_cell;  // metres of height per half-cell step
      for (int s = 1; s * dh <= kVisibilityHeightM; ++s) {
        const double h = cells[k].second + s * dh;
        if (h > top) break;
        const double cc = c + t.x() * s * dh, rr = r + t.y() * s * dh;
        if (cc < 0 || rr < 0 || cc >= static_cast<double>(w.width) ||
            rr >= static_cast<double>(w.height))
          break;
        const int64_t ci = static_cast<int64_t>(cc), ri = static_cast<int64_t>(rr);
        const int64_t bx = ci / kBlock, by = ri / kBlock;
        if (!(block_top[static_cast<size_t>(by * bw + bx)] > h + tol)) {
          // Steps (in units of s) to the block's edges along the ray; one less than the exit, so
          // that no step outside the block is skipped by rounding.
          double exit = std::numeric_limits<double>::infinity();
          if (t.x() > 0) exit = std::min(exit, ((bx + 1) * kBlock - cc) / (t.x() * dh));
          if (t.x() < 0) exit = std::min(exit, (cc - bx * kBlock) / (-t.x() * dh));
          if (t.y() > 0) exit = std::min(exit, ((by + 1) * kBlock - rr) / (t.y() * dh));
          if (t.y() < 0) exit = std::min(exit, (rr - by * kBlock) / (-t.y() * dh));
          const double skip = std::floor(exit) - 1;
          if (skip >= 1) s += static_cast<int>(std::min(skip, kVisibilityHeightM / dh));
          continue;
        }
        const int64_t idx = ri * w.width + ci;
        if (idx == cells[k].first) continue;
        const float v = surface[static_cast<size_t>(idx)];
        if (std::isfinite(v) && v > h + tol) return true;
      }
    }
    return false;
  };
  std::vector<uint8_t> keep(cells.size(), 1);
  for (int pass = 0; pass < options_.visibility_passes; ++pass) {
    std::vector<std::pair<int64_t, float>> kept;
    kept.reserve(cells.size());
    for (size_t k = 0; k < cells.size(); ++k)
      if (keep[k]) kept.push_back(cells[k]);
    OccludingSurface(w, std::move(kept), surface);
    top = -std::numeric_limits<float>::infinity();
    std::fill(block_top.begin(), block_top.end(), -std::numeric_limits<float>::infinity());
    for (int64_t y = 0; y < w.height; ++y)
      for (int64_t x = 0; x < w.width; ++x)
        if (const float v = surface[static_cast<size_t>(y * w.width + x)]; std::isfinite(v)) {
          top = std::max(top, v);
          float& b = block_top[static_cast<size_t>(y / kBlock * bw + x / kBlock)];
          b = std::max(b, v);
        }
    const core::Window tested = tw.Expanded(pass_margin * (options_.visibility_passes - 1 - pass));
    for (size_t k = 0; k < cells.size(); ++k) {
      if (!keep[k]) continue;
      const int64_t ci = static_cast<int64_t>(at[k].x()) + w.x0,
                    ri = static_cast<int64_t>(at[k].y()) + w.y0;
      // Outside `tested`: context the next passes' lines of sight do not reach.
      const bool inside =
          ci >= tested.x0 && ri >= tested.y0 && ci < tested.x1() && ri < tested.y1();
      if (!inside || hidden(k)) keep[k] = 0;
    }
  }
  std::vector<std::pair<int64_t, float>> seen;
  seen.reserve(cells.size());
  for (size_t k = 0; k < cells.size(); ++k)
    if (keep[k]) seen.push_back(cells[k]);
  cells.swap(seen);
}

void RasterizeCells(std::vector<std::pair<int64_t, float>>& cells, double spread_m,
                    double upper_quantile, float* out) {
  if (cells.empty()) return;
  // Sorted as std::sort sorts the pairs, but grouped by cell with a counting sort first (the
  // indices are a window's cells, a handful of points each), then each cell's heights ordered.
  int64_t last = 0;
  for (const auto& c : cells) last = std::max(last, c.first);
  std::vector<uint32_t> first(static_cast<size_t>(last) + 2, 0);
  for (const auto& c : cells) ++first[static_cast<size_t>(c.first) + 1];
  std::partial_sum(first.begin(), first.end(), first.begin());
  std::vector<std::pair<int64_t, float>> grouped(cells.size());
  for (const auto& c : cells) grouped[first[static_cast<size_t>(c.first)]++] = c;
  cells.swap(grouped);
  for (size_t a = 0; a < cells.size();) {
    size_t b = a;
    while (b < cells.size() && cells[b].first == cells[a].first) ++b;
    std::sort(cells.begin() + static_cast<std::ptrdiff_t>(a),
              cells.begin() + static_cast<std::ptrdiff_t>(b));
    const size_t n = b - a;
    float m = n % 2 ? cells[a + n / 2].second
                    : 0.5f * (cells[a + n / 2 - 1].second + cells[a + n / 2].second);
    // A cell whose points spread over a step holds a wall (points down its face) or a roof
    // edge with points pulled down: its surface is the top, the upper quantile.
    if (spread_m > 0 && cells[b - 1].second - cells[a].second > spread_m)
      m = cells[a + std::min(n - 1, static_cast<size_t>(upper_quantile * n))].second;
    out[cells[a].first] = m;
    a = b;
  }
}

tiling::SourceRequest HoleFillStage::Footprint(const core::Window& out) const {
  tiling::SourceRequest r;
  r.core = out;
  r.halo = radius_;
  r.bounds = grid_;
  return r;
}

void FillHoles(const core::Raster<float>& values, const core::Raster<float>& decide, int radius,
               double step_m, core::Raster<float>& out) {
  const core::Window& w = out.window();
  auto at = [](const core::Raster<float>& r, int64_t x, int64_t y) {
    const core::Window& rw = r.window();
    if (x < rw.x0 || y < rw.y0 || x >= rw.x1() || y >= rw.y1()) return kNanF;
    return r(x - rw.x0, y - rw.y0);
  };
  static constexpr int kDirs[4][2] = {{1, 0}, {0, 1}, {1, 1}, {1, -1}};
  for (int64_t y = w.y0; y < w.y1(); ++y)
    for (int64_t x = w.x0; x < w.x1(); ++x) {
      if (!std::isnan(at(decide, x, y))) {
        out(x - w.x0, y - w.y0) = at(values, x, y);
        continue;
      }
      float best = std::numeric_limits<float>::infinity();
      for (const auto& d : kDirs) {
        int ka = 0, kb = 0;
        float a = kNanF, b = kNanF;
        for (int k = 1; k <= radius && ka == 0; ++k)
          if (float s = at(decide, x + k * d[0], y + k * d[1]); !std::isnan(s)) ka = k, a = s;
        for (int k = 1; k <= radius && kb == 0; ++k)
          if (float s = at(decide, x - k * d[0], y - k * d[1]); !std::isnan(s)) kb = k, b = s;
        if (ka == 0 || kb == 0) continue;
        // Across a step the hole's surface is unknown (which side reaches how far is not in
        // the data): this direction says nothing.
        if (step_m > 0 && std::abs(a - b) > step_m) continue;
        a = at(values, x + ka * d[0], y + ka * d[1]);
        b = at(values, x - kb * d[0], y - kb * d[1]);
        best = std::min(best, (a * kb + b * ka) / static_cast<float>(ka + kb));
      }
      out(x - w.x0, y - w.y0) = std::isfinite(best) ? best : kNanF;
    }
}

void HoleFillStage::Process(const core::Raster<float>& in, core::Raster<float>& out,
                            tiling::Scratch&) const {
  FillHoles(in, in, radius_, step_m_, out);
}

tiling::Pipeline DsmSetup::pipeline() const {
  tiling::Pipeline p;
  p.branches = {stage.get()};
  if (fill) p.post = {fill.get()};
  return p;
}

core::Result<DsmSetup> PrepareDsm(const DsmOptions& o, const tiling::EngineOptions& eo) {
  DsmSetup setup;
  // First: the engine holds GDAL's block cache within the memory plan from here on (the
  // planning pass reads decimated image samples through it).
  setup.engine = std::make_unique<tiling::Engine>(eo);
  core::Result<DsmPlan> plan = PlanDsm(o);
  if (!plan.ok()) return plan.status();
  core::Result<std::unique_ptr<tiling::RasterSource>> s1 =
      tiling::RasterSource::Open(o.image1, o.band, eo.block_size);
  if (!s1.ok()) return s1.status();
  core::Result<std::unique_ptr<tiling::RasterSource>> s2 =
      tiling::RasterSource::Open(o.image2, o.band, eo.block_size);
  if (!s2.ok()) return s2.status();
  const int id1 = setup.engine->AddSource(std::move(s1).value());
  const int id2 = setup.engine->AddSource(std::move(s2).value());
  setup.plan = *plan;
  core::LogInfo("dsm",
                "pair {} / {}: grid {} x {} at {} m (EPSG {}), heights [{:.1f}, {:.1f}] m, "
                "disparities [{}, {}] px, intersection {:.1f} deg",
                plan->name1, plan->name2, plan->grid.width, plan->grid.height,
                plan->grid.transform.PixelSizeX(), plan->grid.epsg, plan->h_min, plan->h_max,
                plan->pair.dmin, plan->pair.dmax, plan->pair.intersection_deg);
  setup.stage = std::make_unique<PairDsmStage>(std::move(plan).value(), o, id1, id2);
  if (o.fill_radius > 0)
    setup.fill = std::make_unique<HoleFillStage>(o.fill_radius, setup.plan.grid.full_window(),
                                                 o.fill_step_m);
  return setup;
}

core::Result<DsmRun> RunDsm(const DsmOptions& o, const tiling::EngineOptions& eo) {
  core::Result<DsmSetup> setup = PrepareDsm(o, eo);
  if (!setup.ok()) return setup.status();
  tiling::WriterOptions wo;
  wo.nodata = kNan;
  wo.metadata["SAT2DSM_PRODUCT"] = "dsm";
  wo.metadata["SAT2DSM_HEIGHTS"] = "metres above the WGS84 ellipsoid";
  wo.metadata["SAT2DSM_IMAGE1"] = std::filesystem::path(o.image1).filename().string();
  wo.metadata["SAT2DSM_IMAGE2"] = std::filesystem::path(o.image2).filename().string();
  core::Result<tiling::RunReport> r =
      setup->engine->RunToFile(setup->pipeline(), setup->plan.grid, o.out, wo);
  if (!r.ok()) return r.status();
  // The product is in place; until its report is too, a failure must not leave it looking done.
  core::RemoveUnlessKept product(o.out);
  DsmRun run;
  run.report = *r;
  run.plan = setup->plan;
  run.steps = setup->stage->step_seconds();
  // Completeness of the written product, read back in strips.
  {
    core::Result<core::Dataset> ds = core::Dataset::Open(o.out);
    if (!ds.ok()) return ds.status();
    for (int64_t y = 0; y < ds->height(); y += 256) {
      const core::Window w{0, y, ds->width(), std::min<int64_t>(256, ds->height() - y)};
      const core::Raster<float> strip = ds->ReadFloat(w, 1, kNanF);
      for (float v : strip.values()) run.valid_cells += std::isfinite(v) ? 1 : 0;
    }
    run.cells = ds->width() * ds->height();
  }
  if (!o.reference.empty()) {
    core::Result<evaluation::DemGrid> dsm = evaluation::LoadDem(o.out);
    if (!dsm.ok()) return dsm.status();
    core::Result<evaluation::DemGrid> ref = evaluation::LoadDem(o.reference);
    if (!ref.ok()) return ref.status();
    const evaluation::EvaluateOptions eval_options;
    core::Result<evaluation::Evaluation> e = evaluation::Evaluate(*dsm, *ref, eval_options);
    if (!e.ok()) return core::Status::Failure("--reference " + o.reference + ": " + e.message());
    run.reference = evaluation::ToJson(*e, *ref, eval_options);
  }
  nlohmann::json j = r->ToJson();
  j["command"] = "dsm";
  j["images"] = {o.image1, o.image2};
  j["orientation"] = o.orientation;
  j["out"] = o.out;
  j["pair"] = run.plan.ToJson();
  j["dsm_step_cpu_seconds"] = run.steps.ToJson();
  j["rasterization"] = {{"cell_value",
                         "median of the triangulated points in the cell; their upper quantile "
                         "when they spread over more than cell_spread_m"},
                        {"cell_spread_m", o.cell_spread_m},
                        {"cell_upper_quantile", o.cell_upper_quantile},
                        {"visibility_tolerance_m", o.visibility_tolerance_m},
                        {"visibility_quantile", o.visibility_quantile},
                        {"visibility_dilate_cells", o.visibility_dilate_cells},
                        {"visibility_passes", o.visibility_passes},
                        {"min_confidence", o.min_confidence},
                        {"confidence_radius_px", o.confidence_radius_px},
                        {"fill_radius_cells", o.fill_radius},
                        {"triangulation", o.exact_triangulation ? "exact" : "lattice"}};
  j["valid_cells"] = run.valid_cells;
  j["cells"] = run.cells;
  j["valid_fraction"] =
      run.cells > 0 ? static_cast<double>(run.valid_cells) / static_cast<double>(run.cells) : 0.0;
  if (!run.reference.is_null()) j["reference"] = run.reference;
  run.json = j;
  if (core::Status st = tiling::WriteReportJson(o.report, o.out, j); !st.ok()) return st;
  product.Keep();
  return run;
}

}  // namespace sat2dsm::stages::dsm

// Local affine rectification of RPC pairs, bicubic epipolar resampling, triangulation (rectify.h).
#include "stages/epipolar/rectify.h"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <memory>
#include <opencv2/features2d.hpp>

#include "stages/sgm/sgm.h"
#include "tiling/footprint.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::epipolar {
namespace {

constexpr float kNanF = std::numeric_limits<float>::quiet_NaN();

struct LonLat {
  double lon, lat;
};

// Grid CRS (EPSG code) -> lon/lat, one per thread and code: making one (a proj.db look-up, WKT
// parsed twice) takes milliseconds, and the plan of a 40000-px scene rectifies each of its
// thousands of tiles (44 s of one core for 6480 tiles when each call made its own).
const tiling::CrsTransform& ToLonLat(int epsg) {
  thread_local std::map<int, std::unique_ptr<tiling::CrsTransform>> cache;
  std::unique_ptr<tiling::CrsTransform>& t = cache[epsg];
  if (!t) t = std::make_unique<tiling::CrsTransform>(tiling::WktFromEpsg(epsg).value());
  return *t;
}

// Ground samples of a tile: an n x n grid of UTM points (corners included) as lon/lat.
std::vector<LonLat> SampleTile(const GroundTile& t, int n) {
  const tiling::CrsTransform& to_ll = ToLonLat(t.epsg);
  std::vector<double> x, y;
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) {
      x.push_back(t.xmin + (t.xmax - t.xmin) * i / (n - 1));
      y.push_back(t.ymin + (t.ymax - t.ymin) * j / (n - 1));
    }
  to_ll.Transform(x.size(), x.data(), y.data());
  std::vector<LonLat> out;
  for (size_t k = 0; k < x.size(); ++k)
    if (std::isfinite(x[k]) && std::isfinite(y[k])) out.push_back({x[k], y[k]});
  return out;
}

bool Inside(const core::Window& w, const Eigen::Vector2d& p) {
  return p.allFinite() && p.x() >= w.x0 && p.y() >= w.y0 && p.x() <= w.x1() && p.y() <= w.y1();
}

// The linear parts of the rectification at ground point g (lon, lat, h): epi1 = l1 (p1 - p1_0),
// epi2 = l2 (p2 - p2_0), rows equal for every ground point of the affine cameras and columns equal
// at height g.z().
struct LocalRect {
  Eigen::Matrix2d l1, l2;
  Eigen::Vector2d p1_0, p2_0;
  double Disparity(const core::RpcCamera& c1, const core::RpcCamera& c2, double lon, double lat,
                   double h) const {
    const Eigen::Vector2d a = l1 * (c1.Project(lon, lat, h) - p1_0);
    const Eigen::Vector2d b = l2 * (c2.Project(lon, lat, h) - p2_0);
    return a.x() - b.x();
  }
};

core::Result<LocalRect> MakeLocalRect(const core::RpcCamera& c1, const core::RpcCamera& c2,
                                      const Eigen::Vector3d& g) {
  const core::AffineCamera a1 = c1.LocalAffine(g.x(), g.y(), g.z());
  const core::AffineCamera a2 = c2.LocalAffine(g.x(), g.y(), g.z());
  if (!a1.m.allFinite() || !a2.m.allFinite() || !a1.pixel0.allFinite() || !a2.pixel0.allFinite())
    return core::Status::Failure("the RPCs cannot be linearised at the tile centre");
  // Scale ground axes to comparable magnitudes (metres) so the cross products are well conditioned.
  const Eigen::Vector2d mpd = core::MetresPerDegree(g.y(), g.z());
  const Eigen::Vector3d s(1 / mpd.x(), 1 / mpd.y(), 1.0);
  const Eigen::Matrix<double, 2, 3> m1 = a1.m * s.asDiagonal(), m2 = a2.m * s.asDiagonal();
  const Eigen::Vector3d v1 = m1.row(0).transpose().cross(m1.row(1).transpose());  // ray 1
  const Eigen::Vector3d v2 = m2.row(0).transpose().cross(m2.row(1).transpose());  // ray 2
  Eigen::Vector2d e1 = m1 * v2, e2 = m2 * v1;  // epipolar directions in images 1 and 2
  if (e1.norm() < 1e-12 * v2.norm() * m1.norm() || e2.norm() < 1e-12 * v1.norm() * m2.norm())
    return core::Status::Failure("the two views look along the same ray (no baseline)");
  e1.normalize();
  e2.normalize();
  // Columns of image 1 keep increasing with epipolar x (|angle| < 90 degrees): no mirroring.
  if (e1.x() < 0) e1 = -e1;
  const Eigen::Vector2d n1(-e1.y(), e1.x()), n2(-e2.y(), e2.x());
  const Eigen::Vector3d t = v1.cross(v2);
  const double s_row = n1.dot(m1 * t) / n2.dot(m2 * t);
  const Eigen::Matrix2d h1 = m1.leftCols<2>(), h2 = m2.leftCols<2>();
  if (std::abs(h2.determinant()) < 1e-12 * h2.squaredNorm())
    return core::Status::Failure("image 2's camera is degenerate at the tile centre");
  const Eigen::RowVector2d alpha = e1.transpose() * h1 * h2.inverse();
  LocalRect r;
  r.l1.row(0) = e1.transpose();
  r.l1.row(1) = n1.transpose();
  r.l2.row(0) = alpha;
  r.l2.row(1) = s_row * n2.transpose();
  r.p1_0 = a1.pixel0;
  r.p2_0 = a2.pixel0;
  return r;
}

Affine23 Compose(const Eigen::Matrix2d& l, const Eigen::Vector2d& p0, const Eigen::Vector2d& o) {
  // epi = l (p - p0) + o
  Affine23 a;
  a.leftCols<2>() = l;
  a.col(2) = o - l * p0;
  return a;
}

Affine23 Inverse(const Affine23& a) {
  Affine23 b;
  const Eigen::Matrix2d li = a.leftCols<2>().inverse();
  b.leftCols<2>() = li;
  b.col(2) = -li * a.col(2);
  return b;
}

}  // namespace

core::Status GroundTile::Validate() const {
  if (epsg <= 0) return core::Status::Failure("ground tile: an EPSG code is required");
  if (!(xmax > xmin) || !(ymax > ymin))
    return core::Status::Failure(
        fmt::format("ground tile: empty window x [{}, {}] y [{}, {}] m", xmin, xmax, ymin, ymax));
  if (!(h_max >= h_min) || !std::isfinite(h_min) || !std::isfinite(h_max))
    return core::Status::Failure(
        fmt::format("ground tile: height range [{}, {}] m is empty or not finite", h_min, h_max));
  return core::Status::Ok();
}

core::Result<PairPlan> PlanPair(const View& v1, const View& v2, const GroundTile& scene,
                                const PairPlanOptions& options) {
  if (core::Status s = scene.Validate(); !s.ok()) return s;
  PairPlan plan;
  plan.scene = scene;
  plan.h_ref = 0.5 * (scene.h_min + scene.h_max);
  const std::vector<LonLat> pts = SampleTile(scene, std::max(options.samples, 2));
  int both = 0;
  double dlo = std::numeric_limits<double>::infinity(), dhi = -dlo;
  plan.k_min = dlo;
  plan.k_max = dhi;
  for (const LonLat& p : pts) {
    const bool in1 = Inside(v1.extent, v1.camera->Project(p.lon, p.lat, plan.h_ref));
    const bool in2 = Inside(v2.extent, v2.camera->Project(p.lon, p.lat, plan.h_ref));
    if (!in1 || !in2) continue;
    ++both;
    core::Result<LocalRect> r = MakeLocalRect(*v1.camera, *v2.camera, {p.lon, p.lat, plan.h_ref});
    if (!r.ok()) return core::Status::Failure(v1.name + " / " + v2.name + ": " + r.message());
    for (double h : {scene.h_min, scene.h_max}) {
      const double d = r->Disparity(*v1.camera, *v2.camera, p.lon, p.lat, h);
      dlo = std::min(dlo, d);
      dhi = std::max(dhi, d);
    }
    const double k = r->Disparity(*v1.camera, *v2.camera, p.lon, p.lat, plan.h_ref + 1.0);
    plan.k_min = std::min(plan.k_min, k);
    plan.k_max = std::max(plan.k_max, k);
  }
  plan.overlap_fraction = pts.empty() ? 0.0 : static_cast<double>(both) / pts.size();
  if (both == 0)
    return core::Status::Failure(fmt::format(
        "pair {} / {}: the views do not overlap on the scene x [{}, {}] y [{}, {}] m (EPSG:{}) "
        "at h = {} m: choose another pair or check the RPCs",
        v1.name, v2.name, scene.xmin, scene.xmax, scene.ymin, scene.ymax, scene.epsg, plan.h_ref));
  if (std::max(std::abs(plan.k_min), std::abs(plan.k_max)) < options.min_px_per_metre)
    return core::Status::Failure(
        fmt::format("pair {} / {}: {:.2g} px of disparity per metre of height: no usable baseline",
                    v1.name, v2.name, std::max(std::abs(plan.k_min), std::abs(plan.k_max))));
  const double margin = options.margin_px + options.margin_fraction * (dhi - dlo);
  plan.dmin = static_cast<int>(std::floor(dlo - margin));
  plan.dmax = static_cast<int>(std::ceil(dhi + margin));
  const LonLat c = SampleTile(
      {scene.epsg, 0.5 * (scene.xmin + scene.xmax) - 1, 0.5 * (scene.ymin + scene.ymax) - 1,
       0.5 * (scene.xmin + scene.xmax) + 1, 0.5 * (scene.ymin + scene.ymax) + 1, 0, 0},
      2)[0];
  plan.intersection_deg =
      core::IntersectionAngleDeg(*v1.camera, *v2.camera, c.lon, c.lat, plan.h_ref);
  return plan;
}

core::Result<Rectification> RectifyTile(const PairPlan& plan, const View& v1, const View& v2,
                                        const GroundTile& tile) {
  if (core::Status s = tile.Validate(); !s.ok()) return s;
  if (tile.epsg != plan.scene.epsg)
    return core::Status::Failure(
        fmt::format("tile in EPSG:{} but the pair plan in EPSG:{}", tile.epsg, plan.scene.epsg));
  if (tile.h_min < plan.scene.h_min - 1e-6 || tile.h_max > plan.scene.h_max + 1e-6)
    return core::Status::Failure(fmt::format(
        "tile heights [{}, {}] m leave the pair plan's [{}, {}] m: plan the pair over the whole "
        "scene height range",
        tile.h_min, tile.h_max, plan.scene.h_min, plan.scene.h_max));
  const std::string where = fmt::format("tile x [{}, {}] y [{}, {}] m (EPSG:{})", tile.xmin,
                                        tile.xmax, tile.ymin, tile.ymax, tile.epsg);
  const std::vector<LonLat> pts = SampleTile(tile, 5);
  // Visibility: every sample at the tile's heights, through the full RPCs.
  int seen1 = 0, seen2 = 0, both = 0, total = 0;
  for (const LonLat& p : pts)
    for (double h : {tile.h_min, tile.h_max}) {
      const bool a = Inside(v1.extent, v1.camera->Project(p.lon, p.lat, h));
      const bool b = Inside(v2.extent, v2.camera->Project(p.lon, p.lat, h));
      seen1 += a;
      seen2 += b;
      both += a && b;
      ++total;
    }
  if (seen1 == 0 || seen2 == 0)
    return core::Status::Failure(fmt::format(
        "{} is not seen by view {} ({}x{} px): its footprint at [{}, {}] m lies outside the "
        "image",
        where, seen1 == 0 ? v1.name : v2.name, (seen1 == 0 ? v1 : v2).extent.width,
        (seen1 == 0 ? v1 : v2).extent.height, tile.h_min, tile.h_max));
  if (both == 0)
    return core::Status::Failure(
        fmt::format("views {} and {} do not overlap on {}: no ground point of it is seen by both",
                    v1.name, v2.name, where));
  const LonLat c =
      SampleTile({tile.epsg, 0.5 * (tile.xmin + tile.xmax) - 1, 0.5 * (tile.ymin + tile.ymax) - 1,
                  0.5 * (tile.xmin + tile.xmax) + 1, 0.5 * (tile.ymin + tile.ymax) + 1, 0, 0},
                 2)[0];
  const Eigen::Vector3d g(c.lon, c.lat, plan.h_ref);
  core::Result<LocalRect> lr = MakeLocalRect(*v1.camera, *v2.camera, g);
  if (!lr.ok()) return core::Status::Failure(where + ": " + lr.message());
  // Epipolar extent of the tile in image 1, before the integer origin shift.
  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
  for (const LonLat& p : pts)
    for (double h : {tile.h_min, plan.h_ref, tile.h_max}) {
      const Eigen::Vector2d e = lr->l1 * (v1.camera->Project(p.lon, p.lat, h) - lr->p1_0);
      if (!e.allFinite()) continue;
      x0 = std::min(x0, e.x());
      x1 = std::max(x1, e.x());
      y0 = std::min(y0, e.y());
      y1 = std::max(y1, e.y());
    }
  // The shared window: left columns [x0, x1), right columns [x0 - dmax, x1 - dmin), one pixel of
  // margin for the tile's own rounding.
  const double ux0 = std::floor(std::min(x0, x0 - plan.dmax)) - 1;
  const double ux1 = std::ceil(std::max(x1, x1 - plan.dmin)) + 1;
  const double uy0 = std::floor(y0) - 1, uy1 = std::ceil(y1) + 1;
  const Eigen::Vector2d origin(-ux0, -uy0);
  Rectification r;
  r.img1_to_epi = Compose(lr->l1, lr->p1_0, origin);
  r.img2_to_epi = Compose(lr->l2, lr->p2_0, origin);
  r.epi_to_img1 = Inverse(r.img1_to_epi);
  r.epi_to_img2 = Inverse(r.img2_to_epi);
  r.window = core::Window{0, 0, static_cast<int64_t>(ux1 - ux0), static_cast<int64_t>(uy1 - uy0)};
  r.dmin = plan.dmin;
  r.dmax = plan.dmax;
  r.ref_ground = g;
  return r;
}

float SampleBicubic(const core::Raster<float>& img, double c, double r) {
  if (!std::isfinite(c) || !std::isfinite(r)) return kNanF;
  const double qx = c - 0.5, qy = r - 0.5;
  const double fx = std::floor(qx), fy = std::floor(qy);
  const int64_t ix = static_cast<int64_t>(fx) - 1, iy = static_cast<int64_t>(fy) - 1;
  const core::Window& w = img.window();
  if (ix < w.x0 || iy < w.y0 || ix + 4 > w.x1() || iy + 4 > w.y1()) return kNanF;
  auto weights = [](double t, double* k) {
    const double t2 = t * t, t3 = t2 * t;
    k[0] = -0.5 * t3 + t2 - 0.5 * t;
    k[1] = 1.5 * t3 - 2.5 * t2 + 1;
    k[2] = -1.5 * t3 + 2 * t2 + 0.5 * t;
    k[3] = 0.5 * t3 - 0.5 * t2;
  };
  double kx[4], ky[4];
  weights(qx - fx, kx);
  weights(qy - fy, ky);
  double acc = 0;
  for (int j = 0; j < 4; ++j) {
    const float* row = img.row(iy - w.y0 + j) + (ix - w.x0);
    const double s = kx[0] * row[0] + kx[1] * row[1] + kx[2] * row[2] + kx[3] * row[3];
    acc += ky[j] * s;  // NaN taps propagate
  }
  return static_cast<float>(acc);
}

void ResampleEpipolar(const Affine23& m, const core::Raster<float>& img, core::Raster<float>& out) {
  const core::Window& w = out.window();
  if (img.empty()) {
    std::fill(out.values().begin(), out.values().end(), kNanF);
    return;
  }
  for (int64_t y = 0; y < w.height; ++y) {
    float* o = out.row(y);
    for (int64_t x = 0; x < w.width; ++x) {
      // Absolute epipolar coordinates: the value of a pixel never depends on the tiling.
      const double u = static_cast<double>(w.x0 + x) + 0.5, v = static_cast<double>(w.y0 + y) + 0.5;
      const double c = m(0, 0) * u + m(0, 1) * v + m(0, 2);
      const double r = m(1, 0) * u + m(1, 1) * v + m(1, 2);
      o[x] = SampleBicubic(img, c, r);
    }
  }
}

int64_t PixelsInside(const Affine23& m, const core::Window& epi, const core::Window& extent) {
  int64_t n = 0;
  const double c_lo = static_cast<double>(extent.x0) - 1,
               c_hi = static_cast<double>(extent.x1()) + 1;
  const double r_lo = static_cast<double>(extent.y0) - 1,
               r_hi = static_cast<double>(extent.y1()) + 1;
  for (int64_t y = 0; y < epi.height; ++y) {
    const double v = static_cast<double>(epi.y0 + y) + 0.5;
    // Pixel centres u = x0 + x + 0.5 with lo <= a u + b <= hi for both image coordinates.
    double u0 = -std::numeric_limits<double>::infinity(), u1 = -u0;
    bool outside = false;  // a coordinate constant along the row and outside the extent
    for (const auto [a, b, lo, hi] :
         {std::array<double, 4>{m(0, 0), m(0, 1) * v + m(0, 2), c_lo, c_hi},
          std::array<double, 4>{m(1, 0), m(1, 1) * v + m(1, 2), r_lo, r_hi}}) {
      if (a == 0) {
        outside = outside || b < lo || b > hi;
        continue;
      }
      const double e0 = (lo - b) / a, e1 = (hi - b) / a;
      u0 = std::max(u0, std::min(e0, e1));
      u1 = std::min(u1, std::max(e0, e1));
    }
    if (outside || !(u0 <= u1)) continue;
    // x with x0 + x + 0.5 in [u0, u1], clipped to the window.
    const int64_t first =
        std::max<int64_t>(0, static_cast<int64_t>(std::ceil(std::max(u0 - 0.5 - epi.x0, -1.0))));
    const int64_t last =
        std::min<int64_t>(epi.width - 1, static_cast<int64_t>(std::floor(std::min(
                                             u1 - 0.5 - epi.x0, static_cast<double>(epi.width)))));
    n += std::max<int64_t>(0, last - first + 1);
  }
  return n;
}

tiling::SourceRequest EpipolarFootprint(const Affine23& m, const core::Window& out,
                                        const core::Window& extent, int source) {
  tiling::SourceRequest req;
  req.source = source;
  req.halo = kBicubicHalo;
  req.bounds = extent;
  if (out.empty()) return req;
  std::vector<double> col, row;
  for (double u : {out.x0 + 0.5, out.x1() - 0.5})
    for (double v : {out.y0 + 0.5, out.y1() - 0.5}) {
      const Eigen::Vector2d p = m * Eigen::Vector3d(u, v, 1);
      col.push_back(p.x());
      row.push_back(p.y());
    }
  const core::Window core = tiling::BoundingWindow(col, row);
  // A core that misses the image (halo included) means the view does not see this window.
  if (core.Expanded(kBicubicHalo).Intersect(extent).empty()) return req;
  req.core = core;
  return req;
}

core::Result<EpipolarPair> ResampleTile(const Rectification& rect, const core::Raster<float>& img1,
                                        const core::Raster<float>& img2) {
  EpipolarPair p{core::Raster<float>(rect.window), core::Raster<float>(rect.window)};
  ResampleEpipolar(rect.epi_to_img1, img1, p.left);
  ResampleEpipolar(rect.epi_to_img2, img2, p.right);
  return p;
}

GroundPoint Triangulate(const Rectification& rect, const core::RpcCamera& cam1,
                        const core::RpcCamera& cam2, double u, double v, double d) {
  GroundPoint gp;
  const Eigen::Vector2d p1 = rect.ToImage1(u, v), p2 = rect.ToImage2(u - d, v);
  if (!p1.allFinite() || !p2.allFinite()) return gp;
  Eigen::Vector3d x = rect.ref_ground;
  Eigen::Matrix<double, 4, 1> res;
  for (int it = 0; it < 12; ++it) {
    Eigen::Matrix<double, 4, 3> j;
    j.topRows<2>() = cam1.Jacobian(x.x(), x.y(), x.z());
    j.bottomRows<2>() = cam2.Jacobian(x.x(), x.y(), x.z());
    res.head<2>() = p1 - cam1.Project(x.x(), x.y(), x.z());
    res.tail<2>() = p2 - cam2.Project(x.x(), x.y(), x.z());
    if (!j.allFinite() || !res.allFinite()) return gp;
    // Column scaling (degrees vs metres) keeps the normal equations well conditioned.
    const Eigen::Vector3d sc = j.colwise().norm().transpose().cwiseMax(1e-300).cwiseInverse();
    const Eigen::Vector3d dx =
        sc.asDiagonal() * (j * sc.asDiagonal()).colPivHouseholderQr().solve(res);
    x += dx;
    if (std::abs(dx.z()) < 1e-6 && std::abs(dx.x()) < 1e-11 && std::abs(dx.y()) < 1e-11) break;
  }
  res.head<2>() = p1 - cam1.Project(x.x(), x.y(), x.z());
  res.tail<2>() = p2 - cam2.Project(x.x(), x.y(), x.z());
  if (!res.allFinite()) return gp;
  gp.ok = true;
  gp.lon = x.x();
  gp.lat = x.y();
  gp.h = x.z();
  gp.residual_px = std::sqrt(res.squaredNorm() / 2);
  return gp;
}

namespace {
ParallaxStats Stats(std::vector<double> dy) {
  ParallaxStats s;
  s.count = static_cast<int>(dy.size());
  if (dy.empty()) return s;
  double sum = 0, sq = 0, mx = 0;
  std::vector<double> a;
  for (double v : dy) {
    sum += v;
    sq += v * v;
    mx = std::max(mx, std::abs(v));
    a.push_back(std::abs(v));
  }
  std::nth_element(a.begin(), a.begin() + a.size() / 2, a.end());
  s.median_abs = a[a.size() / 2];
  s.mean = sum / dy.size();
  s.rms = std::sqrt(sq / dy.size());
  s.max_abs = mx;
  return s;
}
}  // namespace

ParallaxStats VerticalParallax(const Rectification& rect,
                               std::span<const std::pair<Eigen::Vector2d, Eigen::Vector2d>> m) {
  std::vector<double> dy;
  for (const auto& [a, b] : m) {
    const double d = rect.ToEpi2(b).y() - rect.ToEpi1(a).y();
    if (std::isfinite(d)) dy.push_back(d);
  }
  return Stats(std::move(dy));
}

ParallaxStats MeasureParallaxOnPair(const EpipolarPair& pair, int dmin, int dmax, double max_dy) {
  core::Raster<float> l = pair.left, r = pair.right;
  sgm::StretchPair(&l, &r);
  auto to8 = [](const core::Raster<float>& src) {
    cv::Mat m(static_cast<int>(src.height()), static_cast<int>(src.width()), CV_8U);
    for (int64_t y = 0; y < src.height(); ++y)
      for (int64_t x = 0; x < src.width(); ++x) {
        const float v = src(x, y);
        m.at<uint8_t>(static_cast<int>(y), static_cast<int>(x)) =
            std::isfinite(v) ? cv::saturate_cast<uint8_t>(v) : 0;
      }
    return m;
  };
  const cv::Mat a = to8(l), b = to8(r);
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create();
  std::vector<cv::KeyPoint> ka, kb;
  cv::Mat da, db;
  sift->detectAndCompute(a, cv::noArray(), ka, da);
  sift->detectAndCompute(b, cv::noArray(), kb, db);
  if (ka.empty() || kb.empty()) return {};
  cv::BFMatcher bf(cv::NORM_L2);
  std::vector<std::vector<cv::DMatch>> knn;
  bf.knnMatch(da, db, knn, 2);
  std::vector<double> dy;
  for (const auto& k : knn) {
    if (k.size() < 2 || k[0].distance > 0.8f * k[1].distance) continue;
    const cv::Point2f p = ka[k[0].queryIdx].pt, q = kb[k[0].trainIdx].pt;
    const double d = p.x - q.x;
    if (d < dmin - 2 || d > dmax + 2 || std::abs(q.y - p.y) > max_dy) continue;
    dy.push_back(q.y - p.y);
  }
  return Stats(std::move(dy));
}

}  // namespace sat2dsm::stages::epipolar

// Registration of the adjusted block to a reference DSM (see registration.h).
#include "stages/orientation/registration.h"

#include <fmt/format.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "core/gdal_io.h"
#include "core/log.h"
#include "stages/evaluation/alignment.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/robust_shift.h"
#include "stages/orientation/epipolar.h"

namespace sat2dsm::orientation {
namespace {

// The reference surface in memory: bilinear height and gradient (per CRS unit) between cell
// centres; NaN where any of the four cells is missing.
struct Surface {
  core::Raster<float> z;
  core::GeoTransform t;         // of the window held in z
  Eigen::Matrix2d pix_per_geo;  // d(col,row)/d(x,y)

  bool Sample(double x, double y, double& h, Eigen::Vector2d& grad) const {
    double col, row;
    t.GeoToPixel(x, y, col, row);
    const double u = col - 0.5, v = row - 0.5;
    const double fu = std::floor(u), fv = std::floor(v);
    const int64_t i = static_cast<int64_t>(fu), j = static_cast<int64_t>(fv);
    if (i < 0 || j < 0 || i + 1 >= z.width() || j + 1 >= z.height()) return false;
    const double z00 = z(i, j), z10 = z(i + 1, j), z01 = z(i, j + 1), z11 = z(i + 1, j + 1);
    if (!std::isfinite(z00) || !std::isfinite(z10) || !std::isfinite(z01) || !std::isfinite(z11))
      return false;
    const double a = u - fu, b = v - fv;
    h = (1 - b) * ((1 - a) * z00 + a * z10) + b * ((1 - a) * z01 + a * z11);
    const Eigen::Vector2d g_pix((1 - b) * (z10 - z00) + b * (z11 - z01),
                                (1 - a) * (z01 - z00) + a * (z11 - z10));
    grad = pix_per_geo.transpose() * g_pix;
    return true;
  }
};

// Throws when the fitted shift's standard error east or north exceeds options.max_std_error_m;
// `what` starts the message ("orient: ...: the 305 tie points over it").
void CheckDetermined(const Registration& r, const RegistrationOptions& options,
                     const std::string& what, const std::string& remedy) {
  if (r.std_error_enu_m.x() <= options.max_std_error_m &&
      r.std_error_enu_m.y() <= options.max_std_error_m)
    return;
  throw core::Error(fmt::format(
      "{} do not determine the horizontal shift: standard error {:.3f} m east, {:.3f} m north "
      "(above {:g} m; residual sigma {:.2f} m, rms slopes {:.1f}-{:.1f}%); nothing was applied. {}",
      what, r.std_error_enu_m.x(), r.std_error_enu_m.y(), options.max_std_error_m, r.sigma_m,
      100 * r.relief_min, 100 * r.relief_max, remedy));
}

// A reference CRS and the transformations between it and WGS84 (lon, lat in degrees).
struct Crs {
  OGRSpatialReference srs;
  std::unique_ptr<OGRCoordinateTransformation> to_ref, to_wgs;
};

// `option` and `path` name the file in the messages.
std::unique_ptr<Crs> MakeCrs(const std::string& wkt, const std::string& option,
                             const std::string& path) {
  auto c = std::make_unique<Crs>();
  OGRSpatialReference wgs84;
  if (c->srs.importFromWkt(wkt.c_str()) != OGRERR_NONE)
    throw core::Error("orient: " + option + " " + path + ": cannot parse its CRS");
  wgs84.SetWellKnownGeogCS("WGS84");
  c->srs.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  wgs84.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  c->to_ref.reset(OGRCreateCoordinateTransformation(&wgs84, &c->srs));
  c->to_wgs.reset(OGRCreateCoordinateTransformation(&c->srs, &wgs84));
  if (!c->to_ref || !c->to_wgs)
    throw core::Error("orient: " + option + " " + path + ": no transformation from WGS84");
  return c;
}

// The fitted shift (r.dx, r.dy in the reference CRS, r.dz metres) at r.centre as east/north/up
// metres and as one image shift per view: the single place where a ground shift becomes an RPC
// correction. The true ground is the fitted ground moved by the shift: new(g + shift) =
// corrected(g), so each view's pixels move by -(corrected(centre + shift) - corrected(centre)).
void ApplyGroundShift(const Crs& crs, const std::vector<core::RpcCamera>& cams, Registration& r) {
  double cx = r.centre.x(), cy = r.centre.y();
  if (!crs.to_ref->Transform(1, &cx, &cy))
    throw core::Error("orient: --reference-dsm " + r.reference +
                      ": cannot transform the scene centre into its CRS");
  double mx = cx + r.dx, my = cy + r.dy;
  if (!crs.to_wgs->Transform(1, &mx, &my))
    throw core::Error("orient: --reference-dsm " + r.reference +
                      ": cannot transform back to WGS84");
  const Eigen::Vector3d& centre = r.centre;
  const Eigen::Vector3d moved(mx, my, centre.z() + r.dz);
  const Eigen::Vector2d mpd = core::MetresPerDegree(centre.y(), centre.z());
  r.enu_m = {(moved.x() - centre.x()) * mpd.x(), (moved.y() - centre.y()) * mpd.y(), r.dz};
  r.image_shift_px.clear();
  for (const core::RpcCamera& c : cams) {
    r.image_shift_px.push_back(-(c.Project(moved.x(), moved.y(), moved.z()) -
                                 c.Project(centre.x(), centre.y(), centre.z())));
  }
  core::LogInfo("orientation",
                "registration ({}) to {}: shift east {:.3f} m, north {:.3f} m, up {:.3f} m from "
                "{} of {} {}, |dh| rms {:.3f} -> {:.3f} m, {} iterations",
                r.method, r.reference, r.enu_m.x(), r.enu_m.y(), r.enu_m.z(), r.inliers, r.points,
                r.method == "dsm" ? "cells" : "tie points", r.before_m.rms_px, r.after_m.rms_px,
                r.iterations);
}

// The tie points on the reference DSM: their positions in its CRS and the window of it they fall
// in (padded for the shift), read into memory.
struct TiePointsOnSurface {
  const std::vector<Eigen::Vector3d>& points;  // lon, lat (degrees), h (metres)
  std::vector<double> xs, ys;                  // the points in the reference CRS
  Surface s;
  double unit_m = 1;  // metres per CRS unit (horizontal), for slopes and the convergence test
};

// The normal equations of one Gauss-Newton iteration on (dx, dy, dz) at `shift`: residual
// z_ref(x + dx, y + dy) - (h + dz) over the points within `threshold` and below `max_slope`.
struct ShiftNormals {
  Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  Eigen::Matrix2d gg = Eigen::Matrix2d::Zero();  // sum of the gradients' outer products
  std::vector<double> res;                       // |residual| of the points used, metres
  double sum_e2 = 0;
  int inside = 0;  // points over the reference's valid cells
};

ShiftNormals AccumulateNormals(const TiePointsOnSurface& tp, const Eigen::Vector3d& shift,
                               double threshold, double max_slope) {
  ShiftNormals q;
  for (size_t k = 0; k < tp.points.size(); ++k) {
    double h;
    Eigen::Vector2d g;
    if (!tp.s.Sample(tp.xs[k] + shift.x(), tp.ys[k] + shift.y(), h, g)) continue;
    ++q.inside;
    const double e = h - (tp.points[k].z() + shift.z());
    if (std::abs(e) > threshold) continue;
    // Walls and roof edges: the height there jumps within a cell, the linearisation fails.
    if (g.norm() / tp.unit_m > max_slope) continue;
    const Eigen::Vector3d a(g.x(), g.y(), -1.0);
    q.n += a * a.transpose();
    q.rhs -= a * e;
    q.gg += g * g.transpose();
    q.res.push_back(std::abs(e));
    q.sum_e2 += e * e;
  }
  return q;
}

// Opens the reference DSM; it must carry a CRS and a geotransform.
core::Dataset OpenReference(const std::string& path) {
  core::Result<core::Dataset> opened = core::Dataset::Open(path);
  if (!opened.ok()) throw core::Error("orient: --reference-dsm " + path + ": " + opened.message());
  if (opened->projection_wkt().empty() || !opened->has_geotransform())
    throw core::Error("orient: --reference-dsm " + path +
                      " has no CRS or geotransform; give a georeferenced DSM (GeoTIFF with CRS)");
  return std::move(opened).value();
}

// The reference's window under the points (xs, ys in its CRS), `pad_cells` wider on each side;
// its nodata cells NaN.
Surface ReadSurfaceUnder(const core::Dataset& ds, const std::vector<double>& xs,
                         const std::vector<double>& ys, const std::string& path) {
  const core::GeoTransform full = ds.geotransform();
  double c0 = 1e300, c1 = -1e300, r0 = 1e300, r1 = -1e300;
  for (size_t k = 0; k < xs.size(); ++k) {
    double col, row;
    full.GeoToPixel(xs[k], ys[k], col, row);
    c0 = std::min(c0, col), c1 = std::max(c1, col), r0 = std::min(r0, row), r1 = std::max(r1, row);
  }
  const int64_t pad = 64;  // DSM cells: room for the shift
  const int64_t x0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(c0)) - pad);
  const int64_t y0 = std::max<int64_t>(0, static_cast<int64_t>(std::floor(r0)) - pad);
  const int64_t x1 = std::min<int64_t>(ds.width(), static_cast<int64_t>(std::ceil(c1)) + pad);
  const int64_t y1 = std::min<int64_t>(ds.height(), static_cast<int64_t>(std::ceil(r1)) + pad);
  if (x1 <= x0 || y1 <= y0)
    throw core::Error("orient: --reference-dsm " + path +
                      " does not cover the tie points (the images' overlap); give a DSM over "
                      "the scene");
  Surface s;
  const std::optional<double> nodata = ds.nodata();
  s.z = ds.ReadFloat({x0, y0, x1 - x0, y1 - y0}, 1, core::kNaN);
  for (int64_t j = 0; j < s.z.height(); ++j)
    for (int64_t i = 0; i < s.z.width(); ++i)
      if (nodata && s.z(i, j) == static_cast<float>(*nodata)) s.z(i, j) = core::kNaN;
  s.t = full;
  s.t.c[0] = full.c[0] + x0 * full.c[1] + y0 * full.c[2];
  s.t.c[3] = full.c[3] + x0 * full.c[4] + y0 * full.c[5];
  Eigen::Matrix2d geo_per_pix;
  geo_per_pix << full.c[1], full.c[2], full.c[4], full.c[5];
  s.pix_per_geo = geo_per_pix.inverse();
  return s;
}

// The points moved into the reference's CRS over the window of it they need; r.centre = their
// mean (WGS84).
TiePointsOnSurface PlaceOnReference(const std::vector<Eigen::Vector3d>& points,
                                    const core::Dataset& ds, const Crs& crs,
                                    const std::string& path, Registration& r) {
  TiePointsOnSurface tp{
      points, std::vector<double>(points.size()), std::vector<double>(points.size()), {}, 1};
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (size_t k = 0; k < points.size(); ++k) {
    tp.xs[k] = points[k].x(), tp.ys[k] = points[k].y();
    centre += points[k];
  }
  centre /= static_cast<double>(points.size());
  r.centre = centre;
  if (!crs.to_ref->Transform(static_cast<int>(tp.xs.size()), tp.xs.data(), tp.ys.data()))
    throw core::Error("orient: --reference-dsm " + path +
                      ": cannot transform the tie points into its CRS");
  tp.s = ReadSurfaceUnder(ds, tp.xs, tp.ys, path);
  tp.unit_m = crs.srs.IsGeographic() ? core::MetresPerDegree(centre.y(), centre.z()).y()
                                     : crs.srs.GetLinearUnits();
  return tp;
}

// Throws when too few points are fitted, or when they lie on a surface too flat (in its weakest
// direction, as a mean gradient in metres of height per CRS unit) to fix a horizontal shift.
void CheckTiePointRelief(const ShiftNormals& q, const Registration& r, const TiePointsOnSurface& tp,
                         double threshold, const RegistrationOptions& options,
                         const std::string& path) {
  if (r.inliers < options.min_points)
    throw core::Error(fmt::format(
        "orient: --reference-dsm {}: only {} of {} tie points lie over it within the blunder "
        "threshold ({:g} m) and below the slope limit ({:g}); check that it covers the scene "
        "and uses ellipsoidal heights",
        path, r.inliers, tp.points.size(), threshold, options.max_slope));
  const Eigen::Vector2d eig = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(q.gg).eigenvalues();
  const double weakest = std::sqrt(std::max(0.0, eig(0)) / r.inliers) / tp.unit_m;
  if (weakest < 0.01)
    throw core::Error(fmt::format(
        "orient: --reference-dsm {} is too flat under the {} tie points over it (rms slope "
        "{:.2f}% in the weakest direction, below 1%) to fix a horizontal shift",
        path, r.inliers, 100 * weakest));
}

// What the points determine: standard errors (sigma^2 N^-1) and the relief with the dz column
// eliminated, for the "not determined" refusal and orientation.json. Inlined into its loop: with
// -march=native the FMA contraction depends on the context, and out of line relief_min moved by
// an ulp from what the unsplit loop gave.
[[gnu::always_inline]] inline void FillTiePointPrecision(const ShiftNormals& q, double unit_m,
                                                         Registration& r) {
  const Eigen::Matrix3d& n = q.n;
  const double sigma2 = q.sum_e2 / std::max(1, r.inliers - 3);
  const Eigen::Matrix3d cov = sigma2 * n.ldlt().solve(Eigen::Matrix3d::Identity());
  r.sigma_m = std::sqrt(sigma2);
  r.std_error_enu_m = {std::sqrt(std::max(0.0, cov(0, 0))) * unit_m,
                       std::sqrt(std::max(0.0, cov(1, 1))) * unit_m,
                       std::sqrt(std::max(0.0, cov(2, 2)))};
  const Eigen::Matrix2d nh =
      n.topLeftCorner<2, 2>() - n.topRightCorner<2, 1>() * n.bottomLeftCorner<1, 2>() / n(2, 2);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> relief(nh);
  r.relief_min = std::sqrt(std::max(0.0, relief.eigenvalues()(0)) / r.inliers) / unit_m;
  r.relief_max = std::sqrt(std::max(0.0, relief.eigenvalues()(1)) / r.inliers) / unit_m;
  r.weakest_direction_en = relief.eigenvectors().col(0);
}

// A tie-point shift has settled when its step is below this fraction of its standard error.
constexpr double kSettledFraction = 0.1;

// One Gauss-Newton pass from `shift` with `threshold`, until the step is below tolerance_m or
// kSettledFraction of the shift's standard error (r.converged), or max_iterations; fills r's
// counts, residuals, precision and history.
void GaussNewtonPass(const TiePointsOnSurface& tp, int pass, double threshold,
                     const RegistrationOptions& options, const std::string& path,
                     Eigen::Vector3d& shift, Registration& r) {
  r.converged = false;
  for (int it = 0; it < options.max_iterations; ++it) {
    const ShiftNormals q = AccumulateNormals(tp, shift, threshold, options.max_slope);
    if (it == 0 && pass == 0) {
      r.points_inside = q.inside;
      r.before_m = SummariseResiduals(q.res);
    }
    r.inliers = static_cast<int>(q.res.size());
    r.after_m = SummariseResiduals(q.res);
    CheckTiePointRelief(q, r, tp, threshold, options, path);
    FillTiePointPrecision(q, tp.unit_m, r);
    const Eigen::Vector3d step = q.n.ldlt().solve(q.rhs);
    shift += step;
    ++r.iterations;
    r.history.push_back({shift, 0.5 * q.sum_e2 / std::max(1, r.inliers), r.inliers,
                         1.0 - static_cast<double>(r.inliers) / std::max(1, q.inside)});
    Eigen::Vector3d step_m = step;
    step_m.x() *= tp.unit_m, step_m.y() *= tp.unit_m;
    core::LogDebug("orientation",
                   "registration pass {} iteration {}: shift ({:.4f}, {:.4f}, {:.4f}), step "
                   "{:.2e} m, {} inliers, standard error ({:.4f}, {:.4f}, {:.4f}) m",
                   pass, it + 1, shift.x(), shift.y(), shift.z(), step_m.norm(), r.inliers,
                   r.std_error_enu_m.x(), r.std_error_enu_m.y(), r.std_error_enu_m.z());
    // Settled: a step below tolerance_m, or below a tenth of the shift's standard error (the
    // truncated loss's inlier set changes a little with each step, so the iteration can wander
    // at the level of the estimate's precision and never fall below a fixed millimetre).
    if (step_m.norm() <
        std::max(options.tolerance_m, kSettledFraction * r.std_error_enu_m.norm())) {
      r.converged = true;
      return;
    }
  }
}

// The shift of the points onto the surface, refused (thrown) when undetermined or unsettled.
// Two passes: the blunder threshold, then (a robust refinement) 3 NMAD of the first pass's
// residuals, never above the blunder threshold nor below 0.25 m; r.threshold_m is the last.
Eigen::Vector3d FitTiePointShift(const TiePointsOnSurface& tp, const RegistrationOptions& options,
                                 const std::string& path, Registration& r) {
  Eigen::Vector3d shift = Eigen::Vector3d::Zero();
  double threshold = options.blunder_m;
  for (int pass = 0; pass < 2; ++pass) {
    if (pass == 1)
      threshold = std::clamp(3 * 1.4826 * r.after_m.median_px, 0.25, options.blunder_m);
    GaussNewtonPass(tp, pass, threshold, options, path, shift, r);
  }
  r.stop = r.converged ? "step below tolerance" : "max iterations";
  // The points may leave the shift undetermined (few of them, large residuals on steep relief):
  // that is the cause to name, whether or not the iteration settled.
  CheckDetermined(
      r, options,
      fmt::format("orient: --reference-dsm {}: the {} tie points over it", path, r.inliers),
      options.tie_point_remedy);
  // As for a DSM: a shift that has not settled is no measurement, and is not applied.
  if (!r.converged) {
    Eigen::Vector3d m = shift;
    m.x() *= tp.unit_m, m.y() *= tp.unit_m;
    throw core::Error(fmt::format(
        "orient: --reference-dsm {}: the least-squares shift of the {} tie points over it did "
        "not converge in {} iterations (last ({:.3f}, {:.3f}, {:.3f}) m); nothing was applied. "
        "{}",
        path, r.inliers, options.max_iterations, m.x(), m.y(), m.z(), options.tie_point_remedy));
  }
  r.threshold_m = threshold;
  return shift;
}

// The DSM and the reference, both with a CRS and comparable (the same checks in the same order
// as before: the two loads, then their CRSs).
std::pair<evaluation::DemGrid, evaluation::DemGrid> LoadDsmAndReference(const std::string& dsm_path,
                                                                        const std::string& path) {
  core::Result<evaluation::DemGrid> ref = evaluation::LoadDem(path);
  // LoadDem's messages start with the file name.
  if (!ref.ok()) throw core::Error("orient: --reference-dsm " + ref.message());
  core::Result<evaluation::DemGrid> dsm = evaluation::LoadDem(dsm_path);
  if (!dsm.ok()) throw core::Error("orient: --dsm " + dsm.message());
  if (ref->wkt.empty())
    throw core::Error("orient: --reference-dsm " + path +
                      " has no CRS; give a georeferenced DSM (GeoTIFF with CRS)");
  if (dsm->wkt.empty())
    throw core::Error("orient: --dsm " + dsm_path +
                      " has no CRS; give a georeferenced DSM (GeoTIFF with CRS)");
  if (core::Status s = evaluation::CheckComparable(*dsm, *ref); !s.ok())
    throw core::Error("orient: --dsm " + s.message());
  return {std::move(dsm).value(), std::move(ref).value()};
}

// The evaluation's least-squares 3D shift on the reference grid (the metric the result is judged
// by: aligned(p) = dsm(p - shift) + dz, the DSM moved by the shift fits the reference), as the
// registration's variant: options.loss with the blunder threshold as its constant, on a fixed
// cell set with a line search (the metric's hard-cut iteration cycles or runs off on a small
// reference), the start search scored by the same loss.
evaluation::AlignOptions DsmAlignOptions(const RegistrationOptions& options) {
  evaluation::AlignOptions ao;
  ao.method = evaluation::AlignMethod::kLeastSquares;
  ao.line_search = true;
  ao.loss = options.loss == RegistrationOptions::Loss::kTukey ? evaluation::ShiftLoss::kTukey
                                                              : evaluation::ShiftLoss::kTruncated;
  ao.blunder_m = options.blunder_m;
  ao.max_iterations = options.max_iterations;
  ao.tolerance_px = options.tolerance_px;
  ao.tolerance_m = options.tolerance_m;
  ao.min_relief = options.min_relief;
  return ao;
}

// The alignment's fit in r: estimator, stop, precision (metres east/north/up) and history (in
// the reference CRS).
void FillDsmFit(const evaluation::Alignment& a, const evaluation::DemGrid& ref,
                const evaluation::AlignOptions& ao, const RegistrationOptions& options,
                Registration& r) {
  const evaluation::RobustShiftResult& fit = a.robust;
  const evaluation::PixelMetres pm = evaluation::GroundPixelSize(ref, ref.height() / 2.0);
  // Truth pixels run east along columns and south along rows on a north-up grid.
  const double row_sign = ref.transform.c[5] < 0 ? -1.0 : 1.0;
  r.estimator = evaluation::ShiftLossName(ao.loss);
  r.stop = fit.stop;
  r.polished_by_metric = fit.polished;
  r.iterations = a.iterations;
  r.converged = a.converged;
  r.threshold_m = options.blunder_m;
  r.outlier_fraction = fit.outlier_fraction;
  r.sigma_m = fit.sigma_m;
  r.std_error_enu_m = {fit.std_error.x() * pm.x, fit.std_error.y() * pm.y, fit.std_error.z()};
  r.relief_min = fit.relief_min, r.relief_max = fit.relief_max;
  r.weakest_direction_en = {fit.weakest_direction.x(), row_sign * fit.weakest_direction.y()};
  for (const evaluation::RobustShiftIteration& h : fit.history) {
    const evaluation::GeoShift g = evaluation::PixelsToGeo(ref.transform, h.s.x(), h.s.y());
    r.history.push_back({Eigen::Vector3d(g.x, g.y, h.s.z()), h.cost, h.used, h.outliers});
  }
}

// Throws (nothing applied) when the DSM's shift is not determined or has not settled.
void RefuseUnsettledDsmShift(const evaluation::Alignment& a, const Registration& r,
                             const RegistrationOptions& options, const std::string& dsm_path,
                             const std::string& path) {
  const evaluation::RobustShiftResult& fit = a.robust;
  if (fit.stop == "horizontal shift not determined")
    throw core::Error(fmt::format(
        "orient: registering --dsm {} to --reference-dsm {}: the horizontal shift is not "
        "determined: the {} cells fitted have an rms slope of {:.2f}% along {} (the weakest "
        "direction), below {:g}%; nothing was applied. Give a reference with relief (buildings, "
        "terrain) in both directions",
        dsm_path, path, fit.used, 100 * fit.relief_min,
        evaluation::DescribeDirection(r.weakest_direction_en, "east-west (x)", "north-south (y)"),
        100 * options.min_relief));
  // A shift that has not settled is no measurement: applying it would move every RPC by an
  // arbitrary amount.
  if (!a.converged)
    throw core::Error(fmt::format(
        "orient: registering --dsm {} to --reference-dsm {}: the {} shift did not converge in {} "
        "iterations (last ({:.3f}, {:.3f}, {:.3f}) m over {} cells); nothing was applied. Give a "
        "larger reference or a cleaner DSM",
        dsm_path, path, r.estimator, a.iterations, a.shift.x, a.shift.y, a.dz, a.inliers));
  CheckDetermined(r, options,
                  fmt::format("orient: registering --dsm {} to --reference-dsm {}: the {} cells",
                              dsm_path, path, fit.used),
                  "Give a larger reference or a cleaner DSM");
}

// |dh| within the threshold before (zero shift) and after the shift, and r.centre: the centre of
// the cells fitted (WGS84, reference heights).
void FillDsmResiduals(const evaluation::DemGrid& dsm, const evaluation::DemGrid& ref,
                      const evaluation::Alignment& a, const Crs& crs,
                      const RegistrationOptions& options, Registration& r) {
  core::Result<evaluation::DemGrid> at0 = evaluation::ResampleOnto(dsm, ref);
  core::Result<evaluation::DemGrid> at1 = evaluation::ResampleOnto(dsm, ref, a.shift);
  if (!at0.ok() || !at1.ok())
    throw core::Error("orient: --dsm " + r.dsm + ": " + (at0.ok() ? at1.message() : at0.message()));
  const core::Raster<float>& t = ref.z;
  std::vector<double> before, after;
  double sx = 0, sy = 0, sh = 0;
  for (int64_t y = 0; y < t.height(); ++y) {
    for (int64_t x = 0; x < t.width(); ++x) {
      const double tv = t(x, y), d0 = at0->z(x, y), d1 = at1->z(x, y);
      if (!std::isfinite(tv)) continue;
      if (std::isfinite(d0)) {
        ++r.points;
        if (std::abs(d0 - tv) <= options.blunder_m) before.push_back(std::abs(d0 - tv));
      }
      if (!std::isfinite(d1) || std::abs(d1 + r.dz - tv) > options.blunder_m) continue;
      after.push_back(std::abs(d1 + r.dz - tv));
      double gx, gy;
      ref.transform.PixelToGeo(x + 0.5, y + 0.5, gx, gy);
      sx += gx, sy += gy, sh += tv;
    }
  }
  r.points_inside = r.points;
  r.inliers = static_cast<int>(a.inliers);
  r.before_m = SummariseResiduals(before);
  r.after_m = SummariseResiduals(after);
  if (after.empty())
    throw core::Error("orient: registering --dsm " + r.dsm + " to --reference-dsm " + r.reference +
                      ": no cell within the blunder threshold after the shift");
  const double n = static_cast<double>(after.size());
  double lon = sx / n, lat = sy / n;
  if (!crs.to_wgs->Transform(1, &lon, &lat))
    throw core::Error("orient: --reference-dsm " + r.reference +
                      ": cannot transform back to WGS84");
  r.centre = {lon, lat, sh / n};
}

}  // namespace

core::Status RegistrationOptions::Validate() const {
  if (!(blunder_m > 0))
    return core::Status::Failure("registration blunder threshold must be > 0 metres, got " +
                                 std::to_string(blunder_m));
  if (max_iterations < 1) return core::Status::Failure("registration max_iterations must be >= 1");
  if (!(tolerance_m > 0)) return core::Status::Failure("registration tolerance must be > 0 metres");
  if (!(tolerance_px > 0))
    return core::Status::Failure("registration tolerance_px must be > 0 reference cells");
  if (!(min_relief >= 0))
    return core::Status::Failure("registration min_relief must be >= 0 (metres per metre)");
  if (!(max_slope > 0))
    return core::Status::Failure("registration max_slope must be > 0 (metres per metre)");
  if (min_points < 3) return core::Status::Failure("registration min_points must be >= 3");
  if (!(max_std_error_m > 0))
    return core::Status::Failure("registration max_std_error_m must be > 0 metres");
  return core::Status::Ok();
}

std::vector<Eigen::Vector3d> TiePointsOnGround(const std::vector<core::RpcCamera>& cams,
                                               const std::vector<PairTiePoints>& pairs,
                                               const BundleResult& bundle) {
  std::vector<Eigen::Vector3d> out;
  for (size_t k = 0; k < pairs.size() && k < bundle.pairs.size(); ++k) {
    const PairTiePoints& p = pairs[k];
    if (bundle.views[p.image1].excluded || bundle.views[p.image2].excluded) continue;
    const std::vector<bool>& inlier = bundle.pairs[k].inlier;
    for (size_t m = 0; m < p.matches.size(); ++m) {
      if (m >= inlier.size() || !inlier[m]) continue;
      const TieMatch& t = p.matches[m];
      const EpipolarFit f = FitEpipolar(cams[p.image1], cams[p.image2], t.p1, t.p2, t.height, 1e-6);
      // The corrected block is consistent: a residual of a pixel means a bad intersection.
      if (!f.converged || !std::isfinite(f.height) || !(f.residual.norm() < 1.0)) continue;
      out.emplace_back(f.lon, f.lat, f.height);
    }
  }
  return out;
}

namespace {

// What both registrations start with: the options checked, GDAL ready, the reference named.
Registration StartRegistration(const std::string& path, const RegistrationOptions& options) {
  if (core::Status s = options.Validate(); !s.ok()) throw core::Error("orient: " + s.message());
  core::InitGdal();
  Registration r;
  r.reference = path;
  return r;
}

}  // namespace

Registration RegisterToReference(const std::vector<Eigen::Vector3d>& points,
                                 const std::string& path, const std::vector<core::RpcCamera>& cams,
                                 const RegistrationOptions& options) {
  Registration r = StartRegistration(path, options);
  r.estimator = "hard-cut-lsq";
  r.points = static_cast<int>(points.size());
  if (points.empty())
    throw core::Error("orient: --reference-dsm " + path +
                      ": no tie points to register (the adjustment left none)");
  const core::Dataset ds = OpenReference(path);
  const std::unique_ptr<Crs> crs = MakeCrs(ds.projection_wkt(), "--reference-dsm", path);
  const TiePointsOnSurface tp = PlaceOnReference(points, ds, *crs, path, r);
  const Eigen::Vector3d shift = FitTiePointShift(tp, options, path, r);
  r.dx = shift.x(), r.dy = shift.y(), r.dz = shift.z();
  // Residuals at the final shift.
  const ShiftNormals last = AccumulateNormals(tp, shift, r.threshold_m, options.max_slope);
  r.inliers = static_cast<int>(last.res.size());
  r.after_m = SummariseResiduals(last.res);
  ApplyGroundShift(*crs, cams, r);
  return r;
}

Registration RegisterDsmToReference(const std::string& dsm_path, const std::string& path,
                                    const std::vector<core::RpcCamera>& cams,
                                    const RegistrationOptions& options) {
  Registration r = StartRegistration(path, options);
  r.method = "dsm";
  r.dsm = dsm_path;
  const auto [dsm, ref] = LoadDsmAndReference(dsm_path, path);
  const std::unique_ptr<Crs> crs = MakeCrs(ref.wkt, "--reference-dsm", path);
  const evaluation::AlignOptions ao = DsmAlignOptions(options);
  core::Result<evaluation::Alignment> a = evaluation::Align(dsm, ref, ao);
  if (!a.ok()) throw core::Error("orient: registering --dsm to --reference-dsm: " + a.message());
  FillDsmFit(*a, ref, ao, options, r);
  RefuseUnsettledDsmShift(*a, r, options, dsm_path, path);
  r.dx = a->shift.x, r.dy = a->shift.y, r.dz = a->dz;
  FillDsmResiduals(dsm, ref, *a, *crs, options, r);
  ApplyGroundShift(*crs, cams, r);
  return r;
}

RegistrationOptions::Loss ParseRegistrationLoss(const std::string& name,
                                                const std::string& option) {
  if (name == "truncated-lsq") return RegistrationOptions::Loss::kTruncated;
  if (name == "tukey") return RegistrationOptions::Loss::kTukey;
  throw core::Error(option + ": unknown registration loss '" + name +
                    "'; use truncated-lsq or tukey");
}

nlohmann::json ToJson(const Registration& r) {
  auto stats = [](const ResidualStats& s) {
    auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
    return nlohmann::json{{"points", s.observations},
                          {"rms", num(s.rms_px)},
                          {"median", num(s.median_px)},
                          {"max", num(s.max_px)}};
  };
  const bool dsm = r.method == "dsm";
  nlohmann::json history = nlohmann::json::array();
  for (const Registration::Iteration& h : r.history)
    history.push_back({{"shift_crs", {h.shift.x(), h.shift.y(), h.shift.z()}},
                       {"cost_m2", h.cost_m2},
                       {"used", h.used},
                       {"outlier_fraction", h.outliers}});
  nlohmann::json j = {
      {"reference_dsm", r.reference},
      {"method", r.method},
      {"dsm", dsm ? nlohmann::json(r.dsm) : nlohmann::json()},
      {"shift_crs", {r.dx, r.dy, r.dz}},
      {"shift_crs_units", "x, y in the reference CRS's units; z metres"},
      {"shift_enu_m", {r.enu_m.x(), r.enu_m.y(), r.enu_m.z()}},
      {"centre_lon_lat_h", {r.centre.x(), r.centre.y(), r.centre.z()}},
      {dsm ? "cells_compared" : "tie_points", r.points},
      {dsm ? "cells_with_reference" : "tie_points_over_reference", r.points_inside},
      {"inliers", r.inliers},
      {"final_threshold_m", r.threshold_m},
      {"iterations", r.iterations},
      {"converged", r.converged},
      {"estimator", r.estimator},
      {"estimator_note",
       r.estimator == "hard-cut-lsq"
           ? std::string("Gauss-Newton, tie points beyond final_threshold_m or the slope limit "
                         "left out")
           : (r.estimator == "tukey" ? "Tukey biweight, zero weight beyond final_threshold_m"
                                     : "least squares, residuals beyond final_threshold_m left "
                                       "out") +
                 std::string("; Gauss-Newton with a line search on cells fixed at the start; "
                             "polished_by_metric: then the evaluation's own iteration")},
      {"stop", r.stop},
      {"polished_by_metric", r.polished_by_metric},
      {"outlier_fraction", r.outlier_fraction},
      {"sigma_m", r.sigma_m},
      {"std_error_enu_m", {r.std_error_enu_m.x(), r.std_error_enu_m.y(), r.std_error_enu_m.z()}},
      {"relief_min_m_per_m", r.relief_min},
      {"relief_max_m_per_m", r.relief_max},
      {"weakest_direction_en", {r.weakest_direction_en.x(), r.weakest_direction_en.y()}},
      {"history", history},
      {"abs_dh_before_m", stats(r.before_m)},
      {"abs_dh_after_m", stats(r.after_m)}};
  return j;
}

}  // namespace sat2dsm::orientation

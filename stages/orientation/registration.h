// Registration of the adjusted image block to a reference DSM (the seed's global registration):
// the least-squares 3D shift that fits either the adjusted tie points or a dense DSM made with the
// adjusted RPCs to the reference surface, with the evaluation's blunder threshold, turned into one
// image-space shift per view (the one way a ground shift is applied to the RPCs).
#pragma once

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"
#include "stages/orientation/bundle_adjustment.h"
#include "stages/orientation/tie_points.h"

namespace sat2dsm::orientation {

struct RegistrationOptions {
  // Tie points whose |height residual| against the reference exceeds this (metres) are left out
  // of the fit; the evaluation's threshold (the seed uses 6 m).
  double blunder_m = 6.0;
  // Tie points where the reference's slope exceeds this (metres per metre; 1 = 45 degrees) are
  // left out: at walls and roof edges the height jumps within a cell and a small shift moves the
  // point across the edge.
  double max_slope = 1.0;
  int max_iterations = 30;
  // A DSM's registration has converged when the accepted step is below tolerance_px cells of the
  // reference horizontally (0.01 cell: 5 mm on a 0.5 m grid, far below what the data determine)
  // and tolerance_m vertically (metres).
  double tolerance_px = 0.01;
  double tolerance_m = 1e-3;
  int min_points = 10;  // inliers needed to fit the three unknowns
  // The horizontal shift is refused as not determined when the rms slope of the fitted points or
  // cells in the weakest horizontal direction is below this (metres per metre; 0.01 = 1%).
  double min_relief = 0.01;
  // Registration of a DSM (--dsm): the loss of its least squares, with the blunder threshold as
  // constant: kTruncated (the evaluation's objective, cells beyond it left out) or kTukey.
  // The shift is refused as not determined when its standard error east or north exceeds this
  // (metres; from the residuals and the normal matrix, a lower bound since neighbouring residuals
  // correlate). 0.2 m: a shift whose error may exceed that cannot be trusted to meet issue 7's
  // 0.25 m.
  double max_std_error_m = 0.2;
  enum class Loss { kTruncated, kTukey };
  Loss loss = Loss::kTruncated;
  // What the user can do when the tie points leave the shift undetermined or unsettled, in the
  // caller's terms (run sets its config keys).
  std::string tie_point_remedy =
      "Use more tie points (--features sift, a larger --grid) or register a DSM (--dsm)";

  core::Status Validate() const;
};

struct Registration {
  std::string reference;  // the reference DSM's path
  // What was fitted: "tie_points" (RegisterToReference) or "dsm" (RegisterDsmToReference).
  std::string method = "tie_points";
  std::string dsm;  // the registered DSM's path (method "dsm")
  // Moving the tie points by this shift fits them to the reference: x, y in the reference CRS's
  // units (metres for projected CRSs, degrees for geographic ones), z in metres.
  double dx = 0, dy = 0, dz = 0;
  Eigen::Vector3d enu_m = Eigen::Vector3d::Zero();   // the same shift east, north, up (metres)
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();  // lon (deg), lat (deg), h (m) of the points
  // Method "tie_points": tie points on the ground (two-view intersections), of which over valid
  // reference cells, used in the last fit. Method "dsm": reference cells with a DSM height (at
  // zero shift), the same, and cells used in the last least-squares iteration.
  int points = 0;
  int points_inside = 0;
  int inliers = 0;
  double threshold_m = 0;  // of the last pass (the robust refinement), metres
  int iterations = 0;
  bool converged = false;
  // The estimator and why it stopped. Method "dsm": "truncated-lsq" (the evaluation's least
  // squares, cells beyond threshold_m left out) or "tukey" (Tukey's biweight, zero weight beyond
  // threshold_m), both by evaluation::RobustShiftFit (Gauss-Newton with a line search on a fixed
  // cell set). Method "tie_points": "truncated-lsq" (points beyond threshold_m or over the slope
  // limit at the trial shift cost as blunders).
  std::string estimator;
  std::string stop;
  // Method "dsm": the metric's hard-cut iteration settled from the estimator's minimum and its
  // answer was taken (evaluation::Align, line_search).
  bool polished_by_metric = false;
  double outlier_fraction = 0;  // of the points / cells with a value, beyond the threshold
  double sigma_m = 0;           // robust rms of the weighted height residuals, metres
  Eigen::Vector3d std_error_enu_m = Eigen::Vector3d::Zero();  // lower bounds (cells correlate)
  // Rms slope (m/m) of the weighted points in the weakest / strongest horizontal direction, and
  // the weakest one as a unit vector (east, north).
  double relief_min = 0, relief_max = 0;
  Eigen::Vector2d weakest_direction_en = Eigen::Vector2d::UnitX();
  // Per iteration: shift (x, y in the reference CRS's units, z metres), mean Tukey cost (m^2),
  // points used, fraction beyond the threshold.
  struct Iteration {
    Eigen::Vector3d shift = Eigen::Vector3d::Zero();
    double cost_m2 = 0;
    int64_t used = 0;
    double outliers = 0;
  };
  std::vector<Iteration> history;
  ResidualStats before_m, after_m;  // |height residual| of the inliers, metres
  // Per view: the image-space shift (pixels) composed after the bundle correction.
  std::vector<Eigen::Vector2d> image_shift_px;
};

// Ground points (lon, lat, h) of every inlier tie point, intersected with the corrected cameras
// (corrections set) of its two views; views that are excluded contribute nothing.
std::vector<Eigen::Vector3d> TiePointsOnGround(const std::vector<core::RpcCamera>& corrected,
                                               const std::vector<PairTiePoints>& pairs,
                                               const BundleResult& bundle);

// Fits the shift of `points` (lon, lat, h; WGS84, ellipsoidal heights) to the DSM in
// `reference_dsm` (any GDAL raster with a CRS; heights in metres over the same ellipsoid) by
// Gauss-Newton on the reference's bilinear height and slopes, and derives the per-view image
// shift for `corrected` (evaluated at the points' centre). Throws core::Error naming the file
// when the DSM cannot be read, has no CRS, the points miss it, or the surface is too flat.
Registration RegisterToReference(const std::vector<Eigen::Vector3d>& points,
                                 const std::string& reference_dsm,
                                 const std::vector<core::RpcCamera>& corrected,
                                 const RegistrationOptions& options);

// Registers the DSM in `dsm_path` (any GDAL raster with a CRS, heights in metres; made with the
// cameras `corrected`, e.g. by `sat2dsm dsm --orientation`) to `reference_dsm` by the evaluation's
// least-squares 3D shift (evaluation::Align, method lsq, blunder threshold options.blunder_m; the
// slope limit is for tie points only) on the reference's grid, and derives the per-view image
// shift for `corrected` at the centre of the compared cells. Throws core::Error naming the files
// when either cannot be read, has no CRS, they do not overlap, or the fit fails (too few cells
// within the threshold, too flat, not converged within options.max_iterations).
Registration RegisterDsmToReference(const std::string& dsm_path, const std::string& reference_dsm,
                                    const std::vector<core::RpcCamera>& corrected,
                                    const RegistrationOptions& options);

nlohmann::json ToJson(const Registration& r);

// "truncated-lsq" or "tukey" (--registration-loss); the error names the option.
RegistrationOptions::Loss ParseRegistrationLoss(const std::string& name, const std::string& option);

}  // namespace sat2dsm::orientation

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
  double tolerance_m = 1e-4;  // converged when the shift increment is below this, metres
  int min_points = 10;        // inliers needed to fit the three unknowns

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

}  // namespace sat2dsm::orientation

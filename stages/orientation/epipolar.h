// Two-view RPC epipolar geometry: the height that best explains a match and the signed distance of
// the match to the epipolar curve (the "vertical parallax"), in pixels of the second image.
#pragma once

#include <Eigen/Core>

#include "core/rpc.h"

namespace sat2dsm::orientation {

struct EpipolarFit {
  bool converged = false;
  double height = core::kNaN;  // metres: the height whose ground point best maps p1 onto p2
  double lon = core::kNaN, lat = core::kNaN;  // degrees: image 1's ray at that height
  // p2 minus the epipolar curve's closest point, pixels of image 2.
  Eigen::Vector2d residual = Eigen::Vector2d::Constant(core::kNaN);
  // Signed distance across the epipolar curve (residual . normal), pixels of image 2. The normal
  // is the curve tangent turned by +90 degrees, so a shift of image 2 by d changes it by d.normal.
  double cross_px = core::kNaN;
  Eigen::Vector2d tangent = Eigen::Vector2d::Constant(core::kNaN);  // unit, image 2 pixels
  double px_per_metre = core::kNaN;                                 // |d p2 / d h| along the curve
};

// Walks image 1's ray through (col1, row1) (GDAL convention) over heights, starting at `h0`
// metres, to the point whose projection in camera 2 is closest to p2. Converges to
// `tolerance_px` (change of the curve point per step) within 50 Gauss-Newton steps.
EpipolarFit FitEpipolar(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                        const Eigen::Vector2d& p1, const Eigen::Vector2d& p2, double h0,
                        double tolerance_px = 1e-8);

// Image 2's displacement per metre of height along image 1's ray through p1 at height h
// (pixels of image 2 per metre); NaN when the ray cannot be localized.
Eigen::Vector2d ParallaxPerMetre(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                                 const Eigen::Vector2d& p1, double h);

}  // namespace sat2dsm::orientation

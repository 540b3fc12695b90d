// Checks of an orientation against known truth (simulated scenes, whose true cameras and pointing
// biases are known): the error of the recovered relative biases and the ground displacement of the
// whole block. Used by the tests and the benchmarks.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "core/rpc.h"

namespace sat2dsm::orientation {

// d(col, row) / d(east, north, up) in pixels per metre at `ground` (lon, lat, h), by central
// differences of 1 m.
Eigen::Matrix<double, 2, 3> GroundJacobian(const core::RpcCamera& camera,
                                           const Eigen::Vector3d& ground);

struct BiasTruthCheck {
  std::vector<double> error_px;  // per view
  double worst_px = 0;
  double slide_m = 0;  // the unobservable move along the reference ray that was removed
  double largest_relative_bias_px = 0;  // |b_i - b_ref| at most: what doing nothing would leave
};

// Written RPC = true RPC + b_i (pixels); the adjustment adds c_i with c_ref = 0. The corrected set
// equals the true cameras seen through a ground displaced by delta with J_ref delta = b_ref, so
// c_i should be -b_i + J_i delta. Tie points cannot observe a move along the reference ray: the
// minimum-norm delta is taken and the slide t along that ray fitted over all views; the error of
// view i is |c_i + b_i - J_i (delta0 + t ray)|. `truth` are the unbiased cameras, `ground` a
// point of the scene (lon, lat, h).
BiasTruthCheck CompareWithTrueBiases(const std::vector<core::RpcCamera>& truth,
                                     const std::vector<Eigen::Vector2d>& bias_px,
                                     const std::vector<Eigen::Vector2d>& correction_px,
                                     int reference, const Eigen::Vector3d& ground);

// The ground displacement delta (east, north, up metres) with final_i(g) = true_i(g + delta) for
// every view, by least squares at `ground`: the shift of a DSM made with the final cameras.
// `misfit_px` gets the largest residual (0 for a rigid move of a consistent block).
Eigen::Vector3d BlockDisplacement(const std::vector<core::RpcCamera>& truth,
                                  const std::vector<core::RpcCamera>& final_cameras,
                                  const Eigen::Vector3d& ground, double& misfit_px);

}  // namespace sat2dsm::orientation

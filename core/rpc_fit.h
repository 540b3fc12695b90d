// Least-squares fit of a cubic RPC to ground <-> image correspondences, the way vendors build
// RPCs from their rigorous sensor models (terrain-independent fit, Tao & Hu 2001).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"

namespace sat2dsm::core {

struct RpcFitResult {
  RpcCoefficients coefficients;
  double rms_px = 0;  // residual over the fit points, pixels
  double max_px = 0;
};

// `ground`: lon, lat (degrees), h (metres); `pixels`: col, row in GDAL convention. Offsets and
// scales are taken from the data's ranges. `regularization` damps the denominator terms
// (Tikhonov), which keeps the fit stable on the near-affine geometry of narrow-field sensors.
Result<RpcFitResult> FitRpc(const std::vector<Eigen::Vector3d>& ground,
                            const std::vector<Eigen::Vector2d>& pixels,
                            double regularization = 1e-10);

}  // namespace sat2dsm::core

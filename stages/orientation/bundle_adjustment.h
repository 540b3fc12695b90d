// RPC bias bundle adjustment: per-image image-space corrections (the seed's 0th-order shift, eq. 1,
// or an affine) composed after each RPC, solved with the 3D tie points by Ceres with a robust loss,
// a gauge, outlier rejection and a policy for views that are weakly tied or not tied at all.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"
#include "stages/orientation/tie_points.h"

namespace sat2dsm::orientation {

enum class BiasModel { kShift, kAffine };
enum class LossType { kNone, kHuber, kCauchy };
enum class Gauge { kReference, kZeroMean };
enum class WeakViewPolicy { kExclude, kStop };

// Parsers for the option strings; errors name `option` and list the accepted values.
BiasModel ParseBiasModel(const std::string& s, const std::string& option);
LossType ParseLossType(const std::string& s, const std::string& option);
Gauge ParseGauge(const std::string& s, const std::string& option);
WeakViewPolicy ParseWeakViewPolicy(const std::string& s, const std::string& option);
std::string Name(BiasModel m);
std::string Name(LossType l);
std::string Name(Gauge g);
std::string Name(WeakViewPolicy p);

struct BundleOptions {
  BiasModel model = BiasModel::kShift;
  LossType loss = LossType::kHuber;
  double loss_scale_px = 1.0;  // pixels: where the robust loss leaves the quadratic
  Gauge gauge = Gauge::kReference;
  int reference = 0;  // index of the fixed view (Gauge::kReference); also the datum view
  // A tie point is rejected when one of its residuals exceeds
  // max(outlier_floor_px, outlier_sigmas x 1.4826 x median residual).
  double outlier_floor_px = 0.5;
  double outlier_sigmas = 4.0;
  int outlier_rounds = 3;
  int min_tie_points = 12;      // per view; fewer -> excluded or stop (on_weak_view)
  int min_pair_tie_points = 6;  // a pair with fewer does not connect its two views
  WeakViewPolicy on_weak_view = WeakViewPolicy::kExclude;
  // Weak priors that fix what tie points cannot (a common shift along the reference rays, the
  // affine terms that mimic a terrain tilt): sigma of the shift in pixels, of the linear terms in
  // pixels per 1000 pixels.
  double shift_prior_px = 5.0;
  double affine_prior_px_per_kpx = 5.0;
  int max_iterations = 100;
  // Matches of different pairs whose points in a shared view lie within this distance (pixels)
  // become one multi-view track; 0 (default) keeps every match pairwise. Measured on a simulated
  // 6-view scene, 0.5 px tracks gave 0.049 px worst relative-bias error against 0.022 px pairwise
  // (averaging slightly different detections of one feature), so tracks are opt-in.
  double track_merge_px = 0.0;

  core::Status Validate() const;
};

struct ViewInput {
  const core::RpcCamera* camera = nullptr;  // uncorrected (identity correction)
  int64_t width = 0, height = 0;            // pixels
  std::string name;                         // for messages (file stem)
};

struct ResidualStats {
  int observations = 0;
  double rms_px = core::kNaN, median_px = core::kNaN, max_px = core::kNaN;
};

struct ViewResult {
  bool excluded = false;
  std::string reason;                // why excluded
  core::ImageCorrection correction;  // corrected = a raw + b; identity when excluded
  int tie_points = 0;                // tie points seen by this view after outlier rejection
  ResidualStats before, after;       // reprojection residual norms, pixels
};

struct PairResult {
  int image1 = 0, image2 = 0;
  int tie_points = 0, inliers = 0;
  // |cross-epipolar distance| of the inliers (vertical parallax), pixels of image 2.
  ResidualStats parallax_before, parallax_after;
  std::vector<bool> inlier;  // per match of the input pair
};

struct BundleResult {
  std::vector<ViewResult> views;
  std::vector<PairResult> pairs;
  ResidualStats before, after;  // all observations
  int tie_points = 0, rejected = 0;
  int tracks = 0;  // tie points seen by 3 or more views (before outlier rejection)
  int reference = 0;
  int iterations = 0;
  double seconds = 0;
  std::string termination;  // Ceres' termination message of the last solve
};

// Solves the adjustment. Throws core::Error for invalid options, a disconnected image graph, or
// weak views under WeakViewPolicy::kStop; the message names the views and the counts.
BundleResult AdjustBundle(const std::vector<ViewInput>& views,
                          const std::vector<PairTiePoints>& pairs, const BundleOptions& options);

// Count, rms, median and max of `values` (any unit; NaN statistics when empty).
ResidualStats SummariseResiduals(std::vector<double> values);

// Cross-epipolar statistics of a pair's matches under the given cameras (corrections included).
ResidualStats ParallaxStats(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                            const std::vector<TieMatch>& matches);

}  // namespace sat2dsm::orientation

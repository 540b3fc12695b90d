// Robust 3D shift fit shared by the DSM alignment (registration estimator) and the tie-point
// registration: minimises the sum of Tukey's biweight of the height residuals by Gauss-Newton with
// a backtracking line search, so the iteration cannot cycle between cell sets as a hard blunder
// cut does; reports the standard errors and the relief that determines the horizontal shift.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace sat2dsm::evaluation {

// Height residuals at one trial shift s = (sx, sy, sz): sx, sy in the caller's horizontal unit
// (truth pixels, CRS units), sz metres.
struct ShiftObservations {
  std::vector<double> e;           // residual of each observation with a value, metres
  std::vector<Eigen::Vector3d> j;  // d e / d s per observation (zero: no gradient, cost only)
  std::vector<double> trust;       // 0..1 per observation: factor on its weight in the normal
                                   // equations (e.g. the weights of the gradient's neighbours)
  int64_t missing = 0;             // observations without a value at s: cost rho(c) each
};
// Fills the observations at s; `jacobian` false: only e and missing are needed (line search).
using ShiftEvaluator =
    std::function<void(const Eigen::Vector3d& s, bool jacobian, ShiftObservations& out)>;

// The loss of one residual: Tukey's biweight, or the truncated square min(e^2, c^2) / 2 (the
// evaluation's least squares with blunders beyond c left out, as a cost that a line search can
// decrease monotonically).
enum class ShiftLoss { kTukey, kTruncated };

struct RobustShiftOptions {
  ShiftLoss loss = ShiftLoss::kTukey;
  double c_m = 6.0;  // residuals beyond it (metres) have zero weight
  int max_iterations = 30;
  // Converged when the accepted step is below these: horizontal (caller's unit) and metres.
  double tolerance_h = 0.01;
  double tolerance_z_m = 1e-3;
  int64_t min_observations = 30;  // with non-zero weight
  // Metres of height per caller horizontal unit: converts the relief to metres per metre.
  double metres_per_unit = 1.0;
  // The horizontal shift is "not determined" when the rms slope of the weighted observations,
  // in the weakest horizontal direction after removing the mean (the dz column), is below this
  // (metres per metre; 0.01 = 1%).
  double min_relief = 0.01;
};

struct RobustShiftIteration {
  Eigen::Vector3d s = Eigen::Vector3d::Zero();
  double cost = 0;        // mean Tukey rho over all observations (missing included), m^2
  int64_t used = 0;       // observations with non-zero weight
  int64_t missing = 0;    // observations without a value
  double outliers = 0;    // fraction of observations with a value beyond c
  double step_scale = 1;  // line-search factor of the accepted Gauss-Newton step
};

struct RobustShiftResult {
  Eigen::Vector3d s = Eigen::Vector3d::Zero();
  bool converged = false;
  // Why it stopped: "step below tolerance", "no descent within tolerance", "max iterations",
  // "too few observations", "horizontal shift not determined".
  std::string stop;
  int iterations = 0;
  int64_t used = 0, observations = 0;
  double outlier_fraction = 0;  // of observations with a value, beyond c, at s
  double sigma_m = 0;           // robust rms of the weighted residuals at s, metres
  // Standard errors of s (caller's unit, metres), from sigma^2 N^-1; cells are correlated, so
  // these are lower bounds.
  Eigen::Vector3d std_error = Eigen::Vector3d::Zero();
  // Rms slope (metres per metre) of the weighted observations, weakest and strongest horizontal
  // directions (the dz column projected out), and the weakest direction as a unit vector in the
  // caller's horizontal axes.
  double relief_min = 0, relief_max = 0;
  Eigen::Vector2d weakest_direction = Eigen::Vector2d::UnitX();
  std::vector<RobustShiftIteration> history;
  // Align only: the metric's hard-cut iteration settled from s and its answer was taken;
  // polish_shift is its change (caller's unit, metres).
  bool polished = false;
  Eigen::Vector3d polish_shift = Eigen::Vector3d::Zero();
};

double TukeyRho(double e, double c);
double TukeyWeight(double e, double c);
double LossRho(ShiftLoss loss, double e, double c);
double LossWeight(ShiftLoss loss, double e, double c);
std::string ShiftLossName(ShiftLoss loss);  // "tukey", "truncated-lsq"

// Starts at `start`. Never throws; a result with converged false says why in `stop`.
RobustShiftResult RobustShiftFit(const Eigen::Vector3d& start, const ShiftEvaluator& evaluate,
                                 const RobustShiftOptions& options);

// "the x axis" / "the y axis" when the weakest direction is within 30 degrees of it, else "the
// direction (a, b)": for messages naming the undetermined component.
std::string DescribeDirection(const Eigen::Vector2d& d, const std::string& x_name,
                              const std::string& y_name);

}  // namespace sat2dsm::evaluation

// Tukey-weighted Gauss-Newton 3D shift with a line search (see robust_shift.h).
#include "stages/evaluation/robust_shift.h"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "core/log.h"

namespace sat2dsm::evaluation {
namespace {

constexpr char kLog[] = "align";
constexpr int kMaxHalvings = 12;

struct Summary {
  double cost = 0;
  int64_t with_value = 0, outliers = 0;
};

Summary Cost(const ShiftObservations& o, ShiftLoss loss, double c) {
  Summary s;
  double sum = static_cast<double>(o.missing) * LossRho(loss, c, c);
  for (double e : o.e) {
    sum += LossRho(loss, e, c);
    if (std::abs(e) > c) ++s.outliers;
  }
  s.with_value = static_cast<int64_t>(o.e.size());
  const int64_t n = s.with_value + o.missing;
  s.cost = n > 0 ? sum / static_cast<double>(n) : 0;
  return s;
}

}  // namespace

double TukeyRho(double e, double c) {
  if (std::abs(e) >= c) return c * c / 6;
  const double u = 1 - (e / c) * (e / c);
  return c * c / 6 * (1 - u * u * u);
}

double TukeyWeight(double e, double c) {
  if (std::abs(e) >= c) return 0;
  const double u = 1 - (e / c) * (e / c);
  return u * u;
}

double LossRho(ShiftLoss loss, double e, double c) {
  if (loss == ShiftLoss::kTukey) return TukeyRho(e, c);
  return 0.5 * std::min(e * e, c * c);
}

double LossWeight(ShiftLoss loss, double e, double c) {
  if (loss == ShiftLoss::kTukey) return TukeyWeight(e, c);
  return std::abs(e) <= c ? 1.0 : 0.0;
}

std::string ShiftLossName(ShiftLoss loss) {
  return loss == ShiftLoss::kTukey ? "tukey" : "truncated-lsq";
}

std::string DescribeDirection(const Eigen::Vector2d& d, const std::string& x_name,
                              const std::string& y_name) {
  const double cos30 = std::cos(M_PI / 6);
  if (std::abs(d.x()) >= cos30) return x_name;
  if (std::abs(d.y()) >= cos30) return y_name;
  return fmt::format("the direction ({:.2f}, {:.2f})", d.x(), d.y());
}

RobustShiftResult RobustShiftFit(const Eigen::Vector3d& start, const ShiftEvaluator& evaluate,
                                 const RobustShiftOptions& o) {
  RobustShiftResult r;
  r.s = start;
  const double c = o.c_m;
  ShiftObservations obs, trial;
  evaluate(r.s, true, obs);
  Summary cur = Cost(obs, o.loss, c);
  r.stop = "max iterations";
  for (int it = 1; it <= o.max_iterations; ++it) {
    Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    double sw = 0, swe2 = 0;
    int64_t used = 0;
    for (size_t k = 0; k < obs.e.size(); ++k) {
      const double w = LossWeight(o.loss, obs.e[k], c) * (obs.trust.empty() ? 1.0 : obs.trust[k]);
      if (w <= 0 || obs.j[k].isZero()) continue;
      n.noalias() += w * obs.j[k] * obs.j[k].transpose();
      b.noalias() += w * obs.j[k] * obs.e[k];
      sw += w, swe2 += w * obs.e[k] * obs.e[k];
      ++used;
    }
    r.used = used;
    r.observations = static_cast<int64_t>(obs.e.size()) + obs.missing;
    r.outlier_fraction =
        cur.with_value > 0 ? static_cast<double>(cur.outliers) / cur.with_value : 0;
    if (used < o.min_observations) {
      r.stop = "too few observations";
      return r;
    }
    // Relief: the horizontal block with the dz column eliminated (Schur complement), per unit
    // weight, in metres per metre.
    const Eigen::Matrix2d nh =
        n.topLeftCorner<2, 2>() - n.topRightCorner<2, 1>() * n.bottomLeftCorner<1, 2>() / n(2, 2);
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> relief(nh);
    r.relief_min = std::sqrt(std::max(0.0, relief.eigenvalues()(0)) / sw) / o.metres_per_unit;
    r.relief_max = std::sqrt(std::max(0.0, relief.eigenvalues()(1)) / sw) / o.metres_per_unit;
    r.weakest_direction = relief.eigenvectors().col(0);
    r.sigma_m = std::sqrt(swe2 / std::max(1.0, sw - 3));
    if (r.relief_min < o.min_relief) {
      r.stop = "horizontal shift not determined";
      return r;
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(n);
    const Eigen::Matrix3d cov = r.sigma_m * r.sigma_m * ldlt.solve(Eigen::Matrix3d::Identity());
    r.std_error = cov.diagonal().cwiseMax(0).cwiseSqrt();
    const Eigen::Vector3d delta = -ldlt.solve(b);
    // Backtracking: the first fraction of the step that lowers the cost.
    double t = 1;
    bool accepted = false;
    Summary next;
    auto search = [&](const Eigen::Vector3d& dir) {
      t = 1;
      for (int k = 0; k <= kMaxHalvings; ++k, t *= 0.5) {
        evaluate(r.s + t * dir, false, trial);
        next = Cost(trial, o.loss, c);
        if (next.cost < cur.cost) return true;
        if ((t * dir).head<2>().norm() < o.tolerance_h && std::abs(t * dir.z()) < o.tolerance_z_m)
          return false;
      }
      return false;
    };
    accepted = search(delta);
    r.iterations = it;
    if (!accepted) {
      // No fraction of the step down to the tolerance lowers the cost: s is the minimum to
      // within the tolerance.
      r.converged = true;
      r.stop = "no descent within tolerance";
      break;
    }
    r.s += t * delta;
    cur = next;
    RobustShiftIteration h;
    h.s = r.s;
    h.cost = cur.cost;
    h.used = used;
    h.missing = trial.missing;
    h.outliers = cur.with_value > 0 ? static_cast<double>(cur.outliers) / cur.with_value : 0;
    h.step_scale = t;
    r.history.push_back(h);
    core::LogDebug(kLog,
                   "{} iteration {}: shift ({:.4f}, {:.4f}, {:.4f}), step x{:g}, cost {:.5f} "
                   "m^2, {} used, {} missing, {:.2f}% beyond {:g} m",
                   ShiftLossName(o.loss), it, r.s.x(), r.s.y(), r.s.z(), t, cur.cost, used,
                   h.missing, 100 * h.outliers, c);
    evaluate(r.s, true, obs);
    // Converged when the full Gauss-Newton step is below the tolerance (a stationary point); a
    // line-search fraction below it only says the cost is rough there: go on.
    if (delta.head<2>().norm() < o.tolerance_h && std::abs(delta.z()) < o.tolerance_z_m) {
      r.converged = true;
      r.stop = "step below tolerance";
      break;
    }
  }
  r.outlier_fraction = cur.with_value > 0 ? static_cast<double>(cur.outliers) / cur.with_value : 0;
  return r;
}

}  // namespace sat2dsm::evaluation

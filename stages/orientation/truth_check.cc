// Checks of an orientation against known truth (see truth_check.h).
#include "stages/orientation/truth_check.h"

#include <Eigen/Dense>
#include <algorithm>

#include "core/status.h"

namespace sat2dsm::orientation {

Eigen::Matrix<double, 2, 3> GroundJacobian(const core::RpcCamera& cam, const Eigen::Vector3d& g) {
  const Eigen::Vector2d mpd = core::MetresPerDegree(g.y(), g.z());
  const double step = 1.0;  // metres
  const Eigen::Vector3d d[3] = {{step / mpd.x(), 0, 0}, {0, step / mpd.y(), 0}, {0, 0, step}};
  Eigen::Matrix<double, 2, 3> j;
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d a = g + d[k], b = g - d[k];
    j.col(k) = (cam.Project(a.x(), a.y(), a.z()) - cam.Project(b.x(), b.y(), b.z())) / (2 * step);
  }
  return j;
}

BiasTruthCheck CompareWithTrueBiases(const std::vector<core::RpcCamera>& truth,
                                     const std::vector<Eigen::Vector2d>& bias,
                                     const std::vector<Eigen::Vector2d>& correction, int ref,
                                     const Eigen::Vector3d& g) {
  const size_t n = truth.size();
  if (bias.size() != n || correction.size() != n || ref < 0 || ref >= static_cast<int>(n))
    throw core::Error("CompareWithTrueBiases: " + std::to_string(n) + " cameras, " +
                      std::to_string(bias.size()) + " biases, " +
                      std::to_string(correction.size()) + " corrections, reference " +
                      std::to_string(ref));
  std::vector<Eigen::Matrix<double, 2, 3>> jac(n);
  for (size_t i = 0; i < n; ++i) jac[i] = GroundJacobian(truth[i], g);
  const Eigen::Matrix<double, 2, 3>& jr = jac[ref];
  const Eigen::Vector3d delta0 = jr.transpose() * (jr * jr.transpose()).inverse() * bias[ref];
  Eigen::JacobiSVD<Eigen::Matrix<double, 2, 3>> svd(jr, Eigen::ComputeFullV);
  const Eigen::Vector3d ray = svd.matrixV().col(2);  // null space of J_ref
  std::vector<Eigen::Vector2d> r(n), along(n);
  double num = 0, den = 0;
  for (size_t i = 0; i < n; ++i) {
    r[i] = correction[i] + bias[i] - jac[i] * delta0;
    along[i] = jac[i] * ray;
    num += r[i].dot(along[i]);
    den += along[i].squaredNorm();
  }
  BiasTruthCheck c;
  c.slide_m = num / den;
  for (size_t i = 0; i < n; ++i) {
    c.error_px.push_back((r[i] - c.slide_m * along[i]).norm());
    c.worst_px = std::max(c.worst_px, c.error_px.back());
    c.largest_relative_bias_px = std::max(c.largest_relative_bias_px, (bias[i] - bias[ref]).norm());
  }
  return c;
}

Eigen::Vector3d BlockDisplacement(const std::vector<core::RpcCamera>& truth,
                                  const std::vector<core::RpcCamera>& final_cameras,
                                  const Eigen::Vector3d& g, double& misfit_px) {
  const int n = static_cast<int>(truth.size());
  Eigen::MatrixXd a(2 * n, 3);
  Eigen::VectorXd d(2 * n);
  for (int i = 0; i < n; ++i) {
    a.middleRows(2 * i, 2) = GroundJacobian(truth[i], g);
    d.segment(2 * i, 2) =
        final_cameras[i].Project(g.x(), g.y(), g.z()) - truth[i].Project(g.x(), g.y(), g.z());
  }
  const Eigen::Vector3d delta = a.colPivHouseholderQr().solve(d);
  misfit_px = (a * delta - d).cwiseAbs().maxCoeff();
  return delta;
}

}  // namespace sat2dsm::orientation

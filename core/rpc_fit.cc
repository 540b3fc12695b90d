// Terrain-independent RPC fit: linearised rational least squares with denominator reweighting.
#include "core/rpc_fit.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

namespace sat2dsm::core {
namespace {

Eigen::Matrix<double, 20, 1> Monomials(double L, double P, double H) {
  Eigen::Matrix<double, 20, 1> m;
  m << 1, L, P, H, L * P, L * H, P * H, L * L, P * P, H * H, P * L * H, L * L * L, L * P * P,
      L * H * H, L * L * P, P * P * P, P * H * H, L * L * H, P * P * H, H * H * H;
  return m;
}

// Fits t ~ N(x) / D(x) with D's constant term fixed to 1. Returns num (20) and den (20).
void FitRatio(const std::vector<Eigen::Matrix<double, 20, 1>>& mono, const Eigen::VectorXd& t,
              double lambda, std::array<double, 20>& num, std::array<double, 20>& den) {
  const size_t n = mono.size();
  Eigen::VectorXd weight = Eigen::VectorXd::Ones(static_cast<Eigen::Index>(n));
  Eigen::VectorXd x = Eigen::VectorXd::Zero(39);
  for (int iter = 0; iter < 5; ++iter) {
    Eigen::MatrixXd a(static_cast<Eigen::Index>(n), 39);
    Eigen::VectorXd b(static_cast<Eigen::Index>(n));
    for (size_t i = 0; i < n; ++i) {
      const auto ii = static_cast<Eigen::Index>(i);
      const double w = weight(ii);
      a.block<1, 20>(ii, 0) = w * mono[i].transpose();
      a.block<1, 19>(ii, 20) = -w * t(ii) * mono[i].tail<19>().transpose();
      b(ii) = w * t(ii);
    }
    Eigen::MatrixXd ata = a.transpose() * a;
    ata.diagonal().array() += lambda;
    x = ata.ldlt().solve(a.transpose() * b);
    for (size_t i = 0; i < n; ++i) {
      const double d = 1.0 + mono[i].tail<19>().dot(x.tail<19>());
      weight(static_cast<Eigen::Index>(i)) = 1.0 / d;
    }
  }
  for (int k = 0; k < 20; ++k) num[k] = x(k);
  den[0] = 1.0;
  for (int k = 1; k < 20; ++k) den[k] = x(19 + k);
}

void Range(const std::vector<double>& v, double& off, double& scale) {
  const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
  off = 0.5 * (*lo + *hi);
  scale = 0.5 * (*hi - *lo);
  if (scale <= 0) scale = 1;
}

}  // namespace

Result<RpcFitResult> FitRpc(const std::vector<Eigen::Vector3d>& ground,
                            const std::vector<Eigen::Vector2d>& pixels, double regularization) {
  if (ground.size() != pixels.size())
    return Status::Failure("RPC fit: ground and pixel point counts differ");
  if (ground.size() < 39)
    return Status::Failure("RPC fit: at least 39 points are needed, got " +
                           std::to_string(ground.size()));
  RpcFitResult r;
  RpcCoefficients& c = r.coefficients;
  std::vector<double> lon, lat, h, col, row;
  for (size_t i = 0; i < ground.size(); ++i) {
    lon.push_back(ground[i].x());
    lat.push_back(ground[i].y());
    h.push_back(ground[i].z());
    col.push_back(pixels[i].x() - 0.5);  // RPC-native pixel centre convention
    row.push_back(pixels[i].y() - 0.5);
  }
  Range(lon, c.lon_off, c.lon_scale);
  Range(lat, c.lat_off, c.lat_scale);
  Range(h, c.height_off, c.height_scale);
  Range(col, c.samp_off, c.samp_scale);
  Range(row, c.line_off, c.line_scale);
  const size_t n = ground.size();
  std::vector<Eigen::Matrix<double, 20, 1>> mono(n);
  Eigen::VectorXd s(static_cast<Eigen::Index>(n)), l(static_cast<Eigen::Index>(n));
  for (size_t i = 0; i < n; ++i) {
    mono[i] = Monomials((lon[i] - c.lon_off) / c.lon_scale, (lat[i] - c.lat_off) / c.lat_scale,
                        (h[i] - c.height_off) / c.height_scale);
    s(static_cast<Eigen::Index>(i)) = (col[i] - c.samp_off) / c.samp_scale;
    l(static_cast<Eigen::Index>(i)) = (row[i] - c.line_off) / c.line_scale;
  }
  FitRatio(mono, s, regularization, c.samp_num, c.samp_den);
  FitRatio(mono, l, regularization, c.line_num, c.line_den);
  c.min_lon = *std::min_element(lon.begin(), lon.end());
  c.max_lon = *std::max_element(lon.begin(), lon.end());
  c.min_lat = *std::min_element(lat.begin(), lat.end());
  c.max_lat = *std::max_element(lat.begin(), lat.end());
  Status st = c.Validate("RPC fit");
  if (!st.ok()) return st;
  RpcCamera cam(c, "RPC fit");
  double sum2 = 0;
  for (size_t i = 0; i < n; ++i) {
    const double e = (cam.Project(lon[i], lat[i], h[i]) - pixels[i]).norm();
    sum2 += e * e;
    r.max_px = std::max(r.max_px, e);
  }
  r.rms_px = std::sqrt(sum2 / static_cast<double>(n));
  return r;
}

}  // namespace sat2dsm::core

// Two-view RPC epipolar geometry (see epipolar.h).
#include "stages/orientation/epipolar.h"

#include <algorithm>
#include <cmath>

namespace sat2dsm::orientation {
namespace {

constexpr double kStepMetres = 1.0;  // finite-difference step along the ray

bool CurvePoint(const core::RpcCamera& cam1, const core::RpcCamera& cam2, const Eigen::Vector2d& p1,
                double h, Eigen::Vector2d& p2, double& lon, double& lat) {
  const core::LocalizeResult g = cam1.Localize(p1.x(), p1.y(), h);
  if (!g.converged) return false;
  lon = g.lon;
  lat = g.lat;
  p2 = cam2.Project(g.lon, g.lat, h);
  return p2.allFinite();
}

}  // namespace

Eigen::Vector2d ParallaxPerMetre(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                                 const Eigen::Vector2d& p1, double h) {
  Eigen::Vector2d a, b;
  double lon, lat;
  if (!CurvePoint(cam1, cam2, p1, h - kStepMetres / 2, a, lon, lat) ||
      !CurvePoint(cam1, cam2, p1, h + kStepMetres / 2, b, lon, lat))
    return Eigen::Vector2d::Constant(core::kNaN);
  return (b - a) / kStepMetres;
}

EpipolarFit FitEpipolar(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                        const Eigen::Vector2d& p1, const Eigen::Vector2d& p2, double h0,
                        double tolerance_px) {
  EpipolarFit fit;
  double h = h0;
  constexpr int kMaxSteps = 50;
  for (int it = 0; it < kMaxSteps; ++it) {
    const Eigen::Vector2d t = ParallaxPerMetre(cam1, cam2, p1, h);
    Eigen::Vector2d q;
    double lon, lat;
    if (!t.allFinite() || t.squaredNorm() == 0 || !CurvePoint(cam1, cam2, p1, h, q, lon, lat))
      return fit;
    const Eigen::Vector2d r = p2 - q;
    const double dh = t.dot(r) / t.squaredNorm();
    const double moved_px = std::abs(dh) * t.norm();
    if (moved_px < tolerance_px || it == kMaxSteps - 1) {
      fit.converged = moved_px < tolerance_px;
      fit.height = h;
      fit.lon = lon;
      fit.lat = lat;
      fit.residual = r;
      fit.px_per_metre = t.norm();
      fit.tangent = t / t.norm();
      const Eigen::Vector2d normal(-fit.tangent.y(), fit.tangent.x());
      fit.cross_px = r.dot(normal);
      return fit;
    }
    // Bound the step to keep Localize inside a sane range even from a far start.
    h += std::clamp(dh, -5000.0, 5000.0);
  }
  return fit;
}

}  // namespace sat2dsm::orientation

// The RPC camera: RPC00B rational polynomials, vectorised projection, Newton localization and an
// image-space bias correction composed after the polynomials (eq. 1 of the seed: 0th order shift,
// or affine). Pixel convention everywhere: GDAL's, (0,0) = top-left corner of the first pixel,
// i.e. the raw RPC00B result + 0.5.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>

#include "core/status.h"
#include "core/window.h"

namespace sat2dsm::core {

inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Coefficients exactly as vendors deliver them (GDAL's RPC metadata domain semantics): pixel
// offsets are RPC-native (centre of the first pixel = 0), angles in degrees, heights in metres
// above the WGS84 ellipsoid, polynomial terms in RPC00B order.
struct RpcCoefficients {
  double line_off = 0, samp_off = 0, lat_off = 0, lon_off = 0, height_off = 0;
  double line_scale = 1, samp_scale = 1, lat_scale = 1, lon_scale = 1, height_scale = 1;
  std::array<double, 20> line_num{}, line_den{}, samp_num{}, samp_den{};
  // Validity rectangle in degrees when the source gives one, else NaN.
  double min_lon = kNaN, min_lat = kNaN, max_lon = kNaN, max_lat = kNaN;
  double err_bias = kNaN, err_rand = kNaN;  // RPC00B error estimates (metres), NaN if absent

  // Finite offsets/coefficients, non-zero scales. `source` names the file in the message.
  Status Validate(const std::string& source) const;
};

// corrected pixel = a * raw pixel + b (GDAL convention on both sides).
struct ImageCorrection {
  Eigen::Matrix2d a = Eigen::Matrix2d::Identity();
  Eigen::Vector2d b = Eigen::Vector2d::Zero();

  static ImageCorrection Shift(double dcol, double drow);
  static ImageCorrection Affine(const Eigen::Matrix<double, 2, 3>& m);  // [a | b]
  bool IsIdentity() const;
  bool IsShift() const { return a == Eigen::Matrix2d::Identity(); }
  Eigen::Vector2d Apply(const Eigen::Vector2d& raw) const { return a * raw + b; }
  Eigen::Vector2d Invert(const Eigen::Vector2d& corrected) const;
  // The correction `outer` applied after this one.
  ImageCorrection Then(const ImageCorrection& outer) const;
};

// First-order camera around a ground point: (col, row) = m * (lon - lon0, lat - lat0, h - h0) + p0.
struct AffineCamera {
  Eigen::Vector3d ground0;        // lon0 (deg), lat0 (deg), h0 (m)
  Eigen::Vector2d pixel0;         // col0, row0 (GDAL convention)
  Eigen::Matrix<double, 2, 3> m;  // pixels per degree / per metre
  Eigen::Vector2d Project(double lon, double lat, double h) const {
    return pixel0 + m * Eigen::Vector3d(lon - ground0.x(), lat - ground0.y(), h - ground0.z());
  }
};

struct LocalizeResult {
  double lon = kNaN, lat = kNaN;  // degrees; NaN when not converged
  bool converged = false;
  // The iteration left the RPC's ground domain (|normalised lon or lat| > kMaxNormalisedGround):
  // the pixel is far outside the image the RPC was fitted on; reported as not converged.
  bool outside_domain = false;
  int iterations = 0;
  double residual_px = kNaN;  // |project(lon, lat, h) - (col, row)| at the end
};

class RpcCamera {
 public:
  // Throws core::Error when the coefficients do not validate.
  explicit RpcCamera(const RpcCoefficients& c, std::string source = "");

  const RpcCoefficients& coefficients() const { return c_; }
  const std::string& source() const { return source_; }
  const ImageCorrection& correction() const { return correction_; }
  void set_correction(const ImageCorrection& c) { correction_ = c; }
  // Height validity range of the RPC (height_off +- height_scale), metres.
  double min_height() const { return c_.height_off - std::abs(c_.height_scale); }
  double max_height() const { return c_.height_off + std::abs(c_.height_scale); }

  // Ground (lon, lat in degrees, h in metres) -> corrected pixel.
  Eigen::Vector2d Project(double lon, double lat, double h) const;
  // Vectorised projection of n points; arrays must not overlap.
  void Project(const double* lon, const double* lat, const double* h, size_t n, double* col,
               double* row) const;

  // (col, row, h) -> (lon, lat) by Newton with the analytic Jacobian. A point that does not
  // reach `tolerance_px` within the iteration limit, or whose solution lies more than
  // kMaxNormalisedGround half-extents from the RPC's centre (polynomial extrapolation,
  // meaningless), is reported as not converged with NaNs.
  static constexpr double kMaxNormalisedGround = 5.0;
  LocalizeResult Localize(double col, double row, double h, double tolerance_px = 1e-9) const;
  // Vectorised over n points (the same Newton iteration on blocks of 256 points, SIMD across
  // points, ~10x GDAL's RPC transformer); converged[i] = 0 marks a failure (lon/lat NaN), with
  // the same criteria as the scalar form. Returns the number of failures. Prefer it for many
  // points.
  size_t Localize(const double* col, const double* row, const double* h, size_t n, double* lon,
                  double* lat, uint8_t* converged, double tolerance_px = 1e-9) const;

  // d(col, row) / d(lon, lat, h): pixels per degree and per metre, correction included.
  Eigen::Matrix<double, 2, 3> Jacobian(double lon, double lat, double h) const;
  AffineCamera LocalAffine(double lon, double lat, double h) const;
  // Unit vector (east, north, up) from the ground point toward the satellite.
  Eigen::Vector3d ViewingDirection(double lon, double lat, double h) const;

  // Coefficients with the correction folded in. Shift and axis-aligned scale are folded exactly;
  // a general affine is refitted (see FitRpc) over `image` (the image's own pixel grid, GDAL
  // pixels) and the RPC height range, and the worst fit residual in pixels is written to
  // `refit_residual_px` when given. Pass the image extent: crop-adjusted RPCs (e.g. the Pleiades
  // crops) have an offset +- scale box that lies largely outside the crop, and a refit there is
  // wrong inside it. An empty `image` falls back to that box.
  RpcCoefficients CorrectedCoefficients(double* refit_residual_px = nullptr,
                                        const Window& image = {}) const;

 private:
  // Raw RPC evaluation in the GDAL pixel convention (no correction).
  void ProjectRaw(double lon, double lat, double h, double& col, double& row) const;
  // Raw Jacobian d(col, row)/d(lon, lat, h).
  Eigen::Matrix<double, 2, 3> JacobianRaw(double lon, double lat, double h) const;

  RpcCoefficients c_;
  std::string source_;
  ImageCorrection correction_;
};

// Metres per degree of longitude and latitude at `lat_deg` on the WGS84 ellipsoid at height h.
Eigen::Vector2d MetresPerDegree(double lat_deg, double h = 0);

// Satellite azimuth (degrees clockwise from north) and elevation (degrees) of a viewing direction.
Eigen::Vector2d AzimuthElevationDeg(const Eigen::Vector3d& enu);

// Angle between the two viewing rays at the ground point, degrees.
double IntersectionAngleDeg(const RpcCamera& a, const RpcCamera& b, double lon, double lat,
                            double h);

}  // namespace sat2dsm::core

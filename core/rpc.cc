// RPC camera maths. The polynomial terms follow RPC00B: 1 L P H LP LH PH L2 P2 H2 PLH L3 LP2 LH2
// L2P P3 PH2 L2H P2H H3, with L = normalised longitude, P = latitude, H = height.
#include "core/rpc.h"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <cmath>
#include <string>
#include <vector>

#include "core/rpc_fit.h"

namespace sat2dsm::core {
namespace {

inline double Poly(const std::array<double, 20>& c, double L, double P, double H) {
  return c[0] + c[1] * L + c[2] * P + c[3] * H + c[4] * L * P + c[5] * L * H + c[6] * P * H +
         c[7] * L * L + c[8] * P * P + c[9] * H * H + c[10] * P * L * H + c[11] * L * L * L +
         c[12] * L * P * P + c[13] * L * H * H + c[14] * L * L * P + c[15] * P * P * P +
         c[16] * P * H * H + c[17] * L * L * H + c[18] * P * P * H + c[19] * H * H * H;
}

// Gradient of the polynomial with respect to (L, P, H).
inline Eigen::Vector3d PolyGrad(const std::array<double, 20>& c, double L, double P, double H) {
  const double dl = c[1] + c[4] * P + c[5] * H + 2 * c[7] * L + c[10] * P * H + 3 * c[11] * L * L +
                    c[12] * P * P + c[13] * H * H + 2 * c[14] * L * P + 2 * c[17] * L * H;
  const double dp = c[2] + c[4] * L + c[6] * H + 2 * c[8] * P + c[10] * L * H + 2 * c[12] * L * P +
                    c[14] * L * L + 3 * c[15] * P * P + c[16] * H * H + 2 * c[18] * P * H;
  const double dh = c[3] + c[5] * L + c[6] * P + 2 * c[9] * H + c[10] * P * L + 2 * c[13] * L * H +
                    2 * c[16] * P * H + c[17] * L * L + c[18] * P * P + 3 * c[19] * H * H;
  return {dl, dp, dh};
}

// The polynomial and its derivatives with respect to L and P (what localization at a fixed
// height needs), as plain scalars so the caller's loop vectorises.
inline void PolyWithGradLP(const std::array<double, 20>& c, double L, double P, double H, double& v,
                           double& dl, double& dp) {
  v = Poly(c, L, P, H);
  dl = c[1] + c[4] * P + c[5] * H + 2 * c[7] * L + c[10] * P * H + 3 * c[11] * L * L +
       c[12] * P * P + c[13] * H * H + 2 * c[14] * L * P + 2 * c[17] * L * H;
  dp = c[2] + c[4] * L + c[6] * H + 2 * c[8] * P + c[10] * L * H + 2 * c[12] * L * P +
       c[14] * L * L + 3 * c[15] * P * P + c[16] * H * H + 2 * c[18] * P * H;
}

// What a corrupt RPC file needs: the user can only replace it.
constexpr const char* kCorruptRpc = ": the RPC is corrupt; use the image provider's RPC file";

}  // namespace

Status RpcCoefficients::Validate(const std::string& source) const {
  const std::string where = source.empty() ? "RPC" : source;
  const double offsets[] = {line_off, samp_off, lat_off, lon_off, height_off};
  const double scales[] = {line_scale, samp_scale, lat_scale, lon_scale, height_scale};
  const char* names[] = {"LINE", "SAMP", "LAT", "LONG", "HEIGHT"};
  for (int i = 0; i < 5; ++i) {
    if (!std::isfinite(offsets[i]))
      return Status::Failure(where + ": RPC " + names[i] + "_OFF is missing or not finite");
    if (!std::isfinite(scales[i]) || scales[i] == 0)
      return Status::Failure(where + ": RPC " + names[i] + "_SCALE is missing, zero or not finite");
  }
  const std::pair<const std::array<double, 20>*, const char*> polys[] = {
      {&line_num, "LINE_NUM_COEFF"},
      {&line_den, "LINE_DEN_COEFF"},
      {&samp_num, "SAMP_NUM_COEFF"},
      {&samp_den, "SAMP_DEN_COEFF"}};
  for (const auto& [p, name] : polys) {
    for (size_t i = 0; i < p->size(); ++i)
      if (!std::isfinite((*p)[i]))
        return Status::Failure(fmt::format("{}: RPC {} coefficient {} of 20 is {}{}", where, name,
                                           i + 1, (*p)[i], kCorruptRpc));
  }
  // A zero denominator polynomial projects every ground point to infinity.
  for (const auto& [p, name] : {polys[1], polys[3]}) {
    bool zero = true;
    for (double v : *p) zero = zero && v == 0;
    if (zero)
      return Status::Failure(where + ": RPC " + name +
                             " is all zero (every projection divides by zero)" + kCorruptRpc);
  }
  return Status::Ok();
}

ImageCorrection ImageCorrection::Shift(double dcol, double drow) {
  ImageCorrection c;
  c.b = {dcol, drow};
  return c;
}

ImageCorrection ImageCorrection::Affine(const Eigen::Matrix<double, 2, 3>& m) {
  ImageCorrection c;
  c.a = m.leftCols<2>();
  c.b = m.col(2);
  return c;
}

bool ImageCorrection::IsIdentity() const {
  return a == Eigen::Matrix2d::Identity() && b == Eigen::Vector2d::Zero();
}

Eigen::Vector2d ImageCorrection::Invert(const Eigen::Vector2d& corrected) const {
  if (IsShift()) return corrected - b;
  return a.inverse() * (corrected - b);
}

ImageCorrection ImageCorrection::Then(const ImageCorrection& outer) const {
  ImageCorrection c;
  c.a = outer.a * a;
  c.b = outer.a * b + outer.b;
  return c;
}

RpcCamera::RpcCamera(const RpcCoefficients& c, std::string source)
    : c_(c), source_(std::move(source)) {
  c_.Validate(source_).ThrowIfError();
}

void RpcCamera::ProjectRaw(double lon, double lat, double h, double& col, double& row) const {
  const double L = (lon - c_.lon_off) / c_.lon_scale;
  const double P = (lat - c_.lat_off) / c_.lat_scale;
  const double H = (h - c_.height_off) / c_.height_scale;
  col = Poly(c_.samp_num, L, P, H) / Poly(c_.samp_den, L, P, H) * c_.samp_scale + c_.samp_off + 0.5;
  row = Poly(c_.line_num, L, P, H) / Poly(c_.line_den, L, P, H) * c_.line_scale + c_.line_off + 0.5;
}

Eigen::Vector2d RpcCamera::Project(double lon, double lat, double h) const {
  double col, row;
  ProjectRaw(lon, lat, h, col, row);
  return correction_.Apply({col, row});
}

void RpcCamera::Project(const double* __restrict lon, const double* __restrict lat,
                        const double* __restrict h, size_t n, double* __restrict col,
                        double* __restrict row) const {
  // A plain loop of independent arithmetic: GCC vectorises it (AVX2/AVX-512 with -march=native).
  const RpcCoefficients& c = c_;
  const double ilon = 1.0 / c.lon_scale, ilat = 1.0 / c.lat_scale, ih = 1.0 / c.height_scale;
  const double a00 = correction_.a(0, 0), a01 = correction_.a(0, 1), a10 = correction_.a(1, 0),
               a11 = correction_.a(1, 1), b0 = correction_.b(0), b1 = correction_.b(1);
  const double so = c.samp_off + 0.5, lo = c.line_off + 0.5;
#pragma GCC ivdep
  for (size_t i = 0; i < n; ++i) {
    const double L = (lon[i] - c.lon_off) * ilon;
    const double P = (lat[i] - c.lat_off) * ilat;
    const double H = (h[i] - c.height_off) * ih;
    const double s = Poly(c.samp_num, L, P, H) / Poly(c.samp_den, L, P, H) * c.samp_scale + so;
    const double l = Poly(c.line_num, L, P, H) / Poly(c.line_den, L, P, H) * c.line_scale + lo;
    col[i] = a00 * s + a01 * l + b0;
    row[i] = a10 * s + a11 * l + b1;
  }
}

Eigen::Matrix<double, 2, 3> RpcCamera::JacobianRaw(double lon, double lat, double h) const {
  const double L = (lon - c_.lon_off) / c_.lon_scale;
  const double P = (lat - c_.lat_off) / c_.lat_scale;
  const double H = (h - c_.height_off) / c_.height_scale;
  const double sn = Poly(c_.samp_num, L, P, H), sd = Poly(c_.samp_den, L, P, H);
  const double ln = Poly(c_.line_num, L, P, H), ld = Poly(c_.line_den, L, P, H);
  const Eigen::Vector3d gs =
      (PolyGrad(c_.samp_num, L, P, H) * sd - PolyGrad(c_.samp_den, L, P, H) * sn) / (sd * sd);
  const Eigen::Vector3d gl =
      (PolyGrad(c_.line_num, L, P, H) * ld - PolyGrad(c_.line_den, L, P, H) * ln) / (ld * ld);
  const Eigen::Vector3d inv(1.0 / c_.lon_scale, 1.0 / c_.lat_scale, 1.0 / c_.height_scale);
  Eigen::Matrix<double, 2, 3> j;
  j.row(0) = (gs.cwiseProduct(inv) * c_.samp_scale).transpose();
  j.row(1) = (gl.cwiseProduct(inv) * c_.line_scale).transpose();
  return j;
}

Eigen::Matrix<double, 2, 3> RpcCamera::Jacobian(double lon, double lat, double h) const {
  return correction_.a * JacobianRaw(lon, lat, h);
}

LocalizeResult RpcCamera::Localize(double col, double row, double h, double tolerance_px) const {
  LocalizeResult r;
  if (!std::isfinite(col) || !std::isfinite(row) || !std::isfinite(h)) return r;
  const Eigen::Vector2d raw = correction_.Invert({col, row});
  // Normalised targets.
  const double st = (raw.x() - 0.5 - c_.samp_off) / c_.samp_scale;
  const double lt = (raw.y() - 0.5 - c_.line_off) / c_.line_scale;
  const double H = (h - c_.height_off) / c_.height_scale;
  // Initial guess from the first-order terms: t * (d0 + d1 L + d2 P + d3 H) = n0 + n1 L + ...
  double L = 0, P = 0;
  {
    const auto& sn = c_.samp_num;
    const auto& sd = c_.samp_den;
    const auto& ln = c_.line_num;
    const auto& ld = c_.line_den;
    Eigen::Matrix2d m;
    m << sn[1] - st * sd[1], sn[2] - st * sd[2], ln[1] - lt * ld[1], ln[2] - lt * ld[2];
    const Eigen::Vector2d rhs(st * (sd[0] + sd[3] * H) - sn[0] - sn[3] * H,
                              lt * (ld[0] + ld[3] * H) - ln[0] - ln[3] * H);
    if (std::abs(m.determinant()) > 1e-300) {
      const Eigen::Vector2d x = m.inverse() * rhs;
      if (x.allFinite() && x.cwiseAbs().maxCoeff() < 10) L = x(0), P = x(1);
    }
  }
  constexpr int kMaxIterations = 30;
  for (int it = 0; it < kMaxIterations; ++it) {
    const double sn = Poly(c_.samp_num, L, P, H), sd = Poly(c_.samp_den, L, P, H);
    const double ln = Poly(c_.line_num, L, P, H), ld = Poly(c_.line_den, L, P, H);
    const Eigen::Vector2d f((sn / sd - st) * c_.samp_scale, (ln / ld - lt) * c_.line_scale);
    r.iterations = it + 1;
    r.residual_px = f.norm();
    if (!std::isfinite(r.residual_px)) break;
    const Eigen::Vector3d gs =
        (PolyGrad(c_.samp_num, L, P, H) * sd - PolyGrad(c_.samp_den, L, P, H) * sn) / (sd * sd);
    const Eigen::Vector3d gl =
        (PolyGrad(c_.line_num, L, P, H) * ld - PolyGrad(c_.line_den, L, P, H) * ln) / (ld * ld);
    Eigen::Matrix2d j;
    j << gs(0) * c_.samp_scale, gs(1) * c_.samp_scale, gl(0) * c_.line_scale, gl(1) * c_.line_scale;
    const double det = j.determinant();
    if (!std::isfinite(det) || std::abs(det) < 1e-300) break;
    const Eigen::Vector2d step = j.inverse() * f;
    L -= step(0);
    P -= step(1);
    if (!(std::abs(L) <= kMaxNormalisedGround && std::abs(P) <= kMaxNormalisedGround)) {
      r.outside_domain = true;
      break;
    }
    // Converged when the pixel residual is below tolerance; one more evaluation confirms it.
    if (r.residual_px < tolerance_px) {
      r.converged = true;
      break;
    }
  }
  if (r.converged) {
    // Report the residual at the returned point (after the last step).
    r.lon = L * c_.lon_scale + c_.lon_off;
    r.lat = P * c_.lat_scale + c_.lat_off;
    double cc, rr;
    ProjectRaw(r.lon, r.lat, h, cc, rr);
    r.residual_px = std::hypot(cc - raw.x(), rr - raw.y());
  } else {
    r.lon = r.lat = kNaN;
  }
  return r;
}

size_t RpcCamera::Localize(const double* col, const double* row, const double* h, size_t n,
                           double* lon, double* lat, uint8_t* converged,
                           double tolerance_px) const {
  // The same Newton iteration as the scalar Localize, run on blocks of points in structure-of-
  // arrays form: every iteration is one branch-free loop over the block (GCC vectorises it), and
  // points that have converged or failed are frozen by masks. A block stops iterating when no
  // point in it is active.
  constexpr size_t kBlock = 256;
  constexpr int kMaxIterations = 30;
  constexpr double kActive = 0, kConverged = 1, kFailed = 2;
  const RpcCoefficients& c = c_;
  const Eigen::Matrix2d ainv = correction_.a.inverse();
  const double i00 = ainv(0, 0), i01 = ainv(0, 1), i10 = ainv(1, 0), i11 = ainv(1, 1);
  const double b0 = correction_.b(0), b1 = correction_.b(1);
  const double ss = c.samp_scale, ls = c.line_scale;
  const double tol2 = tolerance_px * tolerance_px;
  alignas(64) double st[kBlock], lt[kBlock], hn[kBlock], pl[kBlock], pp[kBlock], state[kBlock];
  size_t failures = 0;
  for (size_t base = 0; base < n; base += kBlock) {
    const size_t m = std::min(kBlock, n - base);
    const double* __restrict cc = col + base;
    const double* __restrict rr = row + base;
    const double* __restrict hh = h + base;
    for (size_t i = 0; i < m; ++i) {
      const double dc = cc[i] - b0, dr = rr[i] - b1;
      const double rx = i00 * dc + i01 * dr, ry = i10 * dc + i11 * dr;
      st[i] = (rx - 0.5 - c.samp_off) / ss;
      lt[i] = (ry - 0.5 - c.line_off) / ls;
      hn[i] = (hh[i] - c.height_off) / c.height_scale;
      // Initial guess from the first-order terms (as the scalar path).
      const double H = hn[i];
      const double m00 = c.samp_num[1] - st[i] * c.samp_den[1];
      const double m01 = c.samp_num[2] - st[i] * c.samp_den[2];
      const double m10 = c.line_num[1] - lt[i] * c.line_den[1];
      const double m11 = c.line_num[2] - lt[i] * c.line_den[2];
      const double r0 =
          st[i] * (c.samp_den[0] + c.samp_den[3] * H) - c.samp_num[0] - c.samp_num[3] * H;
      const double r1 =
          lt[i] * (c.line_den[0] + c.line_den[3] * H) - c.line_num[0] - c.line_num[3] * H;
      const double det = m00 * m11 - m01 * m10;
      const double x0 = (m11 * r0 - m01 * r1) / det, x1 = (m00 * r1 - m10 * r0) / det;
      const bool good = std::abs(det) > 1e-300 && std::abs(x0) < 10 && std::abs(x1) < 10;
      pl[i] = good ? x0 : 0.0;
      pp[i] = good ? x1 : 0.0;
      const bool finite = std::isfinite(st[i]) && std::isfinite(lt[i]) && std::isfinite(H);
      state[i] = finite ? kActive : kFailed;
    }
    for (int it = 0; it < kMaxIterations; ++it) {
      for (size_t i = 0; i < m; ++i) {
        const double L = pl[i], P = pp[i], H = hn[i];
        double sn, sd, ln, ld, snl, snp, sdl, sdp, lnl, lnp, ldl, ldp;
        PolyWithGradLP(c.samp_num, L, P, H, sn, snl, snp);
        PolyWithGradLP(c.samp_den, L, P, H, sd, sdl, sdp);
        PolyWithGradLP(c.line_num, L, P, H, ln, lnl, lnp);
        PolyWithGradLP(c.line_den, L, P, H, ld, ldl, ldp);
        const double fs = (sn / sd - st[i]) * ss, fl = (ln / ld - lt[i]) * ls;
        const double r2 = fs * fs + fl * fl;  // squared residual: no sqrt (errno) in the loop
        const double isd2 = ss / (sd * sd), ild2 = ls / (ld * ld);
        const double j00 = (snl * sd - sdl * sn) * isd2, j01 = (snp * sd - sdp * sn) * isd2;
        const double j10 = (lnl * ld - ldl * ln) * ild2, j11 = (lnp * ld - ldp * ln) * ild2;
        const double det = j00 * j11 - j01 * j10;
        const double nl = L - (j11 * fs - j01 * fl) / det;
        const double np = P - (j00 * fl - j10 * fs) / det;
        // Bitwise & and | on purpose: no short-circuit branches, so the loop stays vectorisable.
        const bool active = state[i] == kActive;
        const double adet = std::abs(det);
        const bool broken = !(r2 <= 1e300) | !(adet > 1e-300) | !(adet < 1e300);
        const bool outside =
            !(std::abs(nl) <= kMaxNormalisedGround) | !(std::abs(np) <= kMaxNormalisedGround);
        const double next = (broken | outside) ? kFailed : (r2 < tol2 ? kConverged : kActive);
        const bool move = active & !broken;
        pl[i] = move ? nl : L;
        pp[i] = move ? np : P;
        state[i] = active ? next : state[i];
      }
      bool any = false;
      for (size_t i = 0; i < m; ++i) any |= state[i] == kActive;
      if (!any) break;
    }
    for (size_t i = 0; i < m; ++i) {
      const bool ok = state[i] == kConverged;
      lon[base + i] = ok ? pl[i] * c.lon_scale + c.lon_off : kNaN;
      lat[base + i] = ok ? pp[i] * c.lat_scale + c.lat_off : kNaN;
      converged[base + i] = ok ? 1 : 0;
      failures += ok ? 0 : 1;
    }
  }
  return failures;
}

AffineCamera RpcCamera::LocalAffine(double lon, double lat, double h) const {
  AffineCamera a;
  a.ground0 = {lon, lat, h};
  a.pixel0 = Project(lon, lat, h);
  a.m = Jacobian(lon, lat, h);
  return a;
}

Eigen::Vector2d MetresPerDegree(double lat_deg, double h) {
  constexpr double kA = 6378137.0, kE2 = 6.69437999014e-3;
  const double phi = lat_deg * M_PI / 180.0;
  const double s = std::sin(phi);
  const double w = std::sqrt(1 - kE2 * s * s);
  const double n = kA / w;                        // prime vertical radius
  const double m = kA * (1 - kE2) / (w * w * w);  // meridian radius
  return {(n + h) * std::cos(phi) * M_PI / 180.0, (m + h) * M_PI / 180.0};
}

Eigen::Vector3d RpcCamera::ViewingDirection(double lon, double lat, double h) const {
  // The line of sight is the direction along which the projection does not change: the null
  // space of the Jacobian expressed in metres (east, north, up).
  const Eigen::Matrix<double, 2, 3> j = Jacobian(lon, lat, h);
  const Eigen::Vector2d mpd = MetresPerDegree(lat, h);
  Eigen::Matrix<double, 2, 3> jm;
  jm.col(0) = j.col(0) / mpd(0);
  jm.col(1) = j.col(1) / mpd(1);
  jm.col(2) = j.col(2);
  Eigen::Vector3d v = Eigen::Vector3d(jm.row(0)).cross(Eigen::Vector3d(jm.row(1)));
  v.normalize();
  if (v.z() < 0) v = -v;
  return v;
}

Eigen::Vector2d AzimuthElevationDeg(const Eigen::Vector3d& enu) {
  double az = std::atan2(enu.x(), enu.y()) * 180.0 / M_PI;
  if (az < 0) az += 360.0;
  const double el = std::asin(std::clamp(enu.z() / enu.norm(), -1.0, 1.0)) * 180.0 / M_PI;
  return {az, el};
}

double IntersectionAngleDeg(const RpcCamera& a, const RpcCamera& b, double lon, double lat,
                            double h) {
  const Eigen::Vector3d va = a.ViewingDirection(lon, lat, h);
  const Eigen::Vector3d vb = b.ViewingDirection(lon, lat, h);
  return std::acos(std::clamp(va.dot(vb), -1.0, 1.0)) * 180.0 / M_PI;
}

RpcCoefficients RpcCamera::CorrectedCoefficients(double* refit_residual_px,
                                                 const Window& image) const {
  RpcCoefficients out = c_;
  if (refit_residual_px) *refit_residual_px = 0;
  const Eigen::Matrix2d& a = correction_.a;
  if (a(0, 1) == 0 && a(1, 0) == 0) {
    // col' = a00 * (s * S + O + 0.5) + b0 = s * (a00 S) + (a00 (O + 0.5) + b0 - 0.5) + 0.5
    out.samp_scale = a(0, 0) * c_.samp_scale;
    out.samp_off = a(0, 0) * (c_.samp_off + 0.5) + correction_.b(0) - 0.5;
    out.line_scale = a(1, 1) * c_.line_scale;
    out.line_off = a(1, 1) * (c_.line_off + 0.5) + correction_.b(1) - 0.5;
    return out;
  }
  // General affine: sample the corrected camera on a grid over the image and height range and
  // refit, as vendors do from a rigorous model.
  std::vector<Eigen::Vector3d> ground;
  std::vector<Eigen::Vector2d> pixels;
  constexpr int kN = 11, kNh = 7;
  const RpcCamera raw(c_, source_);
  for (int ih = 0; ih < kNh; ++ih) {
    const double h = min_height() + (max_height() - min_height()) * ih / (kNh - 1);
    for (int iy = 0; iy < kN; ++iy) {
      for (int ix = 0; ix < kN; ++ix) {
        const double fx = static_cast<double>(ix) / (kN - 1),
                     fy = static_cast<double>(iy) / (kN - 1);
        const double col = image.empty() ? c_.samp_off + 0.5 + c_.samp_scale * (2 * fx - 1)
                                         : image.x0 + fx * image.width;
        const double row = image.empty() ? c_.line_off + 0.5 + c_.line_scale * (2 * fy - 1)
                                         : image.y0 + fy * image.height;
        const LocalizeResult g = raw.Localize(col, row, h);
        if (!g.converged) continue;
        ground.emplace_back(g.lon, g.lat, h);
        pixels.push_back(correction_.Apply({col, row}));
      }
    }
  }
  Result<RpcFitResult> fit = FitRpc(ground, pixels);
  fit.status().ThrowIfError();
  if (refit_residual_px) *refit_residual_px = fit->max_px;
  out = fit->coefficients;
  out.min_lon = c_.min_lon;
  out.min_lat = c_.min_lat;
  out.max_lon = c_.max_lon;
  out.max_lat = c_.max_lat;
  out.err_bias = c_.err_bias;
  out.err_rand = c_.err_rand;
  return out;
}

}  // namespace sat2dsm::core

// Geodesy, pushbroom camera and solar position for the scene simulator.
#include "stages/simulation/geometry.h"

#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <Eigen/Dense>
#include <cmath>

#include "core/gdal_io.h"
#include "core/status.h"

namespace sat2dsm::simulation {
namespace {

constexpr double kA = 6378137.0;            // WGS84 semi-major axis, metres
constexpr double kF = 1.0 / 298.257223563;  // WGS84 flattening
constexpr double kE2 = kF * (2.0 - kF);     // first eccentricity squared
constexpr double kDeg = M_PI / 180.0;

Eigen::Vector3d UpEcef(double lon_deg, double lat_deg) {
  const double lo = lon_deg * kDeg, la = lat_deg * kDeg;
  return {std::cos(la) * std::cos(lo), std::cos(la) * std::sin(lo), std::sin(la)};
}

}  // namespace

Eigen::Vector3d GeodeticToEcef(const Geodetic& g) {
  const double lo = g.lon * kDeg, la = g.lat * kDeg;
  const double s = std::sin(la), c = std::cos(la);
  const double n = kA / std::sqrt(1.0 - kE2 * s * s);
  return {(n + g.h) * c * std::cos(lo), (n + g.h) * c * std::sin(lo), (n * (1.0 - kE2) + g.h) * s};
}

Geodetic EcefToGeodetic(const Eigen::Vector3d& x) {
  const double p = std::hypot(x.x(), x.y());
  double lat = std::atan2(x.z(), p * (1.0 - kE2));
  double h = 0;
  // Fixed-point iteration; converges to < 1e-12 rad in a few steps near the surface.
  for (int i = 0; i < 8; ++i) {
    const double s = std::sin(lat);
    const double n = kA / std::sqrt(1.0 - kE2 * s * s);
    h = p / std::cos(lat) - n;
    lat = std::atan2(x.z(), p * (1.0 - kE2 * n / (n + h)));
  }
  const double s = std::sin(lat);
  const double n = kA / std::sqrt(1.0 - kE2 * s * s);
  h = p / std::cos(lat) - n;
  return {std::atan2(x.y(), x.x()) / kDeg, lat / kDeg, h};
}

LocalFrame::LocalFrame(const Geodetic& origin) : origin_(origin) {
  origin_ecef_ = GeodeticToEcef(origin);
  const double lo = origin.lon * kDeg, la = origin.lat * kDeg;
  ecef_to_enu_ << -std::sin(lo), std::cos(lo), 0,                                //
      -std::sin(la) * std::cos(lo), -std::sin(la) * std::sin(lo), std::cos(la),  //
      std::cos(la) * std::cos(lo), std::cos(la) * std::sin(lo), std::sin(la);
}

Eigen::Vector3d LocalFrame::ToEnu(const Geodetic& g) const {
  return ecef_to_enu_ * (GeodeticToEcef(g) - origin_ecef_);
}

Geodetic LocalFrame::FromEnu(const Eigen::Vector3d& enu) const {
  return EcefToGeodetic(ecef_to_enu_.transpose() * enu + origin_ecef_);
}

Eigen::Vector3d LocalFrame::UpAt(const Eigen::Vector3d& enu) const {
  const Geodetic g = FromEnu(enu);
  return ecef_to_enu_ * UpEcef(g.lon, g.lat);
}

UtmTransform::UtmTransform(int epsg) : epsg_(epsg) {
  core::InitGdal();
  OGRSpatialReference wgs, utm;
  wgs.importFromEPSG(4326);
  wgs.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  if (utm.importFromEPSG(epsg) != OGRERR_NONE)
    throw core::Error("simulate: EPSG:" + std::to_string(epsg) + " is not a known CRS");
  utm.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  char* wkt = nullptr;
  utm.exportToWkt(&wkt);
  wkt_ = wkt ? wkt : "";
  CPLFree(wkt);
  fwd_.reset(OGRCreateCoordinateTransformation(&wgs, &utm));
  inv_.reset(OGRCreateCoordinateTransformation(&utm, &wgs));
  if (!fwd_ || !inv_)
    throw core::Error("simulate: PROJ cannot transform between WGS84 and EPSG:" +
                      std::to_string(epsg) + " (check the PROJ installation)");
}

UtmTransform::~UtmTransform() = default;

void UtmTransform::ToUtm(double* x, double* y, size_t n) const {
  if (n == 0) return;
  if (!fwd_->Transform(static_cast<int>(n), x, y))
    throw core::Error("simulate: lon/lat to UTM transform failed");
}

void UtmTransform::ToLonLat(double* x, double* y, size_t n) const {
  if (n == 0) return;
  if (!inv_->Transform(static_cast<int>(n), x, y))
    throw core::Error("simulate: UTM to lon/lat transform failed");
}

Eigen::Vector2d UtmTransform::ToUtm(double lon, double lat) const {
  ToUtm(&lon, &lat, 1);
  return {lon, lat};
}

Eigen::Vector2d UtmTransform::ToLonLat(double easting, double northing) const {
  ToLonLat(&easting, &northing, 1);
  return {easting, northing};
}

Eigen::Vector2d PushbroomCamera::ProjectEnu(const Eigen::Vector3d& x) const {
  const Eigen::Vector3d n = r.col(1);
  const double row = n.dot(x - s0) / n.dot(v);
  const Eigen::Vector3d p = r.transpose() * (x - s0 - v * row);
  return {col_ref + (p.x() / p.z()) / ifov, row};
}

void PushbroomCamera::Ray(double col, double row, Eigen::Vector3d& origin,
                          Eigen::Vector3d& dir) const {
  origin = s0 + v * row;
  dir = (r * Eigen::Vector3d((col - col_ref) * ifov, 0.0, 1.0)).normalized();
}

Geodetic PushbroomCamera::LocalizeAtHeight(double col, double row, double h) const {
  Eigen::Vector3d o, d;
  Ray(col, row, o, d);
  double s = (o.z() - h) / -d.z();
  Geodetic g;
  for (int i = 0; i < 10; ++i) {
    const Eigen::Vector3d p = o + s * d;
    g = frame.FromEnu(p);
    const double err = g.h - h;
    if (std::abs(err) < 1e-8) break;
    s -= err / d.dot(frame.UpAt(p));
  }
  return g;
}

Eigen::Vector2d SunAzimuthElevation(double unix_seconds, double lon, double lat) {
  const double jd = unix_seconds / 86400.0 + 2440587.5;
  const double t = (jd - 2451545.0) / 36525.0;
  const double l0 = std::fmod(280.46646 + t * (36000.76983 + t * 0.0003032), 360.0);
  const double m = 357.52911 + t * (35999.05029 - 0.0001537 * t);
  const double e = 0.016708634 - t * (0.000042037 + 0.0000001267 * t);
  const double c = std::sin(m * kDeg) * (1.914602 - t * (0.004817 + 0.000014 * t)) +
                   std::sin(2 * m * kDeg) * (0.019993 - 0.000101 * t) +
                   std::sin(3 * m * kDeg) * 0.000289;
  const double omega = 125.04 - 1934.136 * t;
  const double lambda = l0 + c - 0.00569 - 0.00478 * std::sin(omega * kDeg);
  const double eps0 =
      23.0 + (26.0 + (21.448 - t * (46.815 + t * (0.00059 - t * 0.001813))) / 60.0) / 60.0;
  const double eps = eps0 + 0.00256 * std::cos(omega * kDeg);
  const double decl = std::asin(std::sin(eps * kDeg) * std::sin(lambda * kDeg));
  const double y = std::pow(std::tan(eps * kDeg / 2), 2);
  const double eqt =
      4.0 / kDeg *
      (y * std::sin(2 * l0 * kDeg) - 2 * e * std::sin(m * kDeg) +
       4 * e * y * std::sin(m * kDeg) * std::cos(2 * l0 * kDeg) -
       0.5 * y * y * std::sin(4 * l0 * kDeg) - 1.25 * e * e * std::sin(2 * m * kDeg));  // minutes
  double minutes = std::fmod(unix_seconds, 86400.0) / 60.0;
  if (minutes < 0) minutes += 1440.0;
  const double tst = minutes + eqt + 4.0 * lon;
  const double ha = (tst / 4.0 - 180.0) * kDeg;
  const double la = lat * kDeg;
  const double cosz = std::sin(la) * std::sin(decl) + std::cos(la) * std::cos(decl) * std::cos(ha);
  const double el = 90.0 - std::acos(std::clamp(cosz, -1.0, 1.0)) / kDeg;
  double az =
      std::atan2(std::sin(ha), std::cos(ha) * std::sin(la) - std::tan(decl) * std::cos(la)) / kDeg +
      180.0;
  az = std::fmod(az + 360.0, 360.0);
  return {az, el};
}

int64_t DaysFromCivil(int y, int m, int d) {
  y -= m <= 2;
  const int64_t era = (y >= 0 ? y : y - 399) / 400;
  const int64_t yoe = y - era * 400;
  const int64_t doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const int64_t doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + doe - 719468;
}

void CivilFromDays(int64_t z, int& y, int& m, int& d) {
  z += 719468;
  const int64_t era = (z >= 0 ? z : z - 146096) / 146097;
  const int64_t doe = z - era * 146097;
  const int64_t yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
  const int64_t doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
  const int64_t mp = (5 * doy + 2) / 153;
  d = static_cast<int>(doy - (153 * mp + 2) / 5 + 1);
  m = static_cast<int>(mp < 10 ? mp + 3 : mp - 9);
  y = static_cast<int>(yoe + era * 400 + (m <= 2));
}

std::string IsoTime(double unix_seconds) {
  const double days = std::floor(unix_seconds / 86400.0);
  int y, m, d;
  CivilFromDays(static_cast<int64_t>(days), y, m, d);
  const double sec_of_day = unix_seconds - days * 86400.0;
  const int hh = static_cast<int>(sec_of_day / 3600);
  const int mm = static_cast<int>((sec_of_day - hh * 3600) / 60);
  const double ss = sec_of_day - hh * 3600 - mm * 60;
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%09.6fZ", y, m, d, hh, mm, ss);
  return buf;
}

int DayOfYear(double unix_seconds) {
  const auto days = static_cast<int64_t>(std::floor(unix_seconds / 86400.0));
  int y, m, d;
  CivilFromDays(days, y, m, d);
  return static_cast<int>(days - DaysFromCivil(y, 1, 1)) + 1;
}

}  // namespace sat2dsm::simulation

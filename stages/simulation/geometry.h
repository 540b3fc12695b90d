// Rigorous geometry of the simulator: WGS84 geodesy, a local east-north-up frame, UTM through
// PROJ, the linear pushbroom camera (perspective across track, parallel along track) and the sun.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

class OGRCoordinateTransformation;

namespace sat2dsm::simulation {

// Geodetic WGS84 coordinates: degrees and metres above the ellipsoid.
struct Geodetic {
  double lon = 0, lat = 0, h = 0;
};

Eigen::Vector3d GeodeticToEcef(const Geodetic& g);
Geodetic EcefToGeodetic(const Eigen::Vector3d& x);

// East-north-up Cartesian frame tangent to the ellipsoid at `origin` (metres). Straight lines of
// sight are straight here, which is why the camera lives in this frame.
class LocalFrame {
 public:
  LocalFrame() = default;
  explicit LocalFrame(const Geodetic& origin);
  const Geodetic& origin() const { return origin_; }
  Eigen::Vector3d ToEnu(const Geodetic& g) const;
  Geodetic FromEnu(const Eigen::Vector3d& enu) const;
  // Unit vector of the local vertical (ellipsoid normal) at the ENU point, in ENU.
  Eigen::Vector3d UpAt(const Eigen::Vector3d& enu) const;

 private:
  Geodetic origin_;
  Eigen::Vector3d origin_ecef_ = Eigen::Vector3d::Zero();
  Eigen::Matrix3d ecef_to_enu_ = Eigen::Matrix3d::Identity();
};

// WGS84 lon/lat <-> UTM (EPSG code) through PROJ. Not thread-safe: one instance per thread.
class UtmTransform {
 public:
  explicit UtmTransform(int epsg);
  ~UtmTransform();
  UtmTransform(const UtmTransform&) = delete;
  UtmTransform& operator=(const UtmTransform&) = delete;
  int epsg() const { return epsg_; }
  std::string wkt() const { return wkt_; }
  // In place: x = lon -> easting, y = lat -> northing (n points).
  void ToUtm(double* x, double* y, size_t n) const;
  void ToLonLat(double* x, double* y, size_t n) const;
  Eigen::Vector2d ToUtm(double lon, double lat) const;
  Eigen::Vector2d ToLonLat(double easting, double northing) const;

 private:
  int epsg_;
  std::string wkt_;
  std::unique_ptr<OGRCoordinateTransformation> fwd_, inv_;
};

// Linear pushbroom camera in a LocalFrame. Row r is imaged from S(r) = s0 + v * r with a fixed
// attitude, so all rows' scan planes are parallel (parallel projection along track) while each
// row is a perspective line (across track). Pixel coordinates follow GDAL: (0,0) is the top-left
// corner of the first pixel; column `col_ref` is the boresight.
struct PushbroomCamera {
  LocalFrame frame;
  Eigen::Vector3d s0 = Eigen::Vector3d::Zero();     // satellite at row 0, ENU metres
  Eigen::Vector3d v = Eigen::Vector3d::Zero();      // satellite displacement per row, ENU metres
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();  // camera axes (x across, y along, z boresight)
  double ifov = 1e-6;                               // radians per column (across track)
  double col_ref = 0;                               // column of the boresight

  Eigen::Vector2d ProjectEnu(const Eigen::Vector3d& x) const;
  Eigen::Vector2d Project(const Geodetic& g) const { return ProjectEnu(frame.ToEnu(g)); }
  // Line of sight of (col, row): origin (satellite) and unit direction toward the ground, ENU.
  void Ray(double col, double row, Eigen::Vector3d& origin, Eigen::Vector3d& dir) const;
  // The ground point of (col, row) at ellipsoidal height h (Newton along the ray, < 1e-6 m).
  Geodetic LocalizeAtHeight(double col, double row, double h) const;
};

// Solar position (NOAA algorithm, ~0.01 degree): azimuth clockwise from north and elevation
// (degrees, refraction ignored) at `unix_seconds` (UTC) seen from lon/lat.
Eigen::Vector2d SunAzimuthElevation(double unix_seconds, double lon, double lat);

// Civil date helpers (proleptic Gregorian, UTC).
int64_t DaysFromCivil(int y, int m, int d);
void CivilFromDays(int64_t days, int& y, int& m, int& d);
// "YYYY-MM-DDTHH:MM:SS.ffffffZ" for a UTC time in seconds since 1970.
std::string IsoTime(double unix_seconds);
int DayOfYear(double unix_seconds);

}  // namespace sat2dsm::simulation

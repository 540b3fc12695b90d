// Scene simulator: planning (geometry, dates, RPC fits), tile rendering by ray marching, and the
// streamed writers. Per-pixel randomness comes from hashes of (seed, view, x, y), and tiles are
// written in a fixed order, so the bytes never depend on the thread count.
#include "stages/simulation/simulate.h"

#include <cpl_conv.h>
#include <cpl_string.h>
#include <gdal_priv.h>
#include <tbb/parallel_pipeline.h>
#include <tbb/task_arena.h>

#include <Eigen/Dense>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_fit.h"
#include "core/rpc_io.h"
#include "stages/simulation/ground_tile.h"
#include "tiling/parallel.h"

namespace sat2dsm::simulation {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kEarthRadius = 6371000.0;    // metres, for the orbit geometry only
constexpr int kNodeStep = 16;                 // pixels between exactly localised ray nodes
constexpr int kHalo = 2;                      // PSF kernel radius, pixels
constexpr int kMaxDn = 2047;                  // 11-bit sensor
constexpr double kLon = -118.5, kLat = 34.3;  // near San Fernando, California (UTM 11N)

// Counter-based random numbers: value k of stream (seed, tag) never depends on call order
// elsewhere.
struct Rng {
  uint64_t seed, tag, k = 0;
  double U() { return Unit(Hash64(seed, tag, k++)); }
  double U(double a, double b) { return a + (b - a) * U(); }
};

int64_t FloorDiv(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

Eigen::Vector3d LineOfSight(double zenith_deg, double azimuth_deg) {
  const double z = zenith_deg * kDeg, a = azimuth_deg * kDeg;
  return {std::sin(z) * std::sin(a), std::sin(z) * std::cos(a), std::cos(z)};
}

// Builds heights over [emin, emax] x [nmin, nmax] (metres) and albedo with sunlit radiance over
// the part [re0, re1] x [rn0, rn1] that view rays can hit (shadow casters need heights only).
void BuildGroundTile(const ScenePlan& plan, const ViewPlan& vp, double emin, double emax,
                     double nmin, double nmax, double re0, double re1, double rn0, double rn1,
                     GroundTile& g) {
  const double r = 0.5 * plan.options.gsd;
  const double bs = r * 8;
  g.r = r;
  g.x0 = std::floor(emin / bs) * bs;
  g.y0 = std::floor(nmin / bs) * bs;
  g.nx = static_cast<int64_t>(std::ceil((emax - g.x0) / r)) + 2;
  g.ny = static_cast<int64_t>(std::ceil((nmax - g.y0) / r)) + 2;
  const size_t n = static_cast<size_t>(g.nx * g.ny);
  // Sample range with radiance: the hit area plus one sample for bilinear lookups.
  const int64_t i0 =
      std::clamp<int64_t>(static_cast<int64_t>(std::floor((re0 - g.x0) / r)) - 1, 0, g.nx - 1);
  const int64_t i1 =
      std::clamp<int64_t>(static_cast<int64_t>(std::ceil((re1 - g.x0) / r)) + 1, 0, g.nx - 1);
  const int64_t j0 =
      std::clamp<int64_t>(static_cast<int64_t>(std::floor((rn0 - g.y0) / r)) - 1, 0, g.ny - 1);
  const int64_t j1 =
      std::clamp<int64_t>(static_cast<int64_t>(std::ceil((rn1 - g.y0) / r)) + 1, 0, g.ny - 1);
  g.h.resize(n);
  static thread_local std::vector<float> albedo;
  albedo.resize(n);
  SurfaceEvaluator ev(plan.surface);
  float hmax = -std::numeric_limits<float>::infinity();
  for (int64_t j = 0; j < g.ny; ++j)
    for (int64_t i = 0; i < g.nx; ++i) {
      const double e = g.x0 + static_cast<double>(i) * r, nn = g.y0 + static_cast<double>(j) * r;
      const size_t k = static_cast<size_t>(j * g.nx + i);
      if (i >= i0 && i <= i1 && j >= j0 && j <= j1) {
        const SurfaceSample s = ev.Sample(e, nn, vp.date);
        g.h[k] = s.height;
        albedo[k] = s.albedo;
      } else {
        g.h[k] = ev.Height(e, nn);
      }
      hmax = std::max(hmax, g.h[k]);
    }
  g.hmax = hmax;
  const double saz = vp.sun_azimuth_deg * kDeg, sel = vp.sun_elevation_deg * kDeg;
  g.sun_x = std::sin(saz);
  g.sun_y = std::cos(saz);
  g.tan_el = std::tan(sel);
  g.BuildPyramid();
  g.BuildShadowHeights();
  const Eigen::Vector3d sun(std::sin(saz) * std::cos(sel), std::cos(saz) * std::cos(sel),
                            std::sin(sel));
  const double sky = vp.radiometry.sky;
  g.rad.assign(n, 0.0f);
  for (int64_t j = j0; j <= j1; ++j)
    for (int64_t i = i0; i <= i1; ++i) {
      const int64_t ia = std::max<int64_t>(0, i - 1), ib = std::min(g.nx - 1, i + 1);
      const int64_t ja = std::max<int64_t>(0, j - 1), jb = std::min(g.ny - 1, j + 1);
      const double gx = (g.At(ib, j) - g.At(ia, j)) / (static_cast<double>(ib - ia) * r);
      const double gy = (g.At(i, jb) - g.At(i, ja)) / (static_cast<double>(jb - ja) * r);
      const Eigen::Vector3d nrm = Eigen::Vector3d(-gx, -gy, 1.0).normalized();
      double cos_i = nrm.dot(sun);
      if (cos_i > 0) {
        const double e = g.x0 + static_cast<double>(i) * r, nn = g.y0 + static_cast<double>(j) * r;
        if (g.At(i, j) + 0.05 < g.ShadowHeight(e, nn)) cos_i = 0;
      } else {
        cos_i = 0;
      }
      const size_t k = static_cast<size_t>(j * g.nx + i);
      g.rad[k] = static_cast<float>(albedo[k] * ((1.0 - sky) * cos_i + sky));
    }
}

// Facade radiance at a wall hit: storeys of windows on a plain wall, lit by the sun when the
// wall faces it and nothing casts a shadow on it.
double FacadeRadiance(const ScenePlan& plan, const ViewPlan& vp, const GroundTile& g, double e,
                      double n, double h, double gx, double gy) {
  const double gn = std::hypot(gx, gy);
  const double nx = -gx / gn, ny = -gy / gn;  // outward wall normal (downhill)
  const double sel = vp.sun_elevation_deg * kDeg;
  double cos_i = (nx * g.sun_x + ny * g.sun_y) * std::cos(sel);
  if (cos_i > 0 && !g.Lit(e + 0.3 * nx, n + 0.3 * ny, h)) cos_i = 0;
  cos_i = std::max(0.0, cos_i);
  const uint64_t fs = Hash64(plan.surface.seed, 0xFACADE);
  double alb = 0.3 + 0.12 * ValueNoise(e / 23.0, n / 23.0, fs);
  const double along = e * -ny + n * nx;
  const double storey = std::fmod(h - plan.surface.base_height + 1000.0, 3.2);
  const double bay = std::fmod(along + 1000.0, 2.6);
  if (storey > 1.0 && storey < 2.5 && bay > 0.4 && bay < 1.9) alb = 0.09;
  const double sky = vp.radiometry.sky;
  return alb * ((1.0 - sky) * cos_i + 0.6 * sky);
}

}  // namespace

const std::vector<ScenePreset>& BuiltInPresets() {
  // name, size_m, views, terrain_slope, undulation_m, midrise_fraction, tower_fraction
  static const std::vector<ScenePreset> kPresets = {
      {"tiny", 100, 4, 0.02, 1.5, 0.15, 0.0},      {"small", 200, 6, 0.02, 2.5, 0.15, 0.0},
      {"region1", 1000, 12, 0.02, 4.0, 0.15, 0.0}, {"region2", 1000, 12, 0.015, 4.0, 0.2, 0.15},
      {"scene", 20000, 3, 0.004, 6.0, 0.15, 0.03},
  };
  return kPresets;
}

const std::vector<std::string>& PresetNames() {
  static const std::vector<std::string> kNames = [] {
    std::vector<std::string> v;
    for (const auto& p : BuiltInPresets()) v.push_back(p.name);
    return v;
  }();
  return kNames;
}

Status ScenePreset::Validate(const std::string& where) const {
  auto bad = [&](const std::string& key, const std::string& range, double got) {
    return Status::Failure(
        fmt::format("simulate: {}: '{}' must be {} (got {})", where, key, range, got));
  };
  if (name.empty()) return Status::Failure("simulate: " + where + ": 'name' must not be empty");
  if (!(size_m >= 20 && size_m <= 50000)) return bad("size_m", "20 to 50000 metres", size_m);
  if (views < 1 || views > 99) return bad("views", "1 to 99", views);
  if (!(terrain_slope >= 0 && terrain_slope <= 0.3))
    return bad("terrain_slope", "0 to 0.3 metres per metre", terrain_slope);
  if (!(undulation_m >= 0 && undulation_m <= 50))
    return bad("undulation_m", "0 to 50 metres", undulation_m);
  if (!(midrise_fraction >= 0 && midrise_fraction <= 1))
    return bad("midrise_fraction", "0 to 1", midrise_fraction);
  if (!(tower_fraction >= 0 && tower_fraction <= 1))
    return bad("tower_fraction", "0 to 1", tower_fraction);
  return Status::Ok();
}

Result<ScenePreset> ParsePresetJson(const std::string& text, const std::string& where) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception& e) {
    return Status::Failure("simulate: " + where + ": not valid JSON (" + e.what() + ")");
  }
  if (!j.is_object())
    return Status::Failure("simulate: " + where + ": a preset file holds one JSON object");
  static const std::vector<std::string> kKeys = {
      "name",         "size_m",           "views",         "terrain_slope",
      "undulation_m", "midrise_fraction", "tower_fraction"};
  std::string known;
  for (const auto& k : kKeys) known += (known.empty() ? "" : ", ") + k;
  for (const auto& [k, v] : j.items())
    if (std::find(kKeys.begin(), kKeys.end(), k) == kKeys.end())
      return Status::Failure("simulate: " + where + ": unknown key '" + k + "' (known: " + known +
                             ")");
  for (const auto& k : kKeys)
    if (!j.contains(k)) return Status::Failure("simulate: " + where + ": missing key '" + k + "'");
  ScenePreset p;
  try {
    p.name = j.at("name").get<std::string>();
    p.size_m = j.at("size_m").get<double>();
    const double views = j.at("views").get<double>();
    if (views != std::floor(views))
      return Status::Failure("simulate: " + where + ": 'views' must be a whole number");
    p.views = static_cast<int>(views);
    p.terrain_slope = j.at("terrain_slope").get<double>();
    p.undulation_m = j.at("undulation_m").get<double>();
    p.midrise_fraction = j.at("midrise_fraction").get<double>();
    p.tower_fraction = j.at("tower_fraction").get<double>();
  } catch (const std::exception& e) {
    return Status::Failure("simulate: " + where + ": wrong value type (" + e.what() + ")");
  }
  Status st = p.Validate(where);
  if (!st.ok()) return st;
  return p;
}

Result<ScenePreset> ResolvePreset(const std::string& name_or_file) {
  const std::string ext = ".json";
  if (name_or_file.size() > ext.size() &&
      name_or_file.compare(name_or_file.size() - ext.size(), ext.size(), ext) == 0) {
    std::ifstream f(name_or_file);
    if (!f)
      return Status::Failure("simulate: cannot read --preset file " + name_or_file +
                             " (check the path)");
    std::stringstream ss;
    ss << f.rdbuf();
    return ParsePresetJson(ss.str(), name_or_file);
  }
  for (const auto& p : BuiltInPresets())
    if (p.name == name_or_file) return p;
  std::string names;
  for (const auto& n : PresetNames()) names += (names.empty() ? "" : ", ") + n;
  return Status::Failure("simulate: unknown --preset '" + name_or_file + "' (use one of: " + names +
                         ", or a FILE.json)");
}

std::string PresetToJson(const ScenePreset& p) {
  nlohmann::ordered_json j;
  j["name"] = p.name;
  j["size_m"] = p.size_m;
  j["views"] = p.views;
  j["terrain_slope"] = p.terrain_slope;
  j["undulation_m"] = p.undulation_m;
  j["midrise_fraction"] = p.midrise_fraction;
  j["tower_fraction"] = p.tower_fraction;
  return j.dump(2) + "\n";
}

Status SimulationOptions::Validate() const {
  Result<ScenePreset> p = ResolvePreset(preset);
  if (!p.ok()) return p.status();
  if (out_dir.empty()) return Status::Failure("simulate: --out DIR is required");
  if (views < 0 || views > 99)
    return Status::Failure("simulate: --views must be between 1 and 99 (got " +
                           std::to_string(views) + ")");
  if (size_m < 0 || (size_m > 0 && size_m < 20) || size_m > 50000)
    return Status::Failure("simulate: --size-m must be between 20 and 50000 metres (got " +
                           fmt::format("{}", size_m) + ")");
  if (!(gsd >= 0.1 && gsd <= 5.0))
    return Status::Failure("simulate: --gsd must be between 0.1 and 5 metres (got " +
                           fmt::format("{}", gsd) + ")");
  if (threads < 0) return Status::Failure("simulate: --threads must be >= 0 (0 = all cores)");
  if (supersampling < 1 || supersampling > 4)
    return Status::Failure("simulate: supersampling must be 1 to 4 samples per pixel axis");
  if (tile_size < 256 || tile_size % 256 != 0)
    return Status::Failure("simulate: tile size must be a multiple of 256 pixels");
  return Status::Ok();
}

namespace {

// The terrain and city parameters (`utm`: the plan's CRS) (drawn from the seed's surface stream),
// the scene centre, the truth grid around it and the height bounds of everything a view can see.
void PlanSurface(const UtmTransform& utm, ScenePlan* plan) {
  const SimulationOptions& o = plan->options;
  const ScenePreset& pd = plan->preset;
  Eigen::Vector2d c = utm.ToUtm(kLon, kLat);
  c = (c / 100.0).array().round() * 100.0;

  Rng rng{o.seed, 0x5CE7E};
  SurfaceParams& sp = plan->surface;
  sp.seed = o.seed;
  sp.origin_e = c.x();
  sp.origin_n = c.y();
  sp.base_height = 290.0 + rng.U(0, 40);
  const double slope_dir = rng.U(0, 2 * M_PI);
  sp.slope_e = pd.terrain_slope * std::cos(slope_dir);
  sp.slope_n = pd.terrain_slope * std::sin(slope_dir);
  sp.undulation = pd.undulation_m;
  sp.grid_angle_deg = rng.U(5, 35);
  sp.pitch_u = rng.U(95, 125);
  sp.pitch_v = rng.U(75, 95);
  sp.street_width = rng.U(12, 16);
  sp.midrise_fraction = pd.midrise_fraction;
  sp.tower_fraction = pd.tower_fraction;

  const Eigen::Vector2d ll = utm.ToLonLat(sp.origin_e, sp.origin_n);
  plan->centre = {ll.x(), ll.y(), sp.base_height};
  plan->truth_res = 0.5;
  plan->truth_width = plan->truth_height = std::llround(o.size_m / plan->truth_res);
  plan->truth_x_min = sp.origin_e - 0.5 * static_cast<double>(plan->truth_width) * plan->truth_res;
  plan->truth_y_max = sp.origin_n + 0.5 * static_cast<double>(plan->truth_height) * plan->truth_res;

  // Height bounds anywhere a view can see (the truth square plus what oblique rays and shadows
  // reach), from the analytic bounds of the terrain.
  const double reach = 0.5 * o.size_m * std::sqrt(2.0) + 400.0;
  const double relief = (std::abs(sp.slope_e) + std::abs(sp.slope_n)) * reach + sp.undulation;
  plan->h_min = sp.base_height - relief - 0.5;
  plan->h_max = sp.base_height + relief + sp.MaxObjectHeight() + 0.5;
  plan->rpc_h_min = std::floor(plan->h_min - 10.0);
  plan->rpc_h_max = std::ceil(plan->h_max + 10.0);
}

// Per view: off-nadir angle at the satellite, azimuth and zenith of the line of sight at the
// scene centre (degrees), orbit altitude (metres).
struct ViewAngles {
  std::vector<double> off, az, zen, alt;
};

// Off-nadir 5-35 degrees at varied azimuths, redrawn until the pairwise intersection angles span
// a few degrees to over 40 (when there are 3 or more views).
ViewAngles DrawViewAngles(uint64_t seed, int k_views) {
  ViewAngles g{std::vector<double>(k_views), std::vector<double>(k_views),
               std::vector<double>(k_views), std::vector<double>(k_views)};
  Rng grng{seed, 0x6E0};
  for (int attempt = 0; attempt < 100000; ++attempt) {
    for (int i = 0; i < k_views; ++i) {
      g.alt[i] = grng.U() < 0.6 ? 617000.0 : 770000.0;  // WorldView-3 / WorldView-2 orbits
      g.off[i] = grng.U(5, 35);
      g.az[i] = grng.U(0, 360);
      g.zen[i] =
          std::asin(std::sin(g.off[i] * kDeg) * (kEarthRadius + g.alt[i]) / kEarthRadius) / kDeg;
    }
    double lo = 180, hi = 0;
    for (int i = 0; i < k_views; ++i)
      for (int j = i + 1; j < k_views; ++j) {
        const double a =
            std::acos(std::clamp(LineOfSight(g.zen[i], g.az[i]).dot(LineOfSight(g.zen[j], g.az[j])),
                                 -1.0, 1.0)) /
            kDeg;
        lo = std::min(lo, a);
        hi = std::max(hi, a);
      }
    if (k_views < 3 || (lo < 8.0 && hi > 40.0)) break;
  }
  return g;
}

// Where the acquisition dates are up to: the day of the last new pass (days since 1970), the
// last acquisition time (unix seconds) and the number of distinct dates so far.
struct DateWalk {
  double day = static_cast<double>(DaysFromCivil(2015, 1, 10));
  double prev_time = 0;
  int date_index = 0;
};

// Date, season and sun of view i. Dates: roughly monthly over about two years; one in four
// shares the previous pass (same-orbit stereo, a minute apart).
void PlanDate(int i, const Geodetic& centre, Rng& drng, DateWalk* walk, ViewPlan* vp) {
  if (i > 0 && drng.U() < 0.25) {
    vp->unix_time = walk->prev_time + drng.U(40, 120);
  } else {
    if (i > 0) walk->day += std::floor(drng.U(8, 75));
    vp->unix_time = walk->day * 86400.0 + (18.58 + drng.U(-0.25, 0.25)) * 3600.0;
    if (i > 0) ++walk->date_index;
  }
  walk->prev_time = vp->unix_time;
  const int doy = DayOfYear(vp->unix_time);
  vp->date.date_index = walk->date_index;
  vp->date.leaf_on = 0.5 - 0.5 * std::cos(2 * M_PI * (doy - 20) / 365.0);
  vp->date.grass_green = 0.5 + 0.5 * std::cos(2 * M_PI * (doy - 60) / 365.0);
  const Eigen::Vector2d sun = SunAzimuthElevation(vp->unix_time, centre.lon, centre.lat);
  vp->sun_azimuth_deg = sun.x();
  vp->sun_elevation_deg = sun.y();
}

// The rigorous camera of view i (vp->scan_azimuth_deg set): satellite on the line of sight
// through the scene centre, image rows along the scan; and the view's angles.
void PlaceCamera(const SimulationOptions& o, const LocalFrame& frame, const ViewAngles& g, int i,
                 ViewPlan* vp) {
  vp->off_nadir_deg = g.off[i];
  vp->zenith_deg = g.zen[i];
  vp->sat_azimuth_deg = g.az[i];
  vp->sat_elevation_deg = 90.0 - g.zen[i];
  vp->altitude_m = g.alt[i];
  const Eigen::Vector3d u = LineOfSight(g.zen[i], g.az[i]);
  const double cz = std::cos(g.zen[i] * kDeg), R = kEarthRadius, H = g.alt[i];
  const double rho = -R * cz + std::sqrt(R * R * cz * cz + 2 * R * H + H * H);
  PushbroomCamera& cam = vp->camera;
  cam.frame = frame;
  const Eigen::Vector3d zc = -u;
  const double hd = vp->scan_azimuth_deg * kDeg;
  const Eigen::Vector3d vdir(std::sin(hd), std::cos(hd), 0.0);
  const Eigen::Vector3d y = (vdir - vdir.dot(zc) * zc).normalized();
  const Eigen::Vector3d x = y.cross(zc);
  cam.r.col(0) = x;
  cam.r.col(1) = y;
  cam.r.col(2) = zc;
  cam.ifov = o.gsd / H;
  cam.v = vdir * (o.gsd * rho / H);
  cam.s0 = rho * u;
  cam.col_ref = 0;
  // Angles in the satellite frame: forward-looking in-track is positive.
  const Eigen::Vector2d gh(std::sin(g.az[i] * kDeg), std::cos(g.az[i] * kDeg));
  const Eigen::Vector2d th(std::sin(hd), std::cos(hd));
  const double s_off = std::sin(g.off[i] * kDeg), c_off = std::cos(g.off[i] * kDeg);
  vp->in_track_deg = std::atan2(-s_off * gh.dot(th), c_off) / kDeg;
  vp->cross_track_deg = std::atan2(s_off * (gh.x() * th.y() - gh.y() * th.x()), c_off) / kDeg;
}

// Image extent: everything the truth square (plus 10 m) projects to at any height; the camera's
// origin moved to the extent's first pixel.
void FrameImage(const ScenePlan& plan, const UtmTransform& utm, ViewPlan* vp) {
  PushbroomCamera& cam = vp->camera;
  const double size_m = plan.options.size_m;
  double cmin = 1e300, cmax = -1e300, rmin = 1e300, rmax = -1e300;
  const double m = 10.0;
  for (int cx = 0; cx < 2; ++cx)
    for (int cy = 0; cy < 2; ++cy)
      for (double hh : {plan.h_min, plan.h_max}) {
        const double e = plan.truth_x_min - m + cx * (size_m + 2 * m);
        const double nn = plan.truth_y_max + m - cy * (size_m + 2 * m);
        const Eigen::Vector2d gll = utm.ToLonLat(e, nn);
        const Eigen::Vector2d p = cam.Project({gll.x(), gll.y(), hh});
        cmin = std::min(cmin, p.x());
        cmax = std::max(cmax, p.x());
        rmin = std::min(rmin, p.y());
        rmax = std::max(rmax, p.y());
      }
  const double c0 = std::floor(cmin), r0 = std::floor(rmin);
  cam.col_ref -= c0;
  cam.s0 += cam.v * r0;
  vp->width = static_cast<int64_t>(std::ceil(cmax) - c0);
  vp->height = static_cast<int64_t>(std::ceil(rmax) - r0);
}

// Vendor-style terrain-independent RPC fit on a 21 x 21 x 7 grid over the image and the height
// range, checked on an offset 20 x 20 x 6 grid.
Status FitViewRpc(const ScenePlan& plan, ViewPlan* vp) {
  const PushbroomCamera& cam = vp->camera;
  std::vector<Eigen::Vector3d> ground;
  std::vector<Eigen::Vector2d> pixels;
  const double w = static_cast<double>(vp->width), hgt = static_cast<double>(vp->height);
  for (int iy = 0; iy <= 20; ++iy)
    for (int ix = 0; ix <= 20; ++ix)
      for (int ih = 0; ih <= 6; ++ih) {
        const double hh = plan.rpc_h_min + (plan.rpc_h_max - plan.rpc_h_min) * ih / 6.0;
        const Geodetic g = cam.LocalizeAtHeight(w * ix / 20.0, hgt * iy / 20.0, hh);
        ground.emplace_back(g.lon, g.lat, g.h);
        pixels.push_back(cam.Project(g));
      }
  Result<core::RpcFitResult> fit = core::FitRpc(ground, pixels);
  if (!fit.ok()) return Status::Failure("simulate: " + vp->name + ": " + fit.message());
  vp->rpc_true = fit->coefficients;
  vp->fit_rms_px = fit->rms_px;
  vp->fit_max_px = fit->max_px;
  const core::RpcCamera rpc_cam(vp->rpc_true, vp->name);
  double sum2 = 0;
  int count = 0;
  for (int iy = 0; iy < 20; ++iy)
    for (int ix = 0; ix < 20; ++ix)
      for (int ih = 0; ih < 6; ++ih) {
        const double hh = plan.rpc_h_min + (plan.rpc_h_max - plan.rpc_h_min) * (ih + 0.5) / 6.0;
        const Geodetic g = cam.LocalizeAtHeight(w * (ix + 0.5) / 20.0, hgt * (iy + 0.5) / 20.0, hh);
        const double err = (rpc_cam.Project(g.lon, g.lat, g.h) - cam.Project(g)).norm();
        sum2 += err * err;
        vp->check_max_px = std::max(vp->check_max_px, err);
        ++count;
      }
  vp->check_rms_px = std::sqrt(sum2 / count);
  return Status::Ok();
}

// Pointing bias of a few pixels, folded into the delivered RPC as real vendors' are.
void FoldPointingBias(Rng& drng, ViewPlan* vp) {
  const double mag = drng.U(1.5, 4.5), dir = drng.U(0, 2 * M_PI);
  vp->bias_col = mag * std::cos(dir);
  vp->bias_row = mag * std::sin(dir);
  core::RpcCamera biased(vp->rpc_true, vp->name);
  biased.set_correction(core::ImageCorrection::Shift(vp->bias_col, vp->bias_row));
  vp->rpc_written = biased.CorrectedCoefficients();
}

// Gain, dark level, haze and blur of one acquisition.
Radiometry DrawRadiometry(Rng& drng) {
  Radiometry rad;
  rad.gain = drng.U(1500, 2000);
  rad.dark = 40 + std::floor(drng.U(-5, 6));
  rad.hazy = drng.U() < 0.3;
  rad.transmittance = rad.hazy ? drng.U(0.55, 0.8) : drng.U(0.92, 1.0);
  rad.path = rad.hazy ? drng.U(0.04, 0.09) : drng.U(0.005, 0.02);
  rad.sky = rad.hazy ? 0.3 : 0.18;
  rad.psf_sigma_px = drng.U(0.45, 0.6);
  return rad;
}

// View i: date, camera, extent, RPC fit, bias and radiometry. `drng` is the scene's date stream,
// drawn from in this order for every view.
Result<ViewPlan> PlanView(const ScenePlan& plan, const ViewAngles& g, int i,
                          const UtmTransform& utm, const LocalFrame& frame, Rng& drng,
                          DateWalk* walk) {
  ViewPlan vp;
  char name[16];
  std::snprintf(name, sizeof(name), "img_%02d", i + 1);
  vp.name = name;
  PlanDate(i, plan.centre, drng, walk, &vp);
  vp.scan_azimuth_deg = 192.0 + drng.U(-10, 10);  // descending sun-synchronous pass
  PlaceCamera(plan.options, frame, g, i, &vp);
  FrameImage(plan, utm, &vp);
  if (Status st = FitViewRpc(plan, &vp); !st.ok()) return st;
  FoldPointingBias(drng, &vp);
  vp.radiometry = DrawRadiometry(drng);
  return vp;
}

// Pairwise angles between the views' lines of sight at the scene centre, and their range.
void IntersectionAngles(ScenePlan* plan) {
  const int k_views = static_cast<int>(plan->views.size());
  auto dir = [&](const ViewPlan& vp) {
    const Eigen::Vector2d p = vp.camera.Project(plan->centre);
    Eigen::Vector3d oo, d;
    vp.camera.Ray(p.x(), p.y(), oo, d);
    return Eigen::Vector3d(-d);
  };
  plan->intersection_deg = Eigen::MatrixXd::Zero(k_views, k_views);
  plan->min_intersection_deg = 180;
  plan->max_intersection_deg = 0;
  for (int i = 0; i < k_views; ++i)
    for (int j = 0; j < k_views; ++j) {
      const double a =
          std::acos(std::clamp(dir(plan->views[i]).dot(dir(plan->views[j])), -1.0, 1.0)) / kDeg;
      plan->intersection_deg(i, j) = a;
      if (i < j) {
        plan->min_intersection_deg = std::min(plan->min_intersection_deg, a);
        plan->max_intersection_deg = std::max(plan->max_intersection_deg, a);
      }
    }
  if (k_views < 2) plan->min_intersection_deg = plan->max_intersection_deg = 0;
}

// Sample LiDAR patch: the corner (of four) with the most roof pixels.
void ChooseSampleWindow(ScenePlan* plan) {
  const double side = std::clamp(0.25 * plan->options.size_m, 40.0, 200.0);
  const int64_t np = std::min<int64_t>(plan->truth_width, std::llround(side / plan->truth_res));
  SurfaceEvaluator ev(plan->surface);
  int64_t best = -1;
  for (int corner = 0; corner < 4; ++corner) {
    const int64_t x0 = (corner % 2) ? plan->truth_width - np : 0;
    const int64_t y0 = (corner / 2) ? plan->truth_height - np : 0;
    int64_t roofs = 0;
    for (int64_t j = 0; j < np; j += 2)
      for (int64_t i = 0; i < np; i += 2) {
        const double e = plan->truth_x_min + (static_cast<double>(x0 + i) + 0.5) * plan->truth_res;
        const double nn = plan->truth_y_max - (static_cast<double>(y0 + j) + 0.5) * plan->truth_res;
        const Material mat = ev.Sample(e, nn, DateState{}).material;
        roofs += mat == Material::kFlatRoof || mat == Material::kGableRoof ||
                 mat == Material::kParapet || mat == Material::kRoofUnit;
      }
    if (roofs > best) {
      best = roofs;
      plan->sample_window = {x0, y0, np, np};
    }
  }
}

}  // namespace

Result<ScenePlan> PlanScene(const SimulationOptions& options) {
  Status st = options.Validate();
  if (!st.ok()) return st;
  ScenePlan plan;
  plan.preset = *ResolvePreset(options.preset);
  plan.options = options;
  if (plan.options.views == 0) plan.options.views = plan.preset.views;
  if (plan.options.size_m == 0) plan.options.size_m = plan.preset.size_m;
  const UtmTransform utm(plan.epsg);
  PlanSurface(utm, &plan);

  const ViewAngles angles = DrawViewAngles(plan.options.seed, plan.options.views);
  const LocalFrame frame(plan.centre);
  Rng drng{plan.options.seed, 0xDA7E};
  DateWalk walk;
  for (int i = 0; i < plan.options.views; ++i) {
    Result<ViewPlan> vp = PlanView(plan, angles, i, utm, frame, drng, &walk);
    if (!vp.ok()) return vp.status();
    plan.views.push_back(std::move(*vp));
  }
  IntersectionAngles(&plan);
  ChooseSampleWindow(&plan);
  return plan;
}

core::Raster<float> RenderTruthWindow(const ScenePlan& plan, const core::Window& window) {
  core::Raster<float> out(window);
  SurfaceEvaluator ev(plan.surface);
  for (int64_t j = 0; j < window.height; ++j)
    for (int64_t i = 0; i < window.width; ++i) {
      const double e =
          plan.truth_x_min + (static_cast<double>(window.x0 + i) + 0.5) * plan.truth_res;
      const double n =
          plan.truth_y_max - (static_cast<double>(window.y0 + j) + 0.5) * plan.truth_res;
      out(i, j) = ev.Height(e, n);
    }
  return out;
}

namespace {

// Exact rays at the nodes of a global kNodeStep-pixel grid covering a window, traced between two
// heights; bilinear in between (the pixel -> ground map at fixed height is smooth to < 1e-4 px
// over a node cell).
struct RayNodes {
  explicit RayNodes(const core::Window& wr)
      : nc0(FloorDiv(wr.x0, kNodeStep)),
        nr0(FloorDiv(wr.y0, kNodeStep)),
        ncols(FloorDiv(wr.x1() + kNodeStep - 1, kNodeStep) + 1 - nc0 + 1),
        nrows(FloorDiv(wr.y1() + kNodeStep - 1, kNodeStep) + 1 - nr0 + 1),
        te(static_cast<size_t>(ncols * nrows)),
        tn(te.size()),
        be(te.size()),
        bn(te.size()) {}

  // Traces every node at h_top and h_bot into UTM and sets the bounds.
  void Trace(const PushbroomCamera& cam, const UtmTransform& utm, double h_top, double h_bot) {
    const size_t nn = te.size();
    for (int64_t j = 0; j < nrows; ++j)
      for (int64_t i = 0; i < ncols; ++i) {
        const double c = static_cast<double>((nc0 + i) * kNodeStep);
        const double r = static_cast<double>((nr0 + j) * kNodeStep);
        const Geodetic gt = cam.LocalizeAtHeight(c, r, h_top);
        const Geodetic gb = cam.LocalizeAtHeight(c, r, h_bot);
        const size_t k = static_cast<size_t>(j * ncols + i);
        te[k] = gt.lon;
        tn[k] = gt.lat;
        be[k] = gb.lon;
        bn[k] = gb.lat;
      }
    utm.ToUtm(te.data(), tn.data(), nn);
    utm.ToUtm(be.data(), bn.data(), nn);
    emin = nmin = 1e300;
    emax = nmax = -1e300;
    for (size_t k = 0; k < nn; ++k) {
      emin = std::min({emin, te[k], be[k]});
      emax = std::max({emax, te[k], be[k]});
      nmin = std::min({nmin, tn[k], bn[k]});
      nmax = std::max({nmax, tn[k], bn[k]});
    }
  }

  // The longest ground track between the two heights, metres.
  double LongestTrack() const {
    double track = 0;
    for (size_t k = 0; k < te.size(); ++k)
      track = std::max(track, std::hypot(be[k] - te[k], bn[k] - tn[k]));
    return track;
  }

  const int64_t nc0, nr0, ncols, nrows;
  std::vector<double> te, tn, be, bn;  // UTM east, north at h_top (t) and h_bot (b)
  double emin = 1e300, emax = -1e300, nmin = 1e300, nmax = -1e300;  // their bounds
};

// Tightens [h_bot, h_top] to the terrain under the nodes' footprint (sampled every 8 m; it is
// smooth at that scale) plus the tallest object; true when it changed them.
bool TightenHeights(const ScenePlan& plan, const RayNodes& nodes, double& h_bot, double& h_top) {
  SurfaceEvaluator ev(plan.surface);
  double tmin = 1e300, tmax = -1e300;
  const double pad = 60.0;  // buildings stand on the terrain at their centre, metres
  for (double n = nodes.nmin - pad; n <= nodes.nmax + pad + 8.0; n += 8.0)
    for (double e = nodes.emin - pad; e <= nodes.emax + pad + 8.0; e += 8.0) {
      const double t = ev.Terrain(e, n);
      tmin = std::min(tmin, t);
      tmax = std::max(tmax, t);
    }
  const double lo = tmin - 0.5, hi = tmax + plan.surface.MaxObjectHeight() + 0.5;
  if (!(lo > h_bot || hi < h_top)) return false;
  h_bot = std::max(h_bot, lo);
  h_top = std::min(h_top, hi);
  return true;
}

// The supersampled radiance of every pixel of `wr`: each sample's ray (bilinear between the
// nodes) walked down the ground tile's pyramid from `level` to its first hit.
void RenderLuminance(const ScenePlan& plan, const ViewPlan& vp, const GroundTile& g,
                     const RayNodes& nodes, double h_top, double h_bot, int level,
                     const core::Window& wr, std::vector<float>& lum) {
  const int ss = plan.options.supersampling;
  const double r = g.r;
  const int64_t nc0 = nodes.nc0, nr0 = nodes.nr0, ncols = nodes.ncols;
  const std::vector<double>&te = nodes.te, &tn = nodes.tn, &be = nodes.be, &bn = nodes.bn;
  lum.resize(static_cast<size_t>(wr.area()));
  for (int64_t y = 0; y < wr.height; ++y)
    for (int64_t x = 0; x < wr.width; ++x) {
      double acc = 0;
      for (int sy_i = 0; sy_i < ss; ++sy_i)
        for (int sx_i = 0; sx_i < ss; ++sx_i) {
          const double pc = static_cast<double>(wr.x0 + x) + (sx_i + 0.5) / ss;
          const double pr = static_cast<double>(wr.y0 + y) + (sy_i + 0.5) / ss;
          const double fx = pc / kNodeStep - static_cast<double>(nc0);
          const double fy = pr / kNodeStep - static_cast<double>(nr0);
          const auto i = static_cast<int64_t>(std::floor(fx)),
                     j = static_cast<int64_t>(std::floor(fy));
          const double ax = fx - static_cast<double>(i), ay = fy - static_cast<double>(j);
          const size_t k = static_cast<size_t>(j * ncols + i);
          auto lerp = [&](const std::vector<double>& a) {
            const double v0 = a[k] + (a[k + 1] - a[k]) * ax;
            const double v1 = a[k + ncols] + (a[k + ncols + 1] - a[k + ncols]) * ax;
            return v0 + (v1 - v0) * ay;
          };
          const double e0 = lerp(te), n0 = lerp(tn), e1 = lerp(be), n1 = lerp(bn);
          const double de = e1 - e0, dn = n1 - n0, dh = h_bot - h_top;
          double hit_t = 1;
          if (!g.FirstHit((e0 - g.x0) / r, (n0 - g.y0) / r, h_top, de / r, dn / r, dh, 0.0, 1.0,
                          level, &hit_t))
            hit_t = 1;
          const double e = e0 + hit_t * de, n = n0 + hit_t * dn, hh = h_top + hit_t * dh;
          const double gx = (g.H(e + r, n) - g.H(e - r, n)) / (2 * r);
          const double gy = (g.H(e, n + r) - g.H(e, n - r)) / (2 * r);
          if (gx * gx + gy * gy > 9.0)
            acc += FacadeRadiance(plan, vp, g, e, n, hh, gx, gy);
          else
            acc += g.Bilinear(g.rad, e, n);
        }
      lum[static_cast<size_t>(y * wr.width + x)] = static_cast<float>(acc / (ss * ss));
    }
}

// The normalised separable Gaussian PSF of the view, taps -kHalo .. kHalo.
std::array<double, 2 * kHalo + 1> PsfKernel(const Radiometry& rad) {
  std::array<double, 2 * kHalo + 1> kernel;
  double ksum = 0;
  for (int d = -kHalo; d <= kHalo; ++d) {
    kernel[d + kHalo] = std::exp(-0.5 * d * d / (rad.psf_sigma_px * rad.psf_sigma_px));
    ksum += kernel[d + kHalo];
  }
  for (double& kv : kernel) kv /= ksum;
  return kernel;
}

// The sensor on the luminance of `window` expanded by kHalo: haze, the PSF (separable), shot +
// read noise (hashed per pixel: the same in any tiling), 11-bit quantisation.
core::Raster<uint16_t> Expose(const ScenePlan& plan, int view, const std::vector<float>& lum,
                              const core::Window& window) {
  const Radiometry& rad = plan.views.at(static_cast<size_t>(view)).radiometry;
  const core::Window wr = window.Expanded(kHalo);
  const std::array<double, 2 * kHalo + 1> kernel = PsfKernel(rad);
  static thread_local std::vector<double> hpass;
  hpass.resize(static_cast<size_t>(window.width * wr.height));
  for (int64_t y = 0; y < wr.height; ++y)
    for (int64_t x = 0; x < window.width; ++x) {
      double s = 0;
      for (int d = -kHalo; d <= kHalo; ++d)
        s += kernel[d + kHalo] * lum[static_cast<size_t>(y * wr.width + x + kHalo + d)];
      hpass[static_cast<size_t>(y * window.width + x)] = s;
    }
  core::Raster<uint16_t> out(window);
  const uint64_t noise_seed = Hash64(plan.surface.seed, 0x401CE, static_cast<uint64_t>(view));
  for (int64_t y = 0; y < window.height; ++y)
    for (int64_t x = 0; x < window.width; ++x) {
      double s = 0;
      for (int d = -kHalo; d <= kHalo; ++d)
        s += kernel[d + kHalo] * hpass[static_cast<size_t>((y + kHalo + d) * window.width + x)];
      const double signal = rad.gain * (rad.transmittance * s + rad.path);
      const double sigma = std::sqrt(rad.read_noise_dn * rad.read_noise_dn + rad.shot * signal);
      const uint64_t hsh = Hash64(noise_seed, static_cast<uint64_t>(window.x0 + x),
                                  static_cast<uint64_t>(window.y0 + y));
      const double u1 = std::max(Unit(hsh), 1e-12), u2 = Unit(Hash64(hsh));
      const double gauss = std::sqrt(-2.0 * std::log(u1)) * std::cos(2 * M_PI * u2);
      const double dn_value = rad.dark + signal + sigma * gauss;
      out(x, y) = static_cast<uint16_t>(std::clamp<long>(std::lround(dn_value), 0, kMaxDn));
    }
  return out;
}

}  // namespace

core::Raster<uint16_t> RenderViewWindow(const ScenePlan& plan, int view,
                                        const core::Window& window) {
  const ViewPlan& vp = plan.views.at(static_cast<size_t>(view));
  const core::Window wr = window.Expanded(kHalo);
  // Rays are traced between two heights bounding the surface under this tile: first the
  // scene-wide bounds give the footprint, then the terrain over that footprint tightens them.
  double h_top = plan.h_max + 0.5, h_bot = plan.h_min - 0.5;
  RayNodes nodes(wr);
  const UtmTransform utm(plan.epsg);
  nodes.Trace(vp.camera, utm, h_top, h_bot);
  if (TightenHeights(plan, nodes, h_bot, h_top)) nodes.Trace(vp.camera, utm, h_top, h_bot);
  // Shadow rays leave the footprint toward the sun until they clear the highest point.
  const double saz = vp.sun_azimuth_deg * kDeg;
  const double reach = (h_top - h_bot) / std::tan(vp.sun_elevation_deg * kDeg) + 2.0;
  const double sx = std::sin(saz) * reach, sy = std::cos(saz) * reach;
  static thread_local GroundTile g;
  const double emin = nodes.emin, emax = nodes.emax, nmin = nodes.nmin, nmax = nodes.nmax;
  BuildGroundTile(plan, vp, emin - 2 + std::min(0.0, sx), emax + 2 + std::max(0.0, sx),
                  nmin - 2 + std::min(0.0, sy), nmax + 2 + std::max(0.0, sy), emin - 2, emax + 2,
                  nmin - 2, nmax + 2, g);
  // Rays start the pyramid walk where one cell spans the longest ground track of the tile.
  const int level = 1 + static_cast<int>(std::ceil(std::log2(1.0 + nodes.LongestTrack() / g.r)));
  static thread_local std::vector<float> lum;
  RenderLuminance(plan, vp, g, nodes, h_top, h_bot, level, wr, lum);
  return Expose(plan, view, lum, window);
}

// ---------------------------------------------------------------------------------------------
// Writers.
namespace {

// A tiled GeoTIFF written block by block (GDALRasterBand::WriteBlock goes straight to the file,
// so memory stays flat), under a temporary name renamed when complete, with its sidecars.
class TiffStream {
 public:
  TiffStream(std::string path, int64_t width, int64_t height, GDALDataType type, int block,
             const std::map<std::string, std::string>& creation)
      : path_(std::move(path)), width_(width), height_(height), type_(type), block_(block) {
    core::InitGdal();
    const std::filesystem::path p(path_);
    tmp_ = (p.parent_path() / (p.stem().string() + ".partial" + p.extension().string())).string();
    CPLStringList co;
    co.SetNameValue("TILED", "YES");
    co.SetNameValue("BLOCKXSIZE", std::to_string(block).c_str());
    co.SetNameValue("BLOCKYSIZE", std::to_string(block).c_str());
    co.SetNameValue("BIGTIFF", "IF_SAFER");
    for (const auto& [k, v] : creation) co.SetNameValue(k.c_str(), v.c_str());
    GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
    ds_ = drv->Create(tmp_.c_str(), static_cast<int>(width), static_cast<int>(height), 1, type,
                      co.List());
    if (!ds_)
      throw core::Error(path_ + ": cannot create (" + std::string(CPLGetLastErrorMsg()) +
                        "); check that the --out folder is writable and has space");
  }
  ~TiffStream() {
    if (ds_) {
      GDALClose(ds_);
      std::error_code ec;
      std::filesystem::remove(tmp_, ec);
    }
  }
  GDALDataset* ds() { return ds_; }

  // Writes the blocks of `window` (aligned to the block grid) from a row-major buffer.
  template <typename T>
  void Write(const core::Window& window, const T* data) {
    const int64_t bs = block_;
    std::vector<T> buf(static_cast<size_t>(bs * bs));
    GDALRasterBand* band = ds_->GetRasterBand(1);
    for (int64_t by = window.y0; by < window.y1(); by += bs)
      for (int64_t bx = window.x0; bx < window.x1(); bx += bs) {
        std::fill(buf.begin(), buf.end(), T{});
        const int64_t w = std::min(bs, std::min(window.x1(), width_) - bx);
        const int64_t h = std::min(bs, std::min(window.y1(), height_) - by);
        for (int64_t y = 0; y < h; ++y)
          std::copy_n(data + (by - window.y0 + y) * window.width + (bx - window.x0), w,
                      buf.data() + y * bs);
        if (band->WriteBlock(static_cast<int>(bx / bs), static_cast<int>(by / bs), buf.data()) !=
            CE_None)
          throw core::Error(path_ + ": write failed (" + std::string(CPLGetLastErrorMsg()) + ")");
      }
  }

  // Closes and renames the file and its .RPB sidecar into place.
  void Commit() {
    core::Status closed = core::CloseWritten(ds_, path_);
    ds_ = nullptr;
    if (!closed.ok()) {
      std::error_code ec;
      std::filesystem::remove(tmp_, ec);
      throw core::Error(closed.message());
    }
    core::CommitFile(tmp_, path_).ThrowIfError();
    const std::filesystem::path t(tmp_), p(path_);
    for (const char* ext : {".RPB", ".rpb"}) {
      const std::filesystem::path side = t.parent_path() / (t.stem().string() + ext);
      std::error_code ec;
      if (std::filesystem::exists(side, ec))
        std::filesystem::rename(side, p.parent_path() / (p.stem().string() + ".RPB"), ec);
    }
  }

 private:
  std::string path_, tmp_;
  int64_t width_, height_;
  GDALDataType type_;
  int block_;
  GDALDataset* ds_ = nullptr;
};

std::string Quoted(const std::string& s) { return "\"" + s + "\""; }

// DigitalGlobe .IMD (the keys GDAL's DigitalGlobe metadata reader exposes in the "IMD" domain).
void WriteImd(const std::string& path, const ScenePlan& plan, const ViewPlan& vp) {
  std::ostringstream f;
  const bool wv3 = vp.altitude_m < 700000;
  const Eigen::Vector2d corners[4] = {
      {0, 0},
      {static_cast<double>(vp.width), 0},
      {static_cast<double>(vp.width), static_cast<double>(vp.height)},
      {0, static_cast<double>(vp.height)}};
  const char* names[4] = {"UL", "UR", "LR", "LL"};
  f << "version = \"28.4\";\n";
  f << "generationTime = " << IsoTime(vp.unix_time + 3 * 86400.0) << ";\n";
  f << "productOrderId = \"SAT2DSM_SIM_" << plan.options.seed << "_" << vp.name << "\";\n";
  f << "productCatalogId = \"SIM" << vp.name << "\";\n";
  f << "imageDescriptor = \"Basic1B\";\n";
  f << "bandId = \"P\";\n";
  f << "panSharpenAlgorithm = \"None\";\n";
  f << "numRows = " << vp.height << ";\n";
  f << "numColumns = " << vp.width << ";\n";
  f << "productLevel = \"LV1B\";\n";
  f << "productType = \"Basic\";\n";
  f << "numberOfLooks = 1;\n";
  f << "radiometricLevel = \"Corrected\";\n";
  f << "bitsPerPixel = 16;\n";
  f << "compressionType = \"None\";\n";
  f << "BEGIN_GROUP = BAND_P\n";
  for (int i = 0; i < 4; ++i) {
    const Geodetic g = vp.camera.LocalizeAtHeight(corners[i].x(), corners[i].y(), plan.centre.h);
    f << fmt::format("\t{}Lon = {:.8f};\n\t{}Lat = {:.8f};\n\t{}HAE = {:.2f};\n", names[i], g.lon,
                     names[i], g.lat, names[i], plan.centre.h);
  }
  f << fmt::format("\tabsCalFactor = {:.6e};\n", 1.0 / vp.radiometry.gain);
  f << "\teffectiveBandwidth = 2.846000e-01;\n";
  f << "\tTDILevel = 32;\n";
  f << "END_GROUP = BAND_P\n";
  f << "outputFormat = \"GeoTIFF\";\n";
  f << "BEGIN_GROUP = IMAGE_1\n";
  f << "\tsatId = " << Quoted(wv3 ? "WV03" : "WV02") << ";\n";
  f << "\tmode = \"FullSwath\";\n";
  f << "\tscanDirection = \"Forward\";\n";
  f << "\tCatId = \"10400100SIM"
    << fmt::format("{:05d}", static_cast<int>(plan.options.seed % 100000)) << vp.name.substr(4)
    << "\";\n";
  f << "\tfirstLineTime = " << IsoTime(vp.unix_time) << ";\n";
  f << "\tavgLineRate = 20000.00;\n";
  f << "\texposureDuration = 0.00005000;\n";
  const double rho = (vp.camera.s0 + vp.camera.v * (0.5 * static_cast<double>(vp.height))).norm();
  f << fmt::format("\tmeanCollectedRowGSD = {:.3f};\n", vp.camera.v.norm());
  f << fmt::format("\tmeanCollectedColGSD = {:.3f};\n",
                   vp.camera.ifov * rho / std::cos(vp.zenith_deg * kDeg));
  f << fmt::format("\tmeanSunAz = {:.1f};\n", vp.sun_azimuth_deg);
  f << fmt::format("\tmeanSunEl = {:.1f};\n", vp.sun_elevation_deg);
  f << fmt::format("\tmeanSatAz = {:.1f};\n", vp.sat_azimuth_deg);
  f << fmt::format("\tmeanSatEl = {:.1f};\n", vp.sat_elevation_deg);
  f << fmt::format("\tmeanInTrackViewAngle = {:.1f};\n", vp.in_track_deg);
  f << fmt::format("\tmeanCrossTrackViewAngle = {:.1f};\n", vp.cross_track_deg);
  f << fmt::format("\tmeanOffNadirViewAngle = {:.1f};\n", vp.off_nadir_deg);
  f << fmt::format("\tcloudCover = {:.3f};\n", vp.radiometry.hazy ? 0.02 : 0.0);
  f << "\tresamplingKernel = \"NONE\";\n";
  f << "\tpositionKnowledgeSrc = \"R\";\n";
  f << "\tattitudeKnowledgeSrc = \"R\";\n";
  f << "END_GROUP = IMAGE_1\n";
  f << "END;\n";
  core::WriteFileAtomic(path, f.str()).ThrowIfError();
}

nlohmann::ordered_json RpcJson(const core::RpcCoefficients& c) {
  nlohmann::ordered_json j;
  j["line_off"] = c.line_off;
  j["samp_off"] = c.samp_off;
  j["lat_off"] = c.lat_off;
  j["lon_off"] = c.lon_off;
  j["height_off"] = c.height_off;
  j["line_scale"] = c.line_scale;
  j["samp_scale"] = c.samp_scale;
  j["lat_scale"] = c.lat_scale;
  j["lon_scale"] = c.lon_scale;
  j["height_scale"] = c.height_scale;
  j["line_num"] = c.line_num;
  j["line_den"] = c.line_den;
  j["samp_num"] = c.samp_num;
  j["samp_den"] = c.samp_den;
  return j;
}

nlohmann::ordered_json Vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

void WriteSceneJson(const std::string& path, const ScenePlan& plan) {
  using J = nlohmann::ordered_json;
  const SimulationOptions& o = plan.options;
  J j;
  j["generator"] = "sat2dsm simulate";
  j["preset"] = o.preset;
  j["preset_values"] = nlohmann::ordered_json::parse(PresetToJson(plan.preset));
  j["seed"] = o.seed;
  j["options"] = {{"views", o.views},
                  {"size_m", o.size_m},
                  {"gsd_m", o.gsd},
                  {"supersampling", o.supersampling},
                  {"tile_size_px", o.tile_size}};
  j["conventions"] = {
      {"pixel", "GDAL: (0,0) is the top-left corner of the first pixel"},
      {"heights", "metres above the WGS84 ellipsoid"},
      {"bias", "written RPC = true RPC + (bias_col, bias_row) pixels; subtract to get the truth"},
      {"angles", "degrees; azimuths clockwise from north"}};
  j["crs"] = {{"epsg", plan.epsg}, {"name", "WGS 84 / UTM zone 11N"}};
  j["centre"] = {{"lon", plan.centre.lon},
                 {"lat", plan.centre.lat},
                 {"h", plan.centre.h},
                 {"easting", plan.surface.origin_e},
                 {"northing", plan.surface.origin_n}};
  j["truth"] = {{"file", "truth_dsm.tif"},
                {"x_min", plan.truth_x_min},
                {"y_max", plan.truth_y_max},
                {"resolution_m", plan.truth_res},
                {"width", plan.truth_width},
                {"height", plan.truth_height},
                {"sample_file", "truth_sample.tif"},
                {"sample_window",
                 {{"x0", plan.sample_window.x0},
                  {"y0", plan.sample_window.y0},
                  {"width", plan.sample_window.width},
                  {"height", plan.sample_window.height}}}};
  const SurfaceParams& s = plan.surface;
  j["surface"] = {{"base_height_m", s.base_height},
                  {"slope_e", s.slope_e},
                  {"slope_n", s.slope_n},
                  {"undulation_m", s.undulation},
                  {"grid_angle_deg", s.grid_angle_deg},
                  {"pitch_u_m", s.pitch_u},
                  {"pitch_v_m", s.pitch_v},
                  {"street_width_m", s.street_width},
                  {"park_fraction", s.park_fraction},
                  {"parking_fraction", s.parking_fraction},
                  {"midrise_fraction", s.midrise_fraction},
                  {"tower_fraction", s.tower_fraction},
                  {"tower_height_m", {s.tower_min_height, s.tower_max_height}},
                  {"tree_density", s.tree_density},
                  {"h_min_m", plan.h_min},
                  {"h_max_m", plan.h_max}};
  j["rpc_fit"] = {{"grid", "21 x 21 image nodes x 7 heights; check grid 20 x 20 x 6 offset"},
                  {"height_range_m", {plan.rpc_h_min, plan.rpc_h_max}}};
  double worst_fit = 0, worst_check = 0;
  J views = J::array();
  for (const ViewPlan& vp : plan.views) {
    worst_fit = std::max(worst_fit, vp.fit_max_px);
    worst_check = std::max(worst_check, vp.check_max_px);
    const Radiometry& r = vp.radiometry;
    const PushbroomCamera& c = vp.camera;
    J v;
    v["name"] = vp.name;
    v["file"] = vp.name + ".tif";
    v["width"] = vp.width;
    v["height"] = vp.height;
    v["acquisition_time"] = IsoTime(vp.unix_time);
    v["unix_time"] = vp.unix_time;
    v["day_of_year"] = DayOfYear(vp.unix_time);
    v["date_index"] = vp.date.date_index;
    v["satellite"] = vp.altitude_m < 700000 ? "WV03" : "WV02";
    v["geometry"] = {
        {"off_nadir_deg", vp.off_nadir_deg},       {"zenith_deg", vp.zenith_deg},
        {"sat_azimuth_deg", vp.sat_azimuth_deg},   {"sat_elevation_deg", vp.sat_elevation_deg},
        {"in_track_deg", vp.in_track_deg},         {"cross_track_deg", vp.cross_track_deg},
        {"scan_azimuth_deg", vp.scan_azimuth_deg}, {"altitude_m", vp.altitude_m}};
    v["camera"] = {{"model", "linear pushbroom in the ENU frame at the scene centre"},
                   {"s0_enu_m", Vec(c.s0)},
                   {"v_enu_m_per_row", Vec(c.v)},
                   {"axis_x_enu", Vec(c.r.col(0))},
                   {"axis_y_enu", Vec(c.r.col(1))},
                   {"axis_z_enu", Vec(c.r.col(2))},
                   {"ifov_rad", c.ifov},
                   {"col_ref", c.col_ref}};
    v["sun"] = {{"azimuth_deg", vp.sun_azimuth_deg}, {"elevation_deg", vp.sun_elevation_deg}};
    v["season"] = {{"leaf_on", vp.date.leaf_on}, {"grass_green", vp.date.grass_green}};
    v["radiometry"] = {{"gain_dn", r.gain},
                       {"dark_dn", r.dark},
                       {"hazy", r.hazy},
                       {"transmittance", r.transmittance},
                       {"path_radiance", r.path},
                       {"sky_fraction", r.sky},
                       {"psf_sigma_px", r.psf_sigma_px},
                       {"read_noise_dn", r.read_noise_dn},
                       {"shot_noise_factor", r.shot},
                       {"bits", 11}};
    v["bias"] = {{"col_px", vp.bias_col}, {"row_px", vp.bias_row}};
    v["rpc_fit"] = {{"fit_rms_px", vp.fit_rms_px},
                    {"fit_max_px", vp.fit_max_px},
                    {"check_rms_px", vp.check_rms_px},
                    {"check_max_px", vp.check_max_px}};
    v["rpc_true"] = RpcJson(vp.rpc_true);
    v["rpc_written"] = RpcJson(vp.rpc_written);
    views.push_back(v);
  }
  j["rpc_fit"]["worst_fit_max_px"] = worst_fit;
  j["rpc_fit"]["worst_check_max_px"] = worst_check;
  j["views"] = views;
  J ang = J::array();
  for (int i = 0; i < plan.intersection_deg.rows(); ++i) {
    J row = J::array();
    for (int k = 0; k < plan.intersection_deg.cols(); ++k)
      row.push_back(plan.intersection_deg(i, k));
    ang.push_back(row);
  }
  j["intersection_angles_deg"] = {
      {"min", plan.min_intersection_deg}, {"max", plan.max_intersection_deg}, {"matrix", ang}};
  core::WriteFileAtomic(path, j.dump(2) + "\n").ThrowIfError();
}

struct Job {
  int target = 0;  // 0 = truth DSM, 1 + v = view v
  core::Window window;
  bool last = false;  // last tile of its target
};

struct JobResult {
  Job job;
  core::Raster<float> truth;
  core::Raster<uint16_t> image;
};

// The sample LiDAR patch is small: one piece, truth_sample.tif.
void WriteTruthSample(const ScenePlan& plan, const UtmTransform& utm) {
  core::GeoTiffOptions gopt;
  gopt.wkt = utm.wkt();
  const core::Window sw = plan.sample_window;
  gopt.transform = core::GeoTransform::NorthUp(
      plan.truth_x_min + static_cast<double>(sw.x0) * plan.truth_res,
      plan.truth_y_max - static_cast<double>(sw.y0) * plan.truth_res, plan.truth_res);
  core::Raster<float> sample = RenderTruthWindow(plan, sw);
  sample.set_origin(0, 0);
  core::WriteGeoTiff(plan.options.out_dir + "/truth_sample.tif", sample, gopt).ThrowIfError();
}

// Work list in file order: truth tiles, then each view's tiles.
std::vector<Job> SceneJobs(const ScenePlan& plan) {
  std::vector<Job> jobs;
  auto add_tiles = [&](int target, int64_t w, int64_t h, int64_t ts) {
    for (int64_t y = 0; y < h; y += ts)
      for (int64_t x = 0; x < w; x += ts)
        jobs.push_back({target, {x, y, std::min(ts, w - x), std::min(ts, h - y)}, false});
    jobs.back().last = true;
  };
  add_tiles(0, plan.truth_width, plan.truth_height, plan.options.tile_size);
  for (size_t v = 0; v < plan.views.size(); ++v)
    add_tiles(static_cast<int>(v + 1), plan.views[v].width, plan.views[v].height,
              plan.options.tile_size);
  return jobs;
}

// The job's pixels: a truth DSM tile or a view's image tile.
void RenderJob(const ScenePlan& plan, JobResult& r) {
  if (r.job.target == 0)
    r.truth = RenderTruthWindow(plan, r.job.window);
  else
    r.image = RenderViewWindow(plan, r.job.target - 1, r.job.window);
}

// The scene's files being written, tile by tile in file order: truth_dsm.tif and per view its
// image (RPCs in its .RPB) and, once complete, its .IMD.
class SceneFiles {
 public:
  SceneFiles(const ScenePlan& plan, const UtmTransform& utm)
      : plan_(plan), utm_(utm), streams_(plan.views.size() + 1) {}

  // Writes the job's pixels (opening its file at its first tile, committing it at its last).
  void Write(const JobResult& r) {
    auto& s = streams_[static_cast<size_t>(r.job.target)];
    if (!s) s = Open(r.job.target);
    if (r.job.target == 0)
      s->Write(r.job.window, r.truth.data());
    else
      s->Write(r.job.window, r.image.data());
    if (!r.job.last) return;
    s->Commit();
    s.reset();
    if (r.job.target > 0) {
      const ViewPlan& vp = plan_.views[static_cast<size_t>(r.job.target - 1)];
      WriteImd(plan_.options.out_dir + "/" + vp.name + ".IMD", plan_, vp);
    }
  }

 private:
  std::unique_ptr<TiffStream> Open(int target) const {
    const std::string& dir = plan_.options.out_dir;
    if (target == 0) {
      const core::GeoTransform gt =
          core::GeoTransform::NorthUp(plan_.truth_x_min, plan_.truth_y_max, plan_.truth_res);
      auto s = std::make_unique<TiffStream>(
          dir + "/truth_dsm.tif", plan_.truth_width, plan_.truth_height, GDT_Float32, 256,
          std::map<std::string, std::string>{{"COMPRESS", "DEFLATE"}, {"PREDICTOR", "3"}});
      s->ds()->SetGeoTransform(const_cast<double*>(gt.c.data()));
      s->ds()->SetProjection(utm_.wkt().c_str());
      return s;
    }
    const ViewPlan& vp = plan_.views[static_cast<size_t>(target - 1)];
    auto s = std::make_unique<TiffStream>(
        dir + "/" + vp.name + ".tif", vp.width, vp.height, GDT_UInt16, 256,
        std::map<std::string, std::string>{
            {"NBITS", "11"}, {"COMPRESS", "DEFLATE"}, {"RPB", "YES"}});
    CPLStringList md;
    for (const auto& [k, val] : core::RpcToGdalMetadata(vp.rpc_written))
      md.SetNameValue(k.c_str(), val.c_str());
    s->ds()->SetMetadata(md.List(), "RPC");
    return s;
  }

  const ScenePlan& plan_;
  const UtmTransform& utm_;
  std::vector<std::unique_ptr<TiffStream>> streams_;
};

// Renders the jobs in parallel and writes them in order through `files`, reporting progress per
// job written.
void RenderAndWrite(const ScenePlan& plan, const std::vector<Job>& jobs, SceneFiles& files,
                    const ProgressFn& progress) {
  const int threads =
      plan.options.threads > 0 ? plan.options.threads : tbb::info::default_concurrency();
  tbb::task_arena arena(threads);
  // The tokens are job indices; a tile's pixels wait in its slot of `results` until the writer
  // has written and freed them (so at most 2 * threads slots hold pixels). ThreadSanitizer sees
  // none of oneTBB's hand-over between the filters (libtbb is not instrumented): the
  // annotations (tiling/parallel.h) state it. Each serial filter is ordered after its previous
  // call; a render only after the set-up above and before the writer of its own slot; renders
  // are not ordered with each other.
  std::vector<JobResult> results(jobs.size());
  const char start = 0, reader = 0, writer = 0;  // addresses for TSan's clocks
  auto joined = [&] {  // the pipeline returned (or threw): every filter call is done
    tiling::TsanAcquire(&reader);
    tiling::TsanAcquire(&writer);
    for (const JobResult& r : results) tiling::TsanAcquire(&r);
  };
  size_t next = 0;
  int64_t done = 0;
  const auto total = static_cast<int64_t>(jobs.size());
  try {
    arena.execute([&] {
      const auto filters =
          tbb::make_filter<void, size_t>(tbb::filter_mode::serial_in_order,
                                         [&](tbb::flow_control& fc) -> size_t {
                                           tiling::TsanAcquire(&start);
                                           tiling::TsanAcquire(&reader);
                                           size_t k = 0;
                                           if (next >= jobs.size())
                                             fc.stop();
                                           else
                                             k = next++;
                                           tiling::TsanRelease(&reader);
                                           return k;
                                         }) &
          tbb::make_filter<size_t, size_t>(tbb::filter_mode::parallel,
                                           [&](size_t k) {
                                             tiling::TsanAcquire(&start);
                                             JobResult& r = results[k];
                                             const tiling::TsanReleaseAtExit rendered(&r);
                                             r.job = jobs[k];
                                             RenderJob(plan, r);
                                             return k;
                                           }) &
          tbb::make_filter<size_t, void>(tbb::filter_mode::serial_in_order, [&](size_t k) {
            tiling::TsanAcquire(&writer);
            tiling::TsanAcquire(&results[k]);
            const tiling::TsanReleaseAtExit written(&writer);
            files.Write(results[k]);
            results[k] = JobResult();  // the tile's pixels are written: free them
            ++done;
            if (progress) progress(done, total);
          });
      // After the filters are built: the workers read the copies of the bodies in them.
      tiling::TsanRelease(&start);
      tbb::parallel_pipeline(static_cast<size_t>(2 * threads), filters);
    });
  } catch (...) {
    joined();
    throw;
  }
  joined();
}

}  // namespace

Status WriteScene(const ScenePlan& plan, const ProgressFn& progress) {
  try {
    const SimulationOptions& o = plan.options;
    std::error_code ec;
    std::filesystem::create_directories(o.out_dir, ec);
    if (ec)
      return Status::Failure("simulate: cannot create --out folder " + o.out_dir + ": " +
                             ec.message() + "; give a folder that can be created and written");
    core::InitGdal();
    const UtmTransform utm(plan.epsg);
    WriteTruthSample(plan, utm);
    SceneFiles files(plan, utm);
    RenderAndWrite(plan, SceneJobs(plan), files, progress);
    WriteSceneJson(o.out_dir + "/scene.json", plan);
    return Status::Ok();
  } catch (const std::exception& e) {
    return Status::Failure(e.what());
  }
}

Status Simulate(const SimulationOptions& options, const ProgressFn& progress) {
  Result<ScenePlan> plan = PlanScene(options);
  if (!plan.ok()) return plan.status();
  return WriteScene(*plan, progress);
}

}  // namespace sat2dsm::simulation

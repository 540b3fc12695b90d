// Pair selection: view geometry at the AOI, candidate pairs, heuristic and sample rankings, the
// orientation pair set (see pairs.h).
#include "stages/pairs/pairs.h"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <map>

#include "core/gdal_io.h"

namespace sat2dsm::stages::pairs {
namespace {

constexpr double kDeg = M_PI / 180.0;
// AOI sampling for the coverage fractions: a kCoverageGrid x kCoverageGrid lattice of cell centres
// over the AOI's lon/lat box (the points inside the polygon count), so a fraction is resolved to
// about 1 / 64 of the AOI's side. Over an AOI of a few km a lon/lat cell's area is constant to
// < 1e-3, so equal weights are area weights.
constexpr int kCoverageGrid = 64;

// Lon/lat of the AOI's sample points.
std::vector<Eigen::Vector2d> AoiSamples(const Aoi& aoi) {
  Eigen::Vector2d lo(1e300, 1e300), hi(-1e300, -1e300);
  for (const Eigen::Vector2d& p : aoi.ring) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
  std::vector<Eigen::Vector2d> out;
  for (int iy = 0; iy < kCoverageGrid; ++iy)
    for (int ix = 0; ix < kCoverageGrid; ++ix) {
      const double lon = lo.x() + (hi.x() - lo.x()) * (ix + 0.5) / kCoverageGrid;
      const double lat = lo.y() + (hi.y() - lo.y()) * (iy + 0.5) / kCoverageGrid;
      if (aoi.Contains(lon, lat)) out.emplace_back(lon, lat);
    }
  return out;
}

// Per sample point: 1 where it projects inside the image box at height h.
std::vector<uint8_t> InsideMask(const core::RpcCamera& cam, const ImageBox& box,
                                const std::vector<Eigen::Vector2d>& samples, double h) {
  const size_t n = samples.size();
  std::vector<double> lon(n), lat(n), hs(n, h), col(n), row(n);
  for (size_t k = 0; k < n; ++k) lon[k] = samples[k].x(), lat[k] = samples[k].y();
  cam.Project(lon.data(), lat.data(), hs.data(), n, col.data(), row.data());
  std::vector<uint8_t> mask(n);
  for (size_t k = 0; k < n; ++k) mask[k] = box.Contains({col[k], row[k]}) ? 1 : 0;
  return mask;
}

double Fraction(const std::vector<uint8_t>& a, const std::vector<uint8_t>* b = nullptr) {
  if (a.empty()) return 0;
  size_t n = 0;
  for (size_t k = 0; k < a.size(); ++k) n += (a[k] && (!b || (*b)[k])) ? 1 : 0;
  return static_cast<double>(n) / static_cast<double>(a.size());
}

// "YYYY-MM-DDTHH:MM:SS[.ffffff][Z]" (also with a space for the T, as GDAL's IMAGERY domain
// writes it) -> seconds since the epoch, UTC; nullopt when it does not parse.
std::optional<double> ParseIsoTime(const std::string& s) {
  int y, mo, d, hh, mm;
  double ss;
  char sep;
  if (std::sscanf(s.c_str(), "%4d-%2d-%2d%c%2d:%2d:%lf", &y, &mo, &d, &sep, &hh, &mm, &ss) != 7 ||
      (sep != 'T' && sep != ' '))
    return std::nullopt;
  std::tm t{};
  t.tm_year = y - 1900, t.tm_mon = mo - 1, t.tm_mday = d, t.tm_hour = hh, t.tm_min = mm;
  return static_cast<double>(timegm(&t)) + ss;
}

std::optional<double> Number(const std::map<std::string, std::string>& md, const std::string& k) {
  const auto it = md.find(k);
  if (it == md.end()) return std::nullopt;
  try {
    const double v = std::stod(it->second);
    if (std::isfinite(v)) return v;
  } catch (const std::exception&) {
  }
  return std::nullopt;
}

// Sun angles and acquisition time from GDAL's generic IMAGERY domain (every vendor reader), the
// time from the DigitalGlobe IMD's firstLineTime first (it keeps the fraction of a second).
void ReadAcquisition(const core::Dataset& ds, ViewGeometry& v) {
  const auto imagery = ds.metadata("IMAGERY");
  const auto imd = ds.metadata("IMD");
  v.sun_azimuth_deg = Number(imagery, "SUNAZIMUTH");
  v.sun_elevation_deg = Number(imagery, "SUNELEVATION");
  if (!v.sun_azimuth_deg || !v.sun_elevation_deg) {
    v.sun_azimuth_deg = Number(imd, "IMAGE_1.meanSunAz");
    v.sun_elevation_deg = Number(imd, "IMAGE_1.meanSunEl");
  }
  for (const auto& [md, key] :
       {std::pair{&imd, "IMAGE_1.firstLineTime"}, {&imagery, "ACQUISITIONDATETIME"}}) {
    const auto it = md->find(key);
    if (it == md->end()) continue;
    if (const std::optional<double> t = ParseIsoTime(it->second)) {
      v.acquisition_time = it->second;
      v.time_s = t;
      return;
    }
  }
}

Eigen::Vector3d SunDirection(double azimuth_deg, double elevation_deg) {
  const double az = azimuth_deg * kDeg, el = elevation_deg * kDeg;
  return {std::sin(az) * std::cos(el), std::cos(az) * std::cos(el), std::sin(el)};
}

// The seed's filter (inclusive bounds).
bool InAngleRange(double deg, const PairSelectionOptions& o) {
  return std::isfinite(deg) && deg >= o.min_angle_deg && deg <= o.max_angle_deg;
}

// Pair label as the CLI numbers the images (1-based).
std::string Label(const PairCandidate& c) { return fmt::format("{}-{}", c.view1 + 1, c.view2 + 1); }

// The reason a candidate is not eligible ("" when it is).
std::string Ineligibility(const PairCandidate& c, const PairSelectionOptions& o) {
  if (!std::isfinite(c.intersection_deg)) return "no intersection angle at the AOI centre";
  if (c.intersection_deg < o.min_angle_deg)
    return fmt::format("angle {:.2f} deg < {:g}", c.intersection_deg, o.min_angle_deg);
  if (c.intersection_deg > o.max_angle_deg)
    return fmt::format("angle {:.2f} deg > {:g}", c.intersection_deg, o.max_angle_deg);
  if (c.aoi_overlap < o.min_aoi_overlap)
    return fmt::format("AOI overlap {:.2f} < {:g}", c.aoi_overlap, o.min_aoi_overlap);
  return "";
}

// Ranks `order` (candidate indices, already sorted best first) and keeps the best K.
void KeepBest(std::vector<PairCandidate>& cs, const std::vector<size_t>& order,
              const PairSelectionOptions& o, const char* by) {
  for (size_t r = 0; r < order.size(); ++r) {
    PairCandidate& c = cs[order[r]];
    c.rank = static_cast<int>(r);
    c.used = static_cast<int>(r) < o.pairs;
    c.reason = c.used ? fmt::format("kept: rank {} of {} by {}", r + 1, order.size(), by)
                      : fmt::format("rank {} of {} by {}: beyond the {} pairs kept (--pairs)",
                                    r + 1, order.size(), by, o.pairs);
  }
}

// Resets the rankings, sets the heuristic scores and returns the eligible candidates; an error
// when there is none.
core::Result<std::vector<size_t>> EligibleCandidates(std::vector<PairCandidate>& cs,
                                                     const PairSelectionOptions& o) {
  if (core::Status s = o.Validate(); !s.ok()) return s;
  std::vector<size_t> out;
  std::string angles;
  bool any_in_range = false;
  for (size_t k = 0; k < cs.size(); ++k) {
    PairCandidate& c = cs[k];
    c.rank = -1, c.used = false;
    c.heuristic_score = HeuristicScore(c, o);
    c.in_angle_range = InAngleRange(c.intersection_deg, o);
    any_in_range = any_in_range || c.in_angle_range;
    c.reason = Ineligibility(c, o);
    if (c.reason.empty()) out.push_back(k);
    angles +=
        fmt::format("{}{} {}", angles.empty() ? "" : ", ", Label(c),
                    std::isfinite(c.intersection_deg) ? fmt::format("{:.2f}", c.intersection_deg)
                                                      : std::string("none"));
  }
  if (cs.empty())
    return core::Status::Failure("pair selection: no candidate pairs (give at least 2 views)");
  if (!any_in_range)
    return core::Status::Failure(fmt::format(
        "pair selection: no pair's intersection angle is within --angle-range {:g}-{:g} deg "
        "(angles found, deg: {}); widen --angle-range or add views",
        o.min_angle_deg, o.max_angle_deg, angles));
  if (out.empty())
    return core::Status::Failure(fmt::format(
        "pair selection: no pair within --angle-range {:g}-{:g} deg covers --min-aoi-overlap "
        "{:g} of the AOI; shrink the AOI or lower --min-aoi-overlap",
        o.min_angle_deg, o.max_angle_deg, o.min_aoi_overlap));
  return out;
}

// A score to sort by (a candidate the caller did not score sorts last).
double ScoreOrZero(const PairCandidate& c) {
  return std::isfinite(c.heuristic_score) ? c.heuristic_score : 0;
}

nlohmann::json Num(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }
nlohmann::json Num(const std::optional<double>& v) { return v ? Num(*v) : nlohmann::json(); }

}  // namespace

Aoi Aoi::Box(double min_lon, double min_lat, double max_lon, double max_lat) {
  return {{{min_lon, min_lat}, {max_lon, min_lat}, {max_lon, max_lat}, {min_lon, max_lat}}};
}

core::Status Aoi::Validate() const {
  if (ring.size() < 3)
    return core::Status::Failure(
        fmt::format("AOI: a polygon needs at least 3 lon/lat vertices, got {}", ring.size()));
  double area2 = 0;
  for (size_t k = 0; k < ring.size(); ++k) {
    const Eigen::Vector2d &p = ring[k], &q = ring[(k + 1) % ring.size()];
    if (!p.allFinite()) return core::Status::Failure("AOI: a vertex is not finite");
    area2 += p.x() * q.y() - q.x() * p.y();
  }
  if (area2 == 0) return core::Status::Failure("AOI: the polygon encloses no area");
  return core::Status::Ok();
}

Eigen::Vector2d Aoi::Centre() const {
  // Shoelace centroid about the first vertex (better conditioned for small lon/lat polygons).
  const Eigen::Vector2d o = ring.front();
  double a = 0;
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  for (size_t k = 0; k < ring.size(); ++k) {
    const Eigen::Vector2d p = ring[k] - o, q = ring[(k + 1) % ring.size()] - o;
    const double w = p.x() * q.y() - q.x() * p.y();
    a += w;
    c += w * (p + q);
  }
  return o + c / (3 * a);
}

bool Aoi::Contains(double lon, double lat) const {
  bool in = false;
  for (size_t k = 0, j = ring.size() - 1; k < ring.size(); j = k++) {
    const Eigen::Vector2d &p = ring[k], &q = ring[j];
    if ((p.y() > lat) != (q.y() > lat) &&
        lon < (q.x() - p.x()) * (lat - p.y()) / (q.y() - p.y()) + p.x())
      in = !in;
  }
  return in;
}

LookAngles LookAt(const core::RpcCamera& cam, double lon, double lat, double h) {
  LookAngles out;
  const Eigen::Vector2d ae = core::AzimuthElevationDeg(cam.ViewingDirection(lon, lat, h));
  out.azimuth_deg = ae.x();
  out.elevation_deg = ae.y();
  out.incidence_deg = 90.0 - ae.y();
  // GSD: ground metres (at fixed height) per pixel step along columns and rows.
  const Eigen::Matrix<double, 2, 3> j = cam.Jacobian(lon, lat, h);
  const Eigen::Vector2d mpd = core::MetresPerDegree(lat, h);
  Eigen::Matrix2d jm;  // pixels per metre east / north
  jm.col(0) = j.col(0) / mpd.x();
  jm.col(1) = j.col(1) / mpd.y();
  const Eigen::Matrix2d inv = jm.inverse();  // metres per pixel
  out.gsd_m = {inv.col(0).norm(), inv.col(1).norm()};
  return out;
}

double BaseToHeight(double intersection_deg) { return 2 * std::tan(intersection_deg * M_PI / 360); }

std::vector<std::optional<Eigen::Vector2d>> Footprint(const core::RpcCamera& cam, const ImageBox& b,
                                                      double h) {
  const double cols[] = {b.col0, b.col1, b.col1, b.col0, b.col0};
  const double rows[] = {b.row0, b.row0, b.row1, b.row1, b.row0};
  std::vector<std::optional<Eigen::Vector2d>> ring;
  for (int i = 0; i < 5; ++i) {
    const core::LocalizeResult g = cam.Localize(cols[i], rows[i], h);
    if (g.converged)
      ring.emplace_back(Eigen::Vector2d(g.lon, g.lat));
    else
      ring.emplace_back(std::nullopt);
  }
  return ring;
}

std::optional<Aoi> FootprintOverlap(const std::vector<core::RpcCamera>& cameras,
                                    const std::vector<ImageBox>& boxes, double h) {
  Eigen::Vector2d lo(-1e300, -1e300), hi(1e300, 1e300);
  for (size_t i = 0; i < cameras.size(); ++i) {
    Eigen::Vector2d flo(1e300, 1e300), fhi(-1e300, -1e300);
    for (const auto& p : Footprint(cameras[i], boxes[i], h)) {
      if (!p) return std::nullopt;
      flo = flo.cwiseMin(*p), fhi = fhi.cwiseMax(*p);
    }
    lo = lo.cwiseMax(flo), hi = hi.cwiseMin(fhi);
  }
  if (!(lo.x() < hi.x() && lo.y() < hi.y())) return std::nullopt;
  return Aoi::Box(lo.x(), lo.y(), hi.x(), hi.y());
}

core::Status PairSelectionOptions::Validate() const {
  if (pairs < 1)
    return core::Status::Failure(fmt::format("--pairs must be >= 1 (pairs kept), got {}", pairs));
  if (!(min_angle_deg >= 0 && min_angle_deg < max_angle_deg && max_angle_deg <= 180))
    return core::Status::Failure(fmt::format(
        "--angle-range {:g} {:g}: give MIN MAX in degrees with 0 <= MIN < MAX <= 180 (the seed: "
        "10 30)",
        min_angle_deg, max_angle_deg));
  if (!(min_aoi_overlap >= 0 && min_aoi_overlap <= 1))
    return core::Status::Failure(
        fmt::format("--min-aoi-overlap must be within 0..1, got {:g}", min_aoi_overlap));
  return core::Status::Ok();
}

double HeuristicScore(const PairCandidate& c, const PairSelectionOptions& o) {
  if (!std::isfinite(c.intersection_deg)) return core::kNaN;
  const double mid = (o.min_angle_deg + o.max_angle_deg) / 2;
  const double sigma = (o.max_angle_deg - o.min_angle_deg) / 4;
  const double d = (c.intersection_deg - mid) / sigma;
  double sum = kWeightAngle * std::exp(-0.5 * d * d), weights = kWeightAngle;
  if (std::isfinite(c.time_gap_days)) {
    sum += kWeightTime * std::exp(-c.time_gap_days / kTimeScaleDays);
    weights += kWeightTime;
  }
  if (std::isfinite(c.sun_difference_deg)) {
    sum += kWeightSun * std::exp(-c.sun_difference_deg / kSunScaleDeg);
    weights += kWeightSun;
  }
  if (std::isfinite(c.incidence_max_deg)) {
    sum += kWeightIncidence * std::max(0.0, 1 - c.incidence_max_deg / kIncidenceZeroDeg);
    weights += kWeightIncidence;
  }
  return sum / weights;
}

core::Result<std::vector<ViewGeometry>> DescribeViews(const std::vector<std::string>& images,
                                                      const std::vector<core::RpcCamera>& cameras,
                                                      const Aoi& aoi, double h) {
  if (images.size() != cameras.size())
    return core::Status::Failure(
        fmt::format("pair selection: {} images but {} cameras; give one camera per image",
                    images.size(), cameras.size()));
  if (core::Status s = aoi.Validate(); !s.ok()) return s;
  core::InitGdal();
  const Eigen::Vector2d centre = aoi.Centre();
  const std::vector<Eigen::Vector2d> samples = AoiSamples(aoi);
  std::vector<ViewGeometry> out;
  for (size_t i = 0; i < images.size(); ++i) {
    core::Result<core::Dataset> ds = core::Dataset::Open(images[i]);
    if (!ds.ok()) return ds.status();
    ViewGeometry v;
    v.path = images[i];
    v.stem = std::filesystem::path(images[i]).stem().string();
    v.width = ds->width(), v.height = ds->height(), v.bands = ds->bands();
    v.look = LookAt(cameras[i], centre.x(), centre.y(), h);
    if (!std::isfinite(v.look.elevation_deg))
      return core::Status::Failure(images[i] +
                                   ": the RPC gives no viewing direction at the AOI "
                                   "centre; check that the AOI lies in the image");
    ReadAcquisition(*ds, v);
    v.aoi_coverage = Fraction(InsideMask(cameras[i], ImageBox::Of(v.width, v.height), samples, h));
    out.push_back(std::move(v));
  }
  return out;
}

std::vector<PairCandidate> CandidatePairs(const std::vector<ViewGeometry>& views,
                                          const std::vector<core::RpcCamera>& cameras,
                                          const Aoi& aoi, double h, const PairSelectionOptions& o) {
  const Eigen::Vector2d centre = aoi.Centre();
  const std::vector<Eigen::Vector2d> samples = AoiSamples(aoi);
  std::vector<std::vector<uint8_t>> masks;
  for (size_t i = 0; i < views.size(); ++i)
    masks.push_back(
        InsideMask(cameras[i], ImageBox::Of(views[i].width, views[i].height), samples, h));
  std::vector<PairCandidate> out;
  for (size_t i = 0; i < views.size(); ++i)
    for (size_t j = i + 1; j < views.size(); ++j) {
      const ViewGeometry &a = views[i], &b = views[j];
      PairCandidate c;
      c.view1 = static_cast<int>(i), c.view2 = static_cast<int>(j);
      c.intersection_deg =
          core::IntersectionAngleDeg(cameras[i], cameras[j], centre.x(), centre.y(), h);
      c.b_over_h = BaseToHeight(c.intersection_deg);
      if (a.time_s && b.time_s) c.time_gap_days = std::abs(*a.time_s - *b.time_s) / 86400.0;
      if (a.sun_azimuth_deg && a.sun_elevation_deg && b.sun_azimuth_deg && b.sun_elevation_deg) {
        const double cosine = SunDirection(*a.sun_azimuth_deg, *a.sun_elevation_deg)
                                  .dot(SunDirection(*b.sun_azimuth_deg, *b.sun_elevation_deg));
        c.sun_difference_deg = std::acos(std::clamp(cosine, -1.0, 1.0)) / kDeg;
      }
      c.incidence_max_deg = std::max(a.look.incidence_deg, b.look.incidence_deg);
      c.aoi_overlap = Fraction(masks[i], &masks[j]);
      c.in_angle_range = InAngleRange(c.intersection_deg, o);
      c.heuristic_score = HeuristicScore(c, o);
      out.push_back(std::move(c));
    }
  return out;
}

core::Status RankHeuristic(std::vector<PairCandidate>& cs, const PairSelectionOptions& o) {
  core::Result<std::vector<size_t>> eligible = EligibleCandidates(cs, o);
  if (!eligible.ok()) return eligible.status();
  std::vector<size_t> order = *eligible;
  // Candidates come in (view1, view2) order, so a stable sort breaks ties by the lower indices.
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return cs[a].heuristic_score > cs[b].heuristic_score;
  });
  KeepBest(cs, order, o, "heuristic score");
  return core::Status::Ok();
}

core::Status RankBySample(std::vector<PairCandidate>& cs, const PairSelectionOptions& o) {
  core::Result<std::vector<size_t>> eligible = EligibleCandidates(cs, o);
  if (!eligible.ok()) return eligible.status();
  std::vector<size_t> order;
  for (size_t k : *eligible) {
    if (cs[k].sample_rmse_m && std::isfinite(*cs[k].sample_rmse_m))
      order.push_back(k);
    else
      cs[k].reason = "no sample RMSE (its DSM over the sample was not made)";
  }
  if (order.empty())
    return core::Status::Failure(
        "pair selection by the sample: none of the pairs within --angle-range has a sample RMSE; "
        "make their DSMs over the sample's extent first");
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    const PairCandidate &x = cs[a], &y = cs[b];
    if (*x.sample_rmse_m != *y.sample_rmse_m) return *x.sample_rmse_m < *y.sample_rmse_m;
    return x.heuristic_score > y.heuristic_score;
  });
  KeepBest(cs, order, o, "sample RMSE");
  return core::Status::Ok();
}

core::Result<std::vector<std::pair<int, int>>> OrientationPairs(
    const std::vector<PairCandidate>& cs, int views, const PairSelectionOptions& o) {
  std::vector<std::pair<int, int>> out;
  std::vector<bool> terminal(views, false);
  // edge[a][b]: the candidate between a and b usable for orientation (used ones always).
  std::vector<std::vector<const PairCandidate*>> edge(views,
                                                      std::vector<const PairCandidate*>(views));
  const PairCandidate* seed = nullptr;
  for (const PairCandidate& c : cs) {
    if (c.used) {
      out.emplace_back(c.view1, c.view2);
      terminal[c.view1] = terminal[c.view2] = true;
      if (!seed || c.rank < seed->rank) seed = &c;
    }
    if (c.used ||
        (std::isfinite(c.intersection_deg) && c.intersection_deg >= kMinOrientationAngleDeg &&
         c.aoi_overlap >= o.min_aoi_overlap))
      edge[c.view1][c.view2] = edge[c.view2][c.view1] = &c;
  }
  if (!seed) return out;
  // Grow the block from the best pair: each view joins through two pairs to views already in it
  // (a pair fixes only the cross-epipolar part of the relative bias, so one pair leaves the
  // other part free). Views of used pairs join first; another view only when none can.
  std::vector<bool> in_block(views, false);
  in_block[seed->view1] = in_block[seed->view2] = true;
  auto outside = [&] {
    for (int v = 0; v < views; ++v)
      if (terminal[v] && !in_block[v]) return true;
    return false;
  };
  while (outside()) {
    // The next view: the one needing the fewest extra pairs, then with the best-scored extras.
    int best = -1;
    double best_score = 0;
    std::vector<const PairCandidate*> best_extra;
    for (const bool want_terminal : {true, false}) {
      for (int v = 0; v < views; ++v) {
        if (in_block[v] || terminal[v] != want_terminal) continue;
        int used = 0;
        std::vector<const PairCandidate*> extra;
        for (int b = 0; b < views; ++b) {
          if (!in_block[b] || !edge[v][b]) continue;
          if (edge[v][b]->used)
            ++used;
          else
            extra.push_back(edge[v][b]);
        }
        if (used + static_cast<int>(extra.size()) < 2) continue;
        std::stable_sort(extra.begin(), extra.end(), [](const auto* x, const auto* y) {
          return ScoreOrZero(*x) > ScoreOrZero(*y);
        });
        extra.resize(std::max(0, 2 - used));
        double score = 0;
        for (const PairCandidate* c : extra) score += ScoreOrZero(*c);
        if (best < 0 || extra.size() < best_extra.size() ||
            (extra.size() == best_extra.size() && score > best_score))
          best = v, best_score = score, best_extra = extra;
      }
      if (best >= 0) break;
    }
    if (best < 0) break;
    in_block[best] = true;
    for (const PairCandidate* c : best_extra) out.emplace_back(c->view1, c->view2);
  }
  std::vector<int> apart;
  for (int v = 0; v < views; ++v)
    if (terminal[v] && !in_block[v]) apart.push_back(v + 1);
  if (!apart.empty())
    return core::Status::Failure(fmt::format(
        "orientation pairs: views {} cannot be tied to the block of views {} and {} by two "
        "candidate pairs each (angle >= {:g} deg, AOI overlap >= {:g}); orient them separately "
        "or add views that overlap both",
        fmt::join(apart, ", "), seed->view1 + 1, seed->view2 + 1, kMinOrientationAngleDeg,
        o.min_aoi_overlap));
  return out;
}

nlohmann::json ToJson(const std::vector<ViewGeometry>& views,
                      const std::vector<PairCandidate>& candidates) {
  nlohmann::json out;
  out["views"] = nlohmann::json::array();
  for (const ViewGeometry& v : views)
    out["views"].push_back(
        {{"path", v.path},
         {"stem", v.stem},
         {"width", v.width},
         {"height", v.height},
         {"bands", v.bands},
         {"satellite",
          {{"azimuth_deg", Num(v.look.azimuth_deg)},
           {"elevation_deg", Num(v.look.elevation_deg)},
           {"incidence_deg", Num(v.look.incidence_deg)}}},
         {"gsd_m", {{"col", Num(v.look.gsd_m.x())}, {"row", Num(v.look.gsd_m.y())}}},
         {"sun",
          {{"azimuth_deg", Num(v.sun_azimuth_deg)}, {"elevation_deg", Num(v.sun_elevation_deg)}}},
         {"acquisition_time",
          v.acquisition_time.empty() ? nlohmann::json() : nlohmann::json(v.acquisition_time)},
         {"time_s", Num(v.time_s)},
         {"aoi_coverage", v.aoi_coverage}});
  out["pairs"] = nlohmann::json::array();
  for (const PairCandidate& c : candidates)
    out["pairs"].push_back({{"view1", c.view1},
                            {"view2", c.view2},
                            {"intersection_deg", Num(c.intersection_deg)},
                            {"b_over_h", Num(c.b_over_h)},
                            {"time_gap_days", Num(c.time_gap_days)},
                            {"sun_difference_deg", Num(c.sun_difference_deg)},
                            {"incidence_max_deg", Num(c.incidence_max_deg)},
                            {"aoi_overlap", c.aoi_overlap},
                            {"in_angle_range", c.in_angle_range},
                            {"heuristic_score", Num(c.heuristic_score)},
                            {"sample_rmse_m", Num(c.sample_rmse_m)},
                            {"rank", c.rank},
                            {"used", c.used},
                            {"reason", c.reason}});
  return out;
}

}  // namespace sat2dsm::stages::pairs

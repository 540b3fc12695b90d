// `sat2dsm run`: planning, orientation, selection, registration, the per-tile graph, outputs.
#include "stages/multiview/run.h"

#include <fmt/format.h>
#include <oneapi/tbb/info.h>
#include <oneapi/tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <stdexcept>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_io.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/evaluate.h"
#include "stages/fusion/fusion.h"
#include "stages/multiview/run_phases.h"
#include "stages/orientation/registration.h"
#include "stages/ortho/ortho.h"
#include "stages/report/report.h"
#include "tiling/footprint.h"
#include "tiling/memory.h"
#include "tiling/parallel.h"
#include "tiling/progress.h"

namespace sat2dsm::stages::multiview {

namespace fs = std::filesystem;

namespace {

constexpr float kNanF = std::numeric_limits<float>::quiet_NaN();
// Reference cells per side under the registration window a DSM registration needs.
constexpr int64_t kMinReferenceCells = 64;

double Since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string Stem(const std::string& path) { return fs::path(path).stem().string(); }

// Bounding box in `to_wkt` of lon/lat points.
std::array<double, 4> BoxIn(const std::vector<Eigen::Vector2d>& lonlat, const std::string& to_wkt) {
  std::vector<double> x, y;
  for (const Eigen::Vector2d& q : lonlat) x.push_back(q.x()), y.push_back(q.y());
  tiling::CrsTransform("", to_wkt).Transform(x.size(), x.data(), y.data());
  std::array<double, 4> b = {1e300, 1e300, -1e300, -1e300};
  for (size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i])) continue;
    b = {std::min(b[0], x[i]), std::min(b[1], y[i]), std::max(b[2], x[i]), std::max(b[3], y[i])};
  }
  return b;
}

bool Overlaps(const std::array<double, 4>& a, const std::array<double, 4>& b) {
  return a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3];
}

}  // namespace

namespace detail {

// The planning pass up to the candidate pairs: cameras, AOI, grid, view geometry.
core::Result<RunPlan> PlanViews(const RunOptions& o) {
  RunPlan p;
  std::set<std::string> stems;
  for (const std::string& path : o.images) {
    core::Result<core::Dataset> ds = core::Dataset::Open(path);
    if (!ds.ok()) return ds.status();
    if (o.band > ds->bands())
      return core::Status::Failure(
          fmt::format("{}: --band {} but the image has {} band(s)", path, o.band, ds->bands()));
    core::Result<core::RpcCamera> cam = core::LoadRpcCamera(path);
    if (!cam.ok()) return cam.status();
    const std::string stem = Stem(path);
    if (!stems.insert(stem).second)
      return core::Status::Failure("run: two images share the stem '" + stem +
                                   "' and would write the same " + stem +
                                   ".RPB; rename one of them");
    p.stems.push_back(stem);
    p.cameras.push_back(*cam);
    p.extents.push_back(ds->full_window());
  }
  // Footprints at the middle of the common RPC height range.
  double h_lo = -1e300, h_hi = 1e300;
  for (const core::RpcCamera& c : p.cameras)
    h_lo = std::max(h_lo, c.min_height()), h_hi = std::min(h_hi, c.max_height());
  if (!(h_hi > h_lo)) return core::Status::Failure("run: the RPC height ranges do not overlap");
  const double h_mid = 0.5 * (h_lo + h_hi);
  std::vector<std::vector<Eigen::Vector2d>> footprints;
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (size_t i = 0; i < p.cameras.size(); ++i) {
    footprints.push_back(dsm::ImageFootprint(p.cameras[i], p.extents[i], h_mid));
    if (footprints.back().empty())
      return core::Status::Failure(fmt::format(
          "{}: the RPC cannot localise the image corners at h = {:.0f} m; check the RPC",
          o.images[i], h_mid));
    for (const auto& q : footprints.back())
      centre += q / static_cast<double>(footprints.back().size() * p.cameras.size());
  }
  // The AOI and its CRS.
  if (o.aoi_lonlat) {
    const auto& a = *o.aoi_lonlat;
    p.epsg = o.epsg ? o.epsg : tiling::UtmEpsgForLonLat(0.5 * (a[0] + a[2]), 0.5 * (a[1] + a[3]));
  } else {
    p.epsg =
        o.aoi_utm ? o.epsg : (o.epsg ? o.epsg : tiling::UtmEpsgForLonLat(centre.x(), centre.y()));
  }
  core::Result<std::string> wkt = tiling::WktFromEpsg(p.epsg);
  if (!wkt.ok()) return wkt.status();
  std::vector<std::array<double, 4>> boxes;
  for (const auto& f : footprints) boxes.push_back(BoxIn(f, *wkt));
  if (o.aoi_utm) {
    p.aoi = *o.aoi_utm;
  } else if (o.aoi_lonlat) {
    const auto& a = *o.aoi_lonlat;
    p.aoi = BoxIn({{a[0], a[1]}, {a[2], a[1]}, {a[0], a[3]}, {a[2], a[3]}}, *wkt);
  } else {
    p.aoi = {-1e300, -1e300, 1e300, 1e300};
    for (const auto& b : boxes)
      p.aoi = {std::max(p.aoi[0], b[0]), std::max(p.aoi[1], b[1]), std::min(p.aoi[2], b[2]),
               std::min(p.aoi[3], b[3])};
    if (!(p.aoi[2] > p.aoi[0]) || !(p.aoi[3] > p.aoi[1]))
      return core::Status::Failure(
          "run: the images have no common footprint; give the area with --aoi-utm XMIN YMIN XMAX "
          "YMAX --epsg N (or --aoi-lonlat)");
  }
  int covering = 0;
  for (const auto& b : boxes) covering += Overlaps(b, p.aoi) ? 1 : 0;
  if (covering < 2)
    return core::Status::Failure(fmt::format(
        "run: {} of the {} images cover the AOI x [{:.1f}, {:.1f}] y [{:.1f}, {:.1f}] m (EPSG:{}); "
        "a DSM needs at least 2: check the AOI or add images of that area",
        covering, o.images.size(), p.aoi[0], p.aoi[2], p.aoi[1], p.aoi[3], p.epsg));
  // Resolution: the median GSD at the AOI centre, to the cm.
  p.resolution = o.resolution;
  std::vector<double> x = {0.5 * (p.aoi[0] + p.aoi[2])}, y = {0.5 * (p.aoi[1] + p.aoi[3])};
  tiling::CrsTransform(*wkt).Transform(1, x.data(), y.data());
  if (p.resolution == 0) {
    std::vector<double> gsd;
    for (const core::RpcCamera& c : p.cameras) gsd.push_back(dsm::GsdAt(c, x[0], y[0], h_mid));
    std::nth_element(gsd.begin(), gsd.begin() + gsd.size() / 2, gsd.end());
    if (!std::isfinite(gsd[gsd.size() / 2]))
      return core::Status::Failure("run: cannot derive the GSD from the RPCs; give --resolution M");
    p.resolution = std::max(0.01, std::round(100.0 * gsd[gsd.size() / 2]) / 100.0);
  }
  if (!o.aoi_utm && !o.aoi_lonlat)  // a derived AOI: whole cells, so grids line up
    p.aoi = {std::floor(p.aoi[0] / p.resolution) * p.resolution,
             std::floor(p.aoi[1] / p.resolution) * p.resolution,
             std::ceil(p.aoi[2] / p.resolution) * p.resolution,
             std::ceil(p.aoi[3] / p.resolution) * p.resolution};
  core::Result<tiling::OutputGrid> grid =
      tiling::GridFromAoi(p.aoi[0], p.aoi[1], p.aoi[2], p.aoi[3], p.resolution, p.epsg);
  if (!grid.ok()) return grid.status();
  p.grid = *grid;
  p.h_min = h_lo;
  p.h_max = h_hi;
  // The AOI as a lon/lat ring for the view and pair figures.
  std::vector<double> rx = {p.aoi[0], p.aoi[2], p.aoi[2], p.aoi[0]},
                      ry = {p.aoi[3], p.aoi[3], p.aoi[1], p.aoi[1]};
  tiling::CrsTransform(*wkt).Transform(4, rx.data(), ry.data());
  pairs::Aoi ring;
  for (int k = 0; k < 4; ++k) ring.ring.emplace_back(rx[k], ry[k]);
  core::Result<std::vector<pairs::ViewGeometry>> views =
      pairs::DescribeViews(o.images, p.cameras, ring, h_mid);
  if (!views.ok()) return views.status();
  p.views = *views;
  p.candidates = pairs::CandidatePairs(p.views, p.cameras, ring, h_mid, o.selection);
  return p;
}

// Tie points a given AOI needs over it (within its margin) for its own height range.
constexpr int kMinAoiTiePoints = 100;
constexpr double kAoiHeightMarginM = 50;

// The scene's height range from the tie points intersected with the corrected cameras.
void HeightsFromTiePoints(const RunOptions& o, const orientation::OrientResult& r,
                          const std::vector<core::RpcCamera>& corrected, RunPlan& p) {
  if (o.height_range) {
    p.h_min = (*o.height_range)[0];
    p.h_max = (*o.height_range)[1];
    p.height_source = "given";
    return;
  }
  std::vector<double> h;
  const std::vector<Eigen::Vector3d> ground =
      orientation::TiePointsOnGround(corrected, r.pairs, r.bundle);
  for (const Eigen::Vector3d& q : ground)
    if (std::isfinite(q.z())) h.push_back(q.z());
  std::string source = "tie points";
  if (o.aoi_utm || o.aoi_lonlat) {
    // A given AOI (a part of the scene): the heights of the tie points over it, within a margin
    // of a tenth of its side (at least 50 m), so that a small AOI of a large scene does not get
    // the whole scene's relief (the disparity range, and with it SGM's time and memory, follows
    // the height range). Too few there: all of them.
    std::vector<double> x(ground.size()), y(ground.size());
    for (size_t k = 0; k < ground.size(); ++k) x[k] = ground[k].x(), y[k] = ground[k].y();
    tiling::CrsTransform("", tiling::WktFromEpsg(p.epsg).value())
        .Transform(x.size(), x.data(), y.data());
    const double m =
        std::max(kAoiHeightMarginM, 0.1 * std::max(p.aoi[2] - p.aoi[0], p.aoi[3] - p.aoi[1]));
    std::vector<double> inside;
    for (size_t k = 0; k < ground.size(); ++k)
      if (std::isfinite(ground[k].z()) && x[k] >= p.aoi[0] - m && x[k] <= p.aoi[2] + m &&
          y[k] >= p.aoi[1] - m && y[k] <= p.aoi[3] + m)
        inside.push_back(ground[k].z());
    if (static_cast<int>(inside.size()) >= kMinAoiTiePoints) {
      h.swap(inside);
      source = "tie points over the AOI";
    } else {
      core::LogInfo("run",
                    "{} tie points over the AOI (fewer than {}): the height range is that of all "
                    "{} tie points",
                    inside.size(), kMinAoiTiePoints, h.size());
    }
  }
  p.tie_points = static_cast<int>(h.size());
  if (h.size() < 20) {
    core::LogWarn("run",
                  "only {} tie points on the ground: the height range stays the RPCs' "
                  "[{:.0f}, {:.0f}] m (give --height-range to narrow it)",
                  h.size(), p.h_min, p.h_max);
    p.height_source = "rpc validity";
    return;
  }
  std::sort(h.begin(), h.end());
  auto pct = [&](double q) {
    const double pos = q / 100.0 * static_cast<double>(h.size() - 1);
    const size_t i = static_cast<size_t>(pos);
    return i + 1 < h.size() ? h[i] + (pos - static_cast<double>(i)) * (h[i + 1] - h[i]) : h[i];
  };
  const double lo = pct(o.height_percentile), hi = pct(100.0 - o.height_percentile);
  const double margin = o.height_margin_m + o.height_margin_fraction * (hi - lo);
  p.h_min = std::max(p.h_min, lo - margin);
  p.h_max = std::min(p.h_max, hi + margin);
  p.height_source = source;
}

dsm::DsmOptions PairOptions(const RunOptions& o, const RunPlan& p, const pairs::PairCandidate& c,
                            const std::string& orientation_dir, const std::array<double, 4>& aoi,
                            const std::string& out, bool branch) {
  dsm::DsmOptions d = o.pair;
  d.image1 = o.images[static_cast<size_t>(c.view1)];
  d.image2 = o.images[static_cast<size_t>(c.view2)];
  d.band = o.band;
  d.orientation = orientation_dir;
  d.aoi = aoi;
  d.epsg = p.epsg;
  d.resolution = p.resolution;
  d.height_range = std::array<double, 2>{p.h_min, p.h_max};
  // A branch of the graph is not filled (the fused DSM is, once, after the fusion); a pair DSM
  // written on its own (sample extent, --keep-pair-dsms) is filled as `dsm` fills it.
  d.fill_radius = branch ? 0 : o.fill_radius;
  d.min_intersection_deg = std::min(d.min_intersection_deg, o.selection.min_angle_deg);
  d.out = out;
  return d;
}

std::string PairName(const RunPlan& p, const pairs::PairCandidate& c) {
  return p.stems[static_cast<size_t>(c.view1)] + "_" + p.stems[static_cast<size_t>(c.view2)];
}

// The extent of the DSM `path` within the AOI, on whole cells of the run's grid. `option` and
// `remedy` name the option and what to give in the messages.
core::Result<std::array<double, 4>> OverlapExtent(const std::string& path,
                                                  const std::string& option,
                                                  const std::string& remedy, const RunPlan& p) {
  // The header only: a reference DSM may be a whole scene.
  core::Result<core::Dataset> s = core::Dataset::Open(path);
  if (!s.ok()) return core::Status::Failure(option + " " + path + ": " + s.message());
  if (!s->has_geotransform())
    return core::Status::Failure(option + " " + path +
                                 ": the raster has no geotransform (a DEM must be georeferenced)");
  if (s->projection_wkt().empty())
    return core::Status::Failure(option + " " + path +
                                 ": the raster has no CRS; give it one (gdal_edit.py -a_srs)");
  const core::GeoTransform t = s->geotransform();
  std::vector<double> x, y;
  for (int k = 0; k < 4; ++k) {
    double gx, gy;
    t.PixelToGeo(k % 2 ? static_cast<double>(s->width()) : 0.0,
                 k / 2 ? static_cast<double>(s->height()) : 0.0, gx, gy);
    x.push_back(gx);
    y.push_back(gy);
  }
  tiling::CrsTransform(s->projection_wkt(), p.grid.wkt).Transform(4, x.data(), y.data());
  std::array<double, 4> b = {
      *std::min_element(x.begin(), x.end()), *std::min_element(y.begin(), y.end()),
      *std::max_element(x.begin(), x.end()), *std::max_element(y.begin(), y.end())};
  const std::array<double, 4> in = {std::max(b[0], p.aoi[0]), std::max(b[1], p.aoi[1]),
                                    std::min(b[2], p.aoi[2]), std::min(b[3], p.aoi[3])};
  if (!(in[2] - in[0] >= 10 * p.resolution) || !(in[3] - in[1] >= 10 * p.resolution))
    return core::Status::Failure(
        fmt::format("{} {}: its extent x [{:.1f}, {:.1f}] y [{:.1f}, {:.1f}] m lies outside the "
                    "AOI x [{:.1f}, {:.1f}] y [{:.1f}, {:.1f}] m (EPSG:{}); {}",
                    option, path, b[0], b[2], b[1], b[3], p.aoi[0], p.aoi[2], p.aoi[1], p.aoi[3],
                    p.epsg, remedy));
  // Whole cells of the run's grid, so that the sample DSMs line up with it.
  const double r = p.resolution;
  return std::array<double, 4>{p.aoi[0] + std::ceil((in[0] - p.aoi[0]) / r) * r,
                               p.aoi[1] + std::ceil((in[1] - p.aoi[1]) / r) * r,
                               p.aoi[0] + std::floor((in[2] - p.aoi[0]) / r) * r,
                               p.aoi[1] + std::floor((in[3] - p.aoi[1]) / r) * r};
}

// The sample's extent in the grid's CRS, inside the AOI; fails when it misses the AOI.
core::Result<std::array<double, 4>> SampleExtent(const std::string& sample, const RunPlan& p) {
  return OverlapExtent(sample, "--lidar-sample", "give a sample inside the area", p);
}

// The reference DSM's registration window: its overlap with the AOI, cut to the centred square
// of `side` metres (whole cells) where it is larger.
core::Result<std::array<double, 4>> ReferenceWindow(const std::string& reference, double side,
                                                    const RunPlan& p) {
  core::Result<std::array<double, 4>> e =
      OverlapExtent(reference, "--reference-dsm", "give a reference DSM over the area", p);
  if (!e.ok()) return e;
  const double r = p.resolution, n = std::floor(side / r);
  std::array<double, 4> w = *e;
  for (int axis = 0; axis < 2; ++axis) {
    double& lo = w[static_cast<size_t>(axis)];
    double& hi = w[static_cast<size_t>(axis) + 2];
    const double origin = p.aoi[static_cast<size_t>(axis)];
    if (std::round((hi - lo) / r) <= n) continue;
    const double cells = std::round((hi - lo) / r), start = std::floor((cells - n) / 2);
    lo += start * r;
    hi = lo + n * r;
    lo = origin + std::round((lo - origin) / r) * r;
    hi = origin + std::round((hi - origin) / r) * r;
  }
  return w;
}

// The engine options of the planning passes' own runs (sample DSMs and their fusion, pair DSMs):
// quiet, and recomputed by a resume (they are small, and their journals would be keyed by the
// run's settings, not by what each of them reads).
tiling::EngineOptions SubRun(const tiling::EngineOptions& eo) {
  tiling::EngineOptions q = eo;
  q.progress = false;
  q.resume = false;
  return q;
}

// One candidate's sample DSM over `extent` and its RMSE against the sample after the alignment:
// the RMSE, or why there is none (`reason`); a failure to read back the written DSM is an error.
struct SampleScore {
  std::optional<double> rmse_m;
  std::string reason;
  core::Status error;
};

SampleScore ScoreOne(const RunOptions& o, const RunPlan& p, const pairs::PairCandidate& c,
                     const evaluation::DemGrid& sample, const std::string& relative_dir,
                     const std::string& out, const tiling::EngineOptions& eo) {
  SampleScore s;
  const std::array<double, 4> extent = *p.sample_extent;
  core::Result<dsm::DsmRun> r =
      dsm::RunDsm(PairOptions(o, p, c, relative_dir, extent, out, false), eo);
  if (!r.ok()) {
    s.reason = "sample DSM failed: " + r.message();
    return s;
  }
  core::Result<evaluation::DemGrid> d = evaluation::LoadDem(out);
  if (!d.ok()) {
    s.error = d.status();
    return s;
  }
  // The relative orientation may sit metres off vertically (the registration comes later):
  // start the alignment from the median height difference, so that the 6 m blunder threshold
  // compares surfaces, not datums. The RMSE after the alignment does not depend on it.
  if (core::Result<evaluation::DemGrid> on = evaluation::ResampleOnto(*d, sample); on.ok()) {
    std::vector<float> dh;
    for (size_t i = 0; i < on->z.size(); ++i)
      if (std::isfinite(on->z.data()[i]) && std::isfinite(sample.z.data()[i]))
        dh.push_back(sample.z.data()[i] - on->z.data()[i]);
    if (!dh.empty()) {
      const float dz = fusion::MedianOf(dh);
      for (float& z : d->z.values()) z += dz;
    }
  }
  core::Result<evaluation::Evaluation> e =
      evaluation::Evaluate(*d, sample, evaluation::EvaluateOptions{});
  if (!e.ok()) {
    s.reason = "no comparison with the sample: " + e.message();
    return s;
  }
  s.rmse_m = e->accuracy.all.rmse;
  return s;
}

// Sample DSMs made side by side, one per thread, each with its share of the memory budget
// (`share`); one whose share is too small runs again alone with the whole budget (`whole`).
struct SideBySide {
  int at_once = 1;
  tiling::EngineOptions share, whole;
};

SideBySide SideBySideOptions(const tiling::EngineOptions& eo, size_t runs) {
  SideBySide s;
  s.whole = s.share = SubRun(eo);
  const int threads = eo.threads > 0 ? eo.threads : tbb::info::default_concurrency();
  s.at_once = std::clamp(threads, 1, std::max<int>(1, static_cast<int>(runs)));
  if (s.at_once > 1) {
    s.share.threads = 1;
    s.share.memory_budget = s.whole.memory_budget / static_cast<size_t>(s.at_once);
  }
  return s;
}

std::vector<std::string> SampleDsmPaths(const RunPlan& p, const std::vector<int>& pairs,
                                        const std::string& work_dir) {
  std::vector<std::string> outs;
  for (const int k : pairs)
    outs.push_back((fs::path(work_dir) /
                    ("sample_" + PairName(p, p.candidates[static_cast<size_t>(k)]) + ".tif"))
                       .string());
  return outs;
}

// The learned ranking (and the sample DSMs the registration fuses): each pair of `scored` made
// over the sample's extent with the relative orientation, aligned to the sample by least squares
// and scored by its RMSE. Returns the sample DSM path per candidate index.
//
// A sample DSM is one small tile, which one thread matches: the candidates run side by side, one
// per thread, each with its share of the memory budget (one whose share is too small runs again
// alone with the whole budget). A DSM does not depend on the threads, the tile size or the order
// (the seam suites), and the figures and log lines are taken in the candidates' order after, so
// the ranking is the same for any number of threads.
core::Result<std::map<int, std::string>> ScoreOnSample(const RunOptions& o, RunPlan& p,
                                                       const std::vector<int>& scored,
                                                       const std::string& relative_dir,
                                                       const std::string& work_dir,
                                                       const tiling::EngineOptions& eo) {
  core::Result<evaluation::DemGrid> sample = evaluation::LoadDem(o.lidar_sample);
  if (!sample.ok()) return sample.status();
  const std::vector<std::string> outs = SampleDsmPaths(p, scored, work_dir);
  std::vector<SampleScore> scores(scored.size());
  const SideBySide side = SideBySideOptions(eo, scored.size());
  tiling::Progress progress("run sample scoring", static_cast<int64_t>(scored.size()),
                            isatty(2) != 0, eo.progress, "pairs");
  tbb::task_arena arena(side.at_once);
  arena.execute([&] {
    tiling::ParallelFor(scored.size(), [&](size_t i) {
      scores[i] = ScoreOne(o, p, p.candidates[static_cast<size_t>(scored[i])], *sample,
                           relative_dir, outs[i], side.share);
      progress.Tick();
    });
  });
  progress.Finish();
  std::map<int, std::string> paths;
  for (size_t i = 0; i < scored.size(); ++i) {
    pairs::PairCandidate& c = p.candidates[static_cast<size_t>(scored[i])];
    if (!scores[i].rmse_m && scores[i].error.ok() && side.at_once > 1)
      scores[i] = ScoreOne(o, p, c, *sample, relative_dir, outs[i], side.whole);
    if (!scores[i].error.ok()) return scores[i].error;
    if (!scores[i].rmse_m) {
      c.reason = scores[i].reason;
      core::LogWarn("run", "pair {}: {}", PairName(p, c), c.reason);
      continue;
    }
    c.sample_rmse_m = scores[i].rmse_m;
    paths[scored[i]] = outs[i];
    core::LogInfo("run", "pair {}: RMSE {:.3f} m against the sample ({:.1f} deg)", PairName(p, c),
                  *c.sample_rmse_m, c.intersection_deg);
  }
  return paths;
}

std::vector<int> UsedCandidates(const std::vector<pairs::PairCandidate>& c) {
  std::vector<int> used;
  for (size_t k = 0; k < c.size(); ++k)
    if (c[k].used) used.push_back(static_cast<int>(k));
  std::sort(used.begin(), used.end(), [&](int a, int b) { return c[a].rank < c[b].rank; });
  return used;
}

// The views the orientation pairs tie (a view no candidate uses is left out), oriented by the
// tie points of those pairs only; the result is written to `dir`.
Oriented OrientUsedViews(const RunOptions& o, const RunPlan& p, const std::string& dir) {
  std::set<int> views;
  for (const auto& [a, b] : p.orientation_pairs) views.insert({a, b});
  std::map<int, int> index;  // input view -> oriented view
  Oriented r;
  for (const int v : views) {
    index[v] = static_cast<int>(r.images.size());
    r.images.push_back(o.images[static_cast<size_t>(v)]);
  }
  orientation::OrientOptions oo = o.orient;
  oo.tie_only_grid = std::min(o.tie_windows, oo.tie_points.max_grid);
  std::set<std::pair<int, int>> candidates;
  for (const pairs::PairCandidate& c : p.candidates)
    if (c.used) candidates.insert(std::minmax(c.view1, c.view2));
  for (const auto& [a, b] : p.orientation_pairs) {
    oo.pairs.emplace_back(index[a], index[b]);
    // A pair that only ties a view to the block.
    if (!candidates.count(std::minmax(a, b))) oo.tie_only_pairs.insert(oo.pairs.back());
  }
  // A reference DSM the DSMs are registered to later (DenseRegistration) is not the tie points'.
  oo.reference_dsm = DenseRegistration(o, p) ? "" : o.reference_dsm;
  r.result = orientation::Orient(r.images, oo);
  orientation::WriteOrientation(r.result, oo, dir);
  return r;
}

// The registration to `reference`: the sample DSMs `inputs` fused (per-cell median) and
// registered by the evaluation's least-squares 3D shift, composed after the relative orientation
// of `relative_dir` and written to `rpc_dir`.
core::Status RegisterFused(const RunOptions& o, const std::vector<std::string>& inputs,
                           const std::string& reference, const std::vector<std::string>& images,
                           const std::string& relative_dir, const std::string& work,
                           const std::string& rpc_dir, const tiling::EngineOptions& eo) {
  fusion::FusionOptions fo;
  fo.inputs = inputs;
  fo.out = (fs::path(work) / "sample_fused.tif").string();
  if (core::Result<fusion::FusionRun> f = fusion::RunFusion(fo, SubRun(eo)); !f.ok())
    return f.status();
  orientation::OrientOptions ro = o.orient;
  ro.orientation_dir = relative_dir;
  ro.reference_dsm = reference;
  ro.dsm = fo.out;
  ro.pairs.clear();
  const orientation::OrientResult registered = orientation::Orient(images, ro);
  orientation::WriteOrientation(registered, ro, rpc_dir);
  return core::Status::Ok();
}

// The selection by the sample (learned, or the heuristic's K) and the registration to it: the
// selected pairs' sample-extent DSMs fused and registered, the shift composed after the relative
// orientation of `relative_dir` and written to `rpc_dir`.
core::Status SelectAndRegister(const RunOptions& o, bool learned,
                               const std::vector<std::string>& images,
                               const std::string& relative_dir, const std::string& work,
                               const std::string& rpc_dir, const tiling::EngineOptions& eo,
                               RunPlan& p) {
  const std::vector<int> scored = UsedCandidates(p.candidates);
  core::Result<std::map<int, std::string>> sample_dsms =
      ScoreOnSample(o, p, scored, relative_dir, work, eo);
  if (!sample_dsms.ok()) return sample_dsms.status();
  if (learned) {
    if (core::Status s = pairs::RankBySample(p.candidates, o.selection); !s.ok()) return s;
  } else if (core::Status s = pairs::RankHeuristic(p.candidates, o.selection); !s.ok()) {
    return s;
  }
  // The registration surface: the best `registration_pairs` of the ranking with a sample DSM (not
  // the K fused: the corrected RPCs, and so every pair DSM, do not depend on K).
  std::vector<std::string> inputs;
  for (size_t r = 0;
       r < p.candidates.size() && inputs.size() < static_cast<size_t>(o.registration_pairs); ++r)
    for (size_t k = 0; k < p.candidates.size(); ++k)
      if (p.candidates[k].rank == static_cast<int>(r) && sample_dsms->count(static_cast<int>(k)))
        inputs.push_back(sample_dsms->at(static_cast<int>(k)));
  if (inputs.empty())
    return core::Status::Failure("--lidar-sample " + o.lidar_sample +
                                 ": no selected pair has a DSM over the sample");
  return RegisterFused(o, inputs, o.lidar_sample, images, relative_dir, work, rpc_dir, eo);
}

// The reference DSM's cells under the registration window p.sample_extent (a reference DSM may
// be a whole scene).
core::Result<evaluation::DemGrid> ReferenceUnderWindow(const std::string& reference,
                                                       const RunPlan& p) {
  const std::array<double, 4>& w = *p.sample_extent;
  evaluation::DemGrid over;
  over.z = core::Raster<float>(static_cast<int64_t>(std::round((w[2] - w[0]) / p.resolution)),
                               static_cast<int64_t>(std::round((w[3] - w[1]) / p.resolution)));
  over.transform = core::GeoTransform{w[0], p.resolution, 0, w[3], 0, -p.resolution};
  over.wkt = p.grid.wkt;
  core::Result<evaluation::DemGrid> r = evaluation::LoadDemOver(reference, &over, 0);
  if (!r.ok()) return core::Status::Failure("--reference-dsm " + r.message());
  return r;
}

// The registration to --reference-dsm over its window (DenseRegistration): the best
// registration_pairs prepared pairs (the heuristic's, whatever K) made over p.sample_extent with
// the relative orientation, side by side as the sample DSMs are, then RegisterFused to the
// reference's cells under the window (p.reference_window, read by the plan; written to `work`).
core::Status RegisterToReferenceWindow(const RunOptions& o, const std::vector<std::string>& images,
                                       const std::string& relative_dir, const std::string& work,
                                       const std::string& rpc_dir, const tiling::EngineOptions& eo,
                                       const RunPlan& p) {
  std::vector<int> pairs = UsedCandidates(p.candidates);
  if (pairs.size() > static_cast<size_t>(o.registration_pairs))
    pairs.resize(static_cast<size_t>(o.registration_pairs));
  const std::vector<std::string> outs = SampleDsmPaths(p, pairs, work);
  std::vector<core::Result<dsm::DsmRun>> runs(pairs.size(), core::Status::Failure(""));
  const SideBySide side = SideBySideOptions(eo, pairs.size());
  auto make = [&](size_t i, const tiling::EngineOptions& e) {
    runs[i] = dsm::RunDsm(PairOptions(o, p, p.candidates[static_cast<size_t>(pairs[i])],
                                      relative_dir, *p.sample_extent, outs[i], false),
                          e);
  };
  tbb::task_arena arena(side.at_once);
  arena.execute([&] { tiling::ParallelFor(pairs.size(), [&](size_t i) { make(i, side.share); }); });
  std::vector<std::string> inputs;
  for (size_t i = 0; i < pairs.size(); ++i) {
    if (!runs[i].ok() && side.at_once > 1) make(i, side.whole);
    if (runs[i].ok())
      inputs.push_back(outs[i]);
    else
      core::LogWarn("run", "pair {}: no DSM over the registration window: {}",
                    PairName(p, p.candidates[static_cast<size_t>(pairs[i])]), runs[i].message());
  }
  if (inputs.empty())
    return core::Status::Failure("--reference-dsm " + o.reference_dsm +
                                 ": no selected pair has a DSM over the registration window");
  const evaluation::DemGrid* ref = p.reference_window.get();
  core::GeoTiffOptions go;
  go.wkt = ref->wkt;
  go.transform = ref->transform;
  go.nodata = std::numeric_limits<double>::quiet_NaN();
  const std::string cut = (fs::path(work) / "reference_window.tif").string();
  if (core::Status s = core::WriteGeoTiff(cut, ref->z, go); !s.ok()) return s;
  return RegisterFused(o, inputs, cut, images, relative_dir, work, rpc_dir, eo);
}

int MostNadirUsedView(const RunPlan& p, const std::vector<int>& used) {
  int best = -1;
  for (const int k : used)
    for (const int v :
         {p.candidates[static_cast<size_t>(k)].view1, p.candidates[static_cast<size_t>(k)].view2})
      if (best < 0 || p.views[static_cast<size_t>(v)].look.incidence_deg <
                          p.views[static_cast<size_t>(best)].look.incidence_deg)
        best = v;
  return best;
}

// Valid and hole-filled cells of the written products, read back in strips. Returns the FNV-1a
// 64 of the DSM's pixels: what identifies the orthophoto's input for its resume.
uint64_t CountCells(const std::string& dsm_path, const std::string& count_path, RunResult& res) {
  uint64_t hash = tiling::Fnv1a64("");
  const core::Dataset d = core::Dataset::Open(dsm_path).value();
  const core::Dataset c = core::Dataset::Open(count_path).value();
  for (int64_t y = 0; y < d.height(); y += 256) {
    const core::Window w{0, y, d.width(), std::min<int64_t>(256, d.height() - y)};
    const core::Raster<float> a = d.ReadFloat(w, 1, kNanF), b = c.ReadFloat(w, 1, kNanF);
    hash = tiling::Fnv1a64({reinterpret_cast<const char*>(a.data()), a.bytes()}, hash);
    for (size_t i = 0; i < a.size(); ++i) {
      res.valid_cells += std::isfinite(a.data()[i]) ? 1 : 0;
      res.filled_cells += std::isfinite(a.data()[i]) && b.data()[i] == 0 ? 1 : 0;
    }
  }
  res.cells = d.width() * d.height();
  return hash;
}

// The orthophoto of the guide view on the fused DSM, DIR/ortho.tif. Its resume journal is keyed
// by the dense pass's settings and the DSM's pixels (`dsm_hash`), all it depends on.
core::Result<tiling::RunReport> WriteOrtho(const RunOptions& o, const RunPlan& p,
                                           const std::string& dsm_path, const std::string& dir,
                                           const std::string& work, const tiling::EngineOptions& eo,
                                           uint64_t dsm_hash) {
  ortho::OrthoOptions oo;
  oo.image = o.images[static_cast<size_t>(p.guide_view)];
  oo.all_bands = true;  // the orthophoto keeps the colours
  oo.dem = dsm_path;
  oo.out = (fs::path(dir) / "ortho.tif").string();
  oo.orientation = (fs::path(dir) / "rpc").string();
  oo.report = (fs::path(work) / "ortho.report.json").string();
  tiling::EngineOptions oe = eo;
  oe.label = "run ortho";  // its own progress bar (terminal) or log lines
  oe.settings = fmt::format("run ortho; dense {}; dsm {:016x}", eo.settings, dsm_hash);
  return ortho::RunOrtho(oo, oe);
}

// What the dense pass's tiles depend on beyond the grid, tile size and layers (which the journal
// holds itself): the caller's settings (the effective config), the plan (AOI, grid, heights,
// orientation pairs, guide view), the fused pairs and the corrected RPCs the stages read (the
// .RPB files; orientation.json holds timings). A resume where any of them differs is refused.
std::string DenseSettings(const tiling::EngineOptions& eo, const RunPlan& p,
                          const std::string& rpc_dir) {
  std::string s = "run dense; " + eo.settings + "; plan " + p.ToJson().dump() + "; pairs";
  for (const int k : p.used) s += " " + PairName(p, p.candidates[static_cast<size_t>(k)]);
  std::vector<fs::path> files;
  for (const fs::directory_entry& e : fs::directory_iterator(rpc_dir))
    if (e.is_regular_file() && e.path().extension() == ".RPB") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  for (const fs::path& f : files) {
    std::ifstream in(f, std::ios::binary);
    s += "; " + f.filename().string() + " " +
         std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  return s;
}

// For a resume: whether DIR/dsm.tif and count.tif can be taken as they are (both committed by a
// dense pass with the settings hash `hash`, and no journal left: a journal means tiles to
// compute or failed tiles to retry). A dsm.tif made with other settings refuses the resume.
core::Result<bool> DenseProductsDone(const std::string& dsm_path, const std::string& count_path,
                                     const std::string& hash) {
  std::error_code ec;
  if (fs::exists(tiling::TileJournal::PathFor(dsm_path), ec)) return false;
  for (const std::string& path : {dsm_path, count_path}) {
    if (!fs::exists(path, ec)) return false;
    core::Result<core::Dataset> d = core::Dataset::Open(path);
    if (!d.ok()) return false;
    const auto md = d->metadata();
    const auto it = md.find("SAT2DSM_RUN_SETTINGS");
    if (it == md.end() || it->second != hash)
      return core::Status::Failure(
          path +
          ": cannot resume: it was made with other settings; rerun with the same settings, or "
          "without --resume to start afresh");
  }
  return true;
}

// The evaluation's figures of `dsm_path` against `truth` (least squares, 6 m blunders).
core::Result<nlohmann::json> AccuracyAgainst(const std::string& dsm_path, const std::string& truth,
                                             const std::string& error_tif) {
  // The DSM only under the truth: a whole-scene DSM against a 1 km truth reads 1 km.
  core::Result<evaluation::DemGrid> t = evaluation::LoadDem(truth);
  if (!t.ok()) return core::Status::Failure("--truth " + truth + ": " + t.message());
  core::Result<evaluation::DemGrid> d = evaluation::LoadDemOver(dsm_path, &*t);
  if (!d.ok()) return d.status();
  return AccuracyAgainst(*d, *t, error_tif, evaluation::AlignMethod::kLeastSquares);
}

core::Result<nlohmann::json> AccuracyAgainst(const evaluation::DemGrid& dsm,
                                             const evaluation::DemGrid& truth,
                                             const std::string& error_tif,
                                             evaluation::AlignMethod method) {
  evaluation::EvaluateOptions eval;
  eval.align.method = method;
  core::Result<evaluation::Evaluation> e = evaluation::Evaluate(dsm, truth, eval);
  if (!e.ok()) return core::Status::Failure("--truth " + truth.name + ": " + e.message());
  if (!error_tif.empty())
    if (core::Status s = evaluation::WriteErrorTiff(*e, truth, error_tif); !s.ok()) return s;
  return evaluation::ToJson(*e, truth, eval);
}

core::Result<PairBranches> MakePairBranches(const RunOptions& o, const RunPlan& p,
                                            const std::vector<int>& used,
                                            const std::string& rpc_dir,
                                            const tiling::EngineOptions& eo,
                                            tiling::Engine& engine) {
  PairBranches b;
  // The pairs' plans are independent (each reads samples of its two images for the stretch,
  // most of the time between the registration and the first tile): made side by side.
  std::vector<dsm::DsmOptions> options;
  for (const int k : used)
    options.push_back(
        PairOptions(o, p, p.candidates[static_cast<size_t>(k)], rpc_dir, p.aoi, "(graph)", true));
  std::vector<std::optional<core::Result<dsm::DsmPlan>>> plans(used.size());
  tbb::task_arena arena(eo.threads > 0 ? eo.threads : tbb::task_arena::automatic);
  arena.execute([&] {
    tiling::ParallelFor(used.size(), [&](size_t i) { plans[i] = dsm::PlanDsm(options[i]); });
  });
  for (size_t i = 0; i < used.size(); ++i) {
    const pairs::PairCandidate& c = p.candidates[static_cast<size_t>(used[i])];
    const dsm::DsmOptions& d = options[i];
    core::Result<dsm::DsmPlan>& plan = *plans[i];
    if (!plan.ok()) return core::Status::Failure("pair " + PairName(p, c) + ": " + plan.message());
    for (const int v : {c.view1, c.view2})
      if (!b.source_of_view.count(v)) {
        core::Result<std::unique_ptr<tiling::RasterSource>> s =
            tiling::RasterSource::Open(o.images[static_cast<size_t>(v)], o.band, eo.block_size);
        if (!s.ok()) return s.status();
        b.source_of_view[v] = engine.AddSource(std::move(s).value());
      }
    b.stages.push_back(std::make_unique<dsm::PairDsmStage>(
        std::move(plan).value(), d, b.source_of_view.at(c.view1), b.source_of_view.at(c.view2)));
  }
  return b;
}

GuideView GuideFor(const RunPlan& p, const std::vector<int>& used, const PairBranches& b,
                   int source) {
  const int v = MostNadirUsedView(p, used);
  for (size_t i = 0; i < used.size(); ++i) {
    const pairs::PairCandidate& c = p.candidates[static_cast<size_t>(used[i])];
    if (c.view1 != v && c.view2 != v) continue;
    const dsm::DsmPlan& plan = b.stages[i]->plan();
    return GuideView{c.view1 == v ? *plan.camera1 : *plan.camera2,
                     source,
                     p.extents[static_cast<size_t>(v)],
                     plan.stretch_lo,
                     plan.stretch_gain,
                     p.stems[static_cast<size_t>(v)]};
  }
  throw std::logic_error("GuideFor: the guide view is in none of the pairs");  // v is in one
}

GuideView WithSmoothing(GuideView g, double sigma) {
  g.smooth_sigma = sigma;
  return g;
}

FusionTail::FusionTail(const RunOptions& o, const RunPlan& p, GuideView guide)
    : fusion(o.fusion, o.adaptive, p.grid, WithSmoothing(std::move(guide), o.guide_sigma), p.h_min,
             p.h_max,
             SurfaceRules{o.fill_radius, o.fill_max_step_m, o.raised_step_m, o.raised_radius,
                          o.raised_min_count, o.step_guard_m, o.step_guard_radius}) {}

void FusionTail::Attach(tiling::Pipeline& pipeline) const {
  pipeline.fusion = &fusion;
  pipeline.post.clear();
}

core::Result<std::unique_ptr<DenseGraph>> BuildDenseGraph(const RunOptions& o, const RunPlan& p,
                                                          const std::string& rpc_dir,
                                                          const tiling::EngineOptions& eo,
                                                          tiling::Engine& engine) {
  auto g = std::make_unique<DenseGraph>();
  core::Result<PairBranches> b = MakePairBranches(o, p, p.used, rpc_dir, eo, engine);
  if (!b.ok()) return b.status();
  g->branches = std::move(b).value();
  g->tail = std::make_unique<FusionTail>(
      o, p, GuideFor(p, p.used, g->branches, g->branches.source_of_view.at(p.guide_view)));
  for (const auto& s : g->branches.stages) g->pipeline.branches.push_back(s.get());
  g->tail->Attach(g->pipeline);
  return g;
}

bool LearnedRanking(const RunOptions& o) {
  return o.ranking == "learned" || (o.ranking.empty() && !o.lidar_sample.empty());
}

bool DenseRegistration(const RunOptions& o, const RunPlan& p) {
  return !o.lidar_sample.empty() || (!o.reference_dsm.empty() && p.sample_extent.has_value());
}

int PreparedCandidates(const RunOptions& o, bool learned) {
  return std::max(learned ? o.ranked_candidates : o.selection.pairs, o.oriented_candidates);
}

core::Result<RunPlan> PlanRun(const RunOptions& o, bool learned) {
  core::Result<RunPlan> planned = PlanViews(o);
  if (!planned.ok()) return planned.status();
  RunPlan p = std::move(planned).value();
  pairs::PairSelectionOptions sel = o.selection;
  sel.pairs = PreparedCandidates(o, learned);
  if (core::Status s = pairs::RankHeuristic(p.candidates, sel); !s.ok()) return s;
  if (!o.lidar_sample.empty()) {
    core::Result<std::array<double, 4>> e = SampleExtent(o.lidar_sample, p);
    if (!e.ok()) return e.status();
    p.sample_extent = *e;
  } else if (!o.reference_dsm.empty()) {
    core::Result<std::array<double, 4>> w =
        ReferenceWindow(o.reference_dsm, o.registration_window_m, p);
    if (!w.ok()) return w.status();
    p.sample_extent = *w;
    // A coarse reference (fewer than kMinReferenceCells per side under the window) keeps the tie
    // points' registration alone.
    core::Result<evaluation::DemGrid> ref = ReferenceUnderWindow(o.reference_dsm, p);
    if (!ref.ok()) return ref.status();
    if (ref->width() < kMinReferenceCells || ref->height() < kMinReferenceCells) {
      core::LogInfo("run",
                    "--reference-dsm {}: {} x {} cells under the {:.0f} x {:.0f} m registration "
                    "window, too coarse for a DSM registration (>= {} per side): the tie points' "
                    "registration stands",
                    o.reference_dsm, ref->width(), ref->height(), (*w)[2] - (*w)[0],
                    (*w)[3] - (*w)[1], kMinReferenceCells);
      p.sample_extent.reset();
    } else {
      p.reference_window = std::make_shared<const evaluation::DemGrid>(std::move(ref).value());
    }
  }
  core::Result<std::vector<std::pair<int, int>>> tied =
      pairs::OrientationPairs(p.candidates, static_cast<int>(o.images.size()), sel);
  if (!tied.ok()) return tied.status();
  p.orientation_pairs = *tied;
  return p;
}

core::Status CreateFolder(const std::string& folder, const std::string& out_dir) {
  std::error_code ec;
  fs::create_directories(folder, ec);
  if (ec)
    return core::Status::Failure(
        fmt::format("{}: cannot create the output folder ({}); choose a writable --out DIR",
                    out_dir, ec.message()));
  return core::Status::Ok();
}

core::Result<core::FolderLock> CreateAndLockOutput(const std::string& out_dir,
                                                   const std::string& work) {
  if (core::Status s = CreateFolder(out_dir, out_dir); !s.ok()) return s;
  core::Result<core::FolderLock> lock = core::FolderLock::Acquire(out_dir);
  if (!lock.ok()) return lock.status();
  if (core::Status s = CreateFolder(work, out_dir); !s.ok()) return s;
  return lock;
}

Oriented OrientAndHeights(const RunOptions& o, const std::string& relative_dir, RunPlan& p) {
  Oriented oriented = OrientUsedViews(o, p, relative_dir);
  std::vector<core::RpcCamera> corrected;
  for (size_t i = 0; i < oriented.images.size(); ++i)
    corrected.emplace_back(oriented.result.corrected[i], oriented.images[i]);
  HeightsFromTiePoints(o, oriented.result, corrected, p);
  core::LogInfo("run", "heights [{:.1f}, {:.1f}] m from {} ({} tie points)", p.h_min, p.h_max,
                p.height_source, p.tie_points);
  return oriented;
}

core::Status SelectPairs(const RunOptions& o, bool learned, const std::vector<std::string>& images,
                         const std::string& relative_dir, const std::string& work,
                         const std::string& rpc_dir, const tiling::EngineOptions& eo, RunPlan& p) {
  if (!o.lidar_sample.empty()) {
    if (core::Status st = SelectAndRegister(o, learned, images, relative_dir, work, rpc_dir, eo, p);
        !st.ok())
      return st;
  } else {
    // The registration pairs are the prepared candidates' best, whatever K.
    if (DenseRegistration(o, p))
      if (core::Status st =
              RegisterToReferenceWindow(o, images, relative_dir, work, rpc_dir, eo, p);
          !st.ok())
        return st;
    if (PreparedCandidates(o, learned) != o.selection.pairs)
      if (core::Status s = pairs::RankHeuristic(p.candidates, o.selection); !s.ok()) return s;
  }
  p.used = UsedCandidates(p.candidates);
  return core::Status::Ok();
}

std::vector<tiling::WriterOptions> ProductWriters(const RunOptions& o) {
  tiling::WriterOptions dsm_writer, count_writer;
  dsm_writer.nodata = count_writer.nodata = std::numeric_limits<double>::quiet_NaN();
  dsm_writer.metadata["SAT2DSM_PRODUCT"] = "dsm";
  dsm_writer.metadata["SAT2DSM_HEIGHTS"] = "metres above the WGS84 ellipsoid";
  dsm_writer.metadata["SAT2DSM_FUSION"] =
      o.fusion == fusion::FusionMethod::kAdaptive ? "adaptive median" : "median";
  count_writer.metadata["SAT2DSM_PRODUCT"] =
      "count: pairs with a height per cell (0 with a height in the DSM: hole-filled)";
  return {dsm_writer, count_writer};
}

// report.json.
nlohmann::json ReportJson(const RunOptions& o, bool learned,
                          const orientation::OrientResult& oriented, const dsm::StepSeconds& steps,
                          const nlohmann::json& pairs_json, const RunResult& res) {
  const RunPlan& p = res.plan;
  const double km2 = (p.aoi[2] - p.aoi[0]) * (p.aoi[3] - p.aoi[1]) * 1e-6;
  nlohmann::json j;
  j["command"] = "run";
  j["images"] = o.images;
  j["plan"] = p.ToJson();
  j["pairs"] = pairs_json;
  j["ranking"] = learned ? "learned" : "heuristic";
  j["fusion"] = {{"method", o.fusion == fusion::FusionMethod::kAdaptive ? "adaptive" : "median"},
                 {"radius_cells", o.adaptive.radius},
                 {"sigma_s_cells", o.adaptive.sigma_s},
                 {"sigma_c", o.adaptive.sigma_c},
                 {"gamma", o.adaptive.gamma},
                 {"min_count", o.adaptive.min_count},
                 {"height_guard_m", o.adaptive.height_guard_m},
                 {"fill_radius_cells", o.fill_radius},
                 {"fill_max_step_m", o.fill_max_step_m},
                 {"raised_step_m", o.raised_step_m},
                 {"raised_radius_cells", o.raised_radius},
                 {"raised_min_count", o.raised_min_count},
                 {"step_guard_m", o.step_guard_m},
                 {"step_guard_radius_cells", o.step_guard_radius},
                 {"guide_sigma_cells", o.guide_sigma}};
  j["orientation"] = {{"tie_point_seconds", oriented.tie_point_seconds},
                      {"adjustment_seconds", oriented.adjustment_seconds},
                      {"pairs_matched", oriented.pairs.size()}};
  j["engine"] = res.report.ToJson();
  // A resumed run: the dense tiles and orthophoto tiles taken from the interrupted run (the
  // planning phases are recomputed; they are deterministic and their outputs are in the hash).
  j["resume"] = {{"dense_tiles_skipped", res.report.tiles_skipped},
                 {"dense_tiles_computed", res.report.tiles - res.report.tiles_skipped},
                 {"ortho_tiles_skipped", res.ortho_tiles_skipped}};
  j["phase_wall_seconds"] = res.phase_seconds;
  j["pair_step_cpu_seconds"] = steps.ToJson();
  j["wall_seconds"] = res.wall_seconds;
  j["area_km2"] = km2;
  j["km2_per_hour"] = res.km2_per_hour;
  j["peak_rss_bytes"] = tiling::PeakRssBytes();
  j["cells"] = res.cells;
  j["valid_cells"] = res.valid_cells;
  j["filled_cells"] = res.filled_cells;
  j["valid_fraction"] =
      res.cells ? static_cast<double>(res.valid_cells) / static_cast<double>(res.cells) : 0.0;
  if (!res.accuracy.is_null()) j["accuracy"] = res.accuracy;
  return j;
}

}  // namespace detail

core::Status RunOptions::Validate() const {
  if (images.size() < 2)
    return core::Status::Failure(fmt::format(
        "run: {} image(s) given; a DSM needs at least 2 images with RPCs", images.size()));
  if (out_dir.empty()) return core::Status::Failure("run: --out DIR is required");
  if (aoi_utm && aoi_lonlat)
    return core::Status::Failure("run: give the AOI once: --aoi-utm or --aoi-lonlat, not both");
  if (aoi_utm && epsg == 0)
    return core::Status::Failure("--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32611)");
  for (const auto* a : {&aoi_utm, &aoi_lonlat})
    if (*a && (!((**a)[2] > (**a)[0]) || !((**a)[3] > (**a)[1])))
      return core::Status::Failure(fmt::format("--aoi-{}: needs XMIN < XMAX and YMIN < YMAX",
                                               a == &aoi_utm ? "utm" : "lonlat"));
  if (resolution < 0 || !std::isfinite(resolution))
    return core::Status::Failure("--resolution must be a positive number of metres (0 = GSD)");
  if (core::Status s = selection.Validate(); !s.ok()) return s;
  if (!ranking.empty() && ranking != "heuristic" && ranking != "learned")
    return core::Status::Failure("--ranking '" + ranking + "': use heuristic or learned");
  if (ranking == "learned" && lidar_sample.empty())
    return core::Status::Failure("--ranking learned needs --lidar-sample FILE");
  if (registration_pairs < 1) return core::Status::Failure("registration.pairs must be 1 or more");
  if (oriented_candidates < 0)
    return core::Status::Failure("pairs.oriented_candidates must be 0 or more");
  if (ranked_candidates < selection.pairs)
    return core::Status::Failure(
        fmt::format("selection.ranked_candidates {} must be at least --pairs {}", ranked_candidates,
                    selection.pairs));
  if (!lidar_sample.empty() && !reference_dsm.empty())
    return core::Status::Failure(
        "run: give --lidar-sample or --reference-dsm, not both (both register the block)");
  if (core::Status s = adaptive.Validate(); !s.ok()) return s;
  if (core::Status s = pair.sgm.Validate(); !s.ok())
    return core::Status::Failure("matching: " + s.message());
  if (fill_radius < 0 || fill_radius > 32)
    return core::Status::Failure("--fill-radius must be 0..32 cells");
  if (!(fill_max_step_m >= 0))
    return core::Status::Failure("fusion.fill_max_step_m must be 0 or more metres");
  if (!(raised_step_m >= 0))
    return core::Status::Failure("fusion.raised_step_m must be 0 (off) or more metres");
  if (raised_radius < 1 || raised_radius > 16)
    return core::Status::Failure("fusion.raised_radius must be 1..16 cells");
  if (raised_min_count < 1)
    return core::Status::Failure("fusion.raised_min_count must be 1 or more heights");
  if (!(step_guard_m >= 0))
    return core::Status::Failure("fusion.step_guard_m must be 0 (off) or more metres");
  if (step_guard_radius < 1 || step_guard_radius > 16)
    return core::Status::Failure("fusion.step_guard_radius must be 1..16 cells");
  if (!(guide_sigma >= 0 && guide_sigma <= 8))
    return core::Status::Failure("fusion.guide_sigma must be 0 (off) to 8 cells");
  if (height_range && !((*height_range)[1] > (*height_range)[0]))
    return core::Status::Failure("--height-range HMIN HMAX: needs HMIN < HMAX (metres)");
  if (!(height_percentile >= 0 && height_percentile < 50) || !(height_margin_m >= 0) ||
      !(height_margin_fraction >= 0))
    return core::Status::Failure(
        "heights: percentile must be in [0, 50), margin_m and margin_fraction >= 0");
  for (const std::string* f : {&lidar_sample, &reference_dsm, &truth})
    if (!f->empty() && !fs::exists(*f))
      return core::Status::Failure(*f + ": no such file (given as a sample, reference or truth)");
  return core::Status::Ok();
}

nlohmann::json RunPlan::ToJson() const {
  nlohmann::json j;
  j["aoi"] = {
      {"xmin", aoi[0]}, {"ymin", aoi[1]}, {"xmax", aoi[2]}, {"ymax", aoi[3]}, {"epsg", epsg}};
  j["grid"] = {{"width", grid.width}, {"height", grid.height}, {"resolution_m", resolution}};
  j["heights"] = {
      {"min_m", h_min}, {"max_m", h_max}, {"source", height_source}, {"tie_points", tie_points}};
  if (sample_extent)  // the sample's extent, or the reference DSM's registration window
    j["registration_extent"] = {{"xmin", (*sample_extent)[0]},
                                {"ymin", (*sample_extent)[1]},
                                {"xmax", (*sample_extent)[2]},
                                {"ymax", (*sample_extent)[3]}};
  j["orientation_pairs"] = nlohmann::json::array();
  for (const auto& [a, b] : orientation_pairs)
    j["orientation_pairs"].push_back(
        {stems[static_cast<size_t>(a)], stems[static_cast<size_t>(b)]});
  j["guide_view"] = guide_view >= 0 ? nlohmann::json(stems[static_cast<size_t>(guide_view)])
                                    : nlohmann::json(nullptr);
  return j;
}

namespace {

// The files of a run under --out.
struct RunPaths {
  explicit RunPaths(const std::string& out)
      : dir(out),
        work(dir / "work"),
        rpc_dir(dir / "rpc"),
        dsm((dir / "dsm.tif").string()),
        count((dir / "count.tif").string()),
        ortho((dir / "ortho.tif").string()) {}
  fs::path dir, work, rpc_dir;
  std::string dsm, count, ortho;
};

// What the dense pass leaves for the later phases.
struct DensePass {
  std::string settings;    // what made the dense products (their hash is in their metadata)
  bool resumed = false;    // --resume: the products were complete with these settings; kept
  dsm::StepSeconds steps;  // CPU seconds of the pair steps, summed over the branches
};

dsm::StepSeconds SumStepSeconds(const detail::PairBranches& branches) {
  dsm::StepSeconds steps;
  for (const auto& s : branches.stages) {
    const dsm::StepSeconds q = s->step_seconds();
    steps.rectify += q.rectify, steps.resample += q.resample, steps.match += q.match;
    steps.triangulate += q.triangulate, steps.rasterize += q.rasterize;
  }
  return steps;
}

// 2. Orientation: tie points of the pairs that need them, the bias bundle adjustment (and,
// with a reference DSM, the tie points' registration to it). 3. Selection and 4. registration to
// the sample (from the sample-extent DSMs: the full DSMs are computed once, with the registered
// RPCs). Sets res.plan's heights and used pairs.
core::Result<detail::Oriented> OrientAndSelect(const RunOptions& o, bool learned,
                                               const tiling::EngineOptions& eo, const RunPaths& f,
                                               RunResult& res) {
  RunPlan& p = res.plan;
  auto t0 = std::chrono::steady_clock::now();
  const std::string relative_dir =
      (detail::DenseRegistration(o, p) ? f.work / "relative" : f.rpc_dir).string();
  core::LogInfo("run", "orientation: tie points of {} pairs, bias adjustment",
                p.orientation_pairs.size());
  detail::Oriented oriented = detail::OrientAndHeights(o, relative_dir, p);
  res.phase_seconds["orientation"] = Since(t0);

  t0 = std::chrono::steady_clock::now();
  if (core::Status st = detail::SelectPairs(o, learned, oriented.images, relative_dir,
                                            f.work.string(), f.rpc_dir.string(), eo, p);
      !st.ok())
    return st;
  res.phase_seconds["selection_registration"] = Since(t0);
  return oriented;
}

// 5. The dense graph (one branch per selected pair, the fusion node, the hole fill) run into the
// DSM and its count layer, or on --resume the complete products of an interrupted run kept;
// fills res.report.
core::Result<DensePass> RunDensePass(const RunOptions& o, const tiling::EngineOptions& eo,
                                     const RunPaths& f, tiling::Engine& engine, RunResult& res) {
  RunPlan& p = res.plan;
  p.guide_view = detail::MostNadirUsedView(p, p.used);
  core::Result<std::unique_ptr<detail::DenseGraph>> graph =
      detail::BuildDenseGraph(o, p, f.rpc_dir.string(), eo, engine);
  if (!graph.ok()) return graph.status();
  DensePass d;
  d.settings = detail::DenseSettings(eo, p, f.rpc_dir.string());
  const std::string hash = fmt::format("{:016x}", tiling::Fnv1a64(d.settings));
  std::vector<tiling::WriterOptions> writers = detail::ProductWriters(o);
  writers[0].metadata["SAT2DSM_RUN_SETTINGS"] = writers[1].metadata["SAT2DSM_RUN_SETTINGS"] = hash;
  core::Result<bool> done = false;
  if (eo.resume) done = detail::DenseProductsDone(f.dsm, f.count, hash);
  if (!done.ok()) return done.status();
  core::Result<tiling::RunReport> r = tiling::RunReport{};
  if (*done) {
    // Killed after the dense pass: its products are complete and were made with these settings.
    core::LogInfo("run", "resume: {} and {} are complete with these settings; kept", f.dsm,
                  f.count);
    r->tiles = r->tiles_skipped =
        tiling::TileGrid(p.grid.width, p.grid.height, eo.tile_size).count();
    r->tile_size = eo.tile_size;
  } else {
    engine.set_settings(d.settings);
    r = engine.RunToFiles((*graph)->pipeline, p.grid, {f.dsm, f.count}, writers);
  }
  if (!r.ok()) return r.status();
  res.report = *r;
  d.resumed = *done;
  d.steps = SumStepSeconds((*graph)->branches);
  return d;
}

// 6. The orthophoto of the guide view on the fused DSM (`dsm_hash`: its cells' hash).
core::Status WriteOrthoPhase(const RunOptions& o, const tiling::EngineOptions& eo,
                             const RunPaths& f, const DensePass& dense, uint64_t dsm_hash,
                             RunResult& res) {
  // The orthophoto resumes only on dense products taken as they were: a dense pass that computed
  // tiles now made a DSM that no earlier orthophoto tile was made from.
  tiling::EngineOptions ortho_eo = eo;
  ortho_eo.settings = dense.settings;
  ortho_eo.resume = eo.resume && dense.resumed;
  core::Result<tiling::RunReport> ortho =
      detail::WriteOrtho(o, res.plan, f.dsm, f.dir.string(), f.work.string(), ortho_eo, dsm_hash);
  if (!ortho.ok()) return ortho.status();
  res.ortho_tiles_skipped = ortho->tiles_skipped;
  return core::Status::Ok();
}

// Per-pair DSMs on request (one more pass per pair, on the same grid) in pairs/.
core::Status WritePairDsms(const RunOptions& o, const tiling::EngineOptions& eo, const RunPaths& f,
                           const RunPlan& p) {
  std::error_code ec;
  fs::create_directories(f.dir / "pairs", ec);
  for (const int k : p.used) {
    const pairs::PairCandidate& c = p.candidates[static_cast<size_t>(k)];
    const std::string out = (f.dir / "pairs" / (detail::PairName(p, c) + ".tif")).string();
    if (core::Result<dsm::DsmRun> d =
            dsm::RunDsm(detail::PairOptions(o, p, c, f.rpc_dir.string(), p.aoi, out, false),
                        detail::SubRun(eo));
        !d.ok())
      return d.status();
  }
  return core::Status::Ok();
}

// pairs.json, report.html and report.json (the last file written: a run without it is
// incomplete); the wall time and the area rate in res first, report.json's contents in res.json.
core::Status WriteReports(const RunOptions& o, bool learned, const detail::Oriented& oriented,
                          const dsm::StepSeconds& steps, const RunPaths& f,
                          std::chrono::steady_clock::time_point t_start, RunResult& res) {
  const RunPlan& p = res.plan;
  res.wall_seconds = Since(t_start);
  const double km2 = (p.aoi[2] - p.aoi[0]) * (p.aoi[3] - p.aoi[1]) * 1e-6;
  res.km2_per_hour = res.wall_seconds > 0 ? km2 / (res.wall_seconds / 3600.0) : 0;
  nlohmann::json pairs_json = pairs::ToJson(p.views, p.candidates);
  if (core::Status s = tiling::WriteReportJson((f.dir / "pairs.json").string(), "", pairs_json);
      !s.ok())
    return s;
  const nlohmann::json j = detail::ReportJson(o, learned, oriented.result, steps, pairs_json, res);
  res.json = j;
  const std::string html = (f.dir / "report.html").string();
  const auto t0 = std::chrono::steady_clock::now();
  if (core::Status s = report::WriteRunReportHtml({f.dsm, f.ortho, f.count, o.truth, j}, html);
      !s.ok())
    return s;
  core::LogInfo("run", "{} in {:.2f} s", html, Since(t0));
  core::RemoveUnlessKept keep_html(html);
  if (core::Status s = tiling::WriteReportJson((f.dir / "report.json").string(), "", j); !s.ok())
    return s;
  keep_html.Keep();
  return core::Status::Ok();
}

}  // namespace

core::Result<RunResult> RunMultiView(const RunOptions& o, const tiling::EngineOptions& eo) {
  const auto t_start = std::chrono::steady_clock::now();
  if (core::Status s = o.Validate(); !s.ok()) return s;
  RunResult res;
  // The engine first: it holds GDAL's cache inside the memory plan through the planning reads.
  tiling::Engine engine(eo);

  // 1. Plan: views, AOI, grid, candidate pairs. Nothing is written before this succeeds.
  auto t0 = std::chrono::steady_clock::now();
  const bool learned = detail::LearnedRanking(o);
  core::Result<RunPlan> planned = detail::PlanRun(o, learned);
  if (!planned.ok()) return planned.status();
  RunPlan& p = res.plan;
  p = std::move(planned).value();
  res.phase_seconds["plan"] = Since(t0);

  const RunPaths f(o.out_dir);
  core::Result<core::FolderLock> lock = detail::CreateAndLockOutput(o.out_dir, f.work.string());
  if (!lock.ok()) return lock.status();

  core::Result<detail::Oriented> oriented = OrientAndSelect(o, learned, eo, f, res);
  if (!oriented.ok()) return oriented.status();

  t0 = std::chrono::steady_clock::now();
  core::Result<DensePass> dense = RunDensePass(o, eo, f, engine, res);
  if (!dense.ok()) return dense.status();
  // The products stay only when the run completes (its report.json is the last file written).
  core::RemoveUnlessKept keep_dsm(f.dsm), keep_count(f.count), keep_ortho(f.ortho);
  res.phase_seconds["dense"] = Since(t0);
  const uint64_t dsm_hash = detail::CountCells(f.dsm, f.count, res);

  t0 = std::chrono::steady_clock::now();
  if (core::Status s = WriteOrthoPhase(o, eo, f, *dense, dsm_hash, res); !s.ok()) return s;
  res.phase_seconds["ortho"] = Since(t0);
  if (o.keep_pair_dsms) {
    t0 = std::chrono::steady_clock::now();
    if (core::Status s = WritePairDsms(o, eo, f, p); !s.ok()) return s;
    res.phase_seconds["pair_dsms"] = Since(t0);
  } else {
    std::error_code ec;
    fs::remove_all(f.work, ec);  // sample DSMs, relative orientation
  }

  // Accuracy against the truth.
  if (!o.truth.empty()) {
    core::Result<nlohmann::json> acc = detail::AccuracyAgainst(f.dsm, o.truth);
    if (!acc.ok()) return acc.status();
    res.accuracy = *acc;
  }
  if (core::Status s = WriteReports(o, learned, *oriented, dense->steps, f, t_start, res); !s.ok())
    return s;
  keep_dsm.Keep();
  keep_count.Keep();
  keep_ortho.Keep();
  return res;
}

}  // namespace sat2dsm::stages::multiview

// The orientation stage end to end (see orientation.h).
#include "stages/orientation/orientation.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <numeric>
#include <set>
#include <sstream>
#include <utility>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_fit.h"
#include "core/rpc_io.h"
#include "tiling/parallel.h"
#include "tiling/progress.h"

namespace sat2dsm::orientation {
namespace {

nlohmann::json StatsJson(const ResidualStats& s) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  return {{"observations", s.observations},
          {"rms", num(s.rms_px)},
          {"median", num(s.median_px)},
          {"max", num(s.max_px)}};
}

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

ResidualStats StatsFromJson(const nlohmann::json& j) {
  auto num = [&](const char* k) {
    return j.contains(k) && j[k].is_number() ? j[k].get<double>() : core::kNaN;
  };
  ResidualStats s;
  s.observations = j.value("observations", 0);
  s.rms_px = num("rms"), s.median_px = num("median"), s.max_px = num("max");
  return s;
}

core::ImageCorrection CorrectionFromJson(const nlohmann::json& j) {
  core::ImageCorrection c;
  for (int r = 0; r < 2; ++r) {
    for (int k = 0; k < 2; ++k) c.a(r, k) = j.at("a").at(r).at(k).get<double>();
    c.b(r) = j.at("b").at(r).get<double>();
  }
  return c;
}

// Fills the tie points, the per-view results and the corrections of `r` (whose images and stems
// are set) from the orientation.json in `dir`, and keeps that JSON in r.previous.
void LoadPreviousOrientation(const std::string& dir, OrientResult& r) {
  namespace fs = std::filesystem;
  const fs::path path = fs::path(dir) / "orientation.json";
  std::ifstream f(path);
  if (!f)
    throw core::Error("orient: --orientation " + dir +
                      ": no orientation.json there; give the --out folder of an earlier "
                      "sat2dsm orient run");
  try {
    r.previous = nlohmann::json::parse(f);
    const nlohmann::json& images = r.previous.at("images");
    std::map<std::string, int> index;  // previous stem -> index in r
    std::string held;
    for (const nlohmann::json& im : images)
      held += (held.empty() ? "" : ", ") + im.at("stem").get<std::string>();
    if (images.size() != r.stems.size())
      throw core::Error(fmt::format(
          "orient: --orientation {}: its orientation.json holds {} images ({}), {} given; give "
          "the images that orientation was made from",
          dir, images.size(), held, r.stems.size()));
    for (size_t i = 0; i < r.stems.size(); ++i) index[r.stems[i]] = static_cast<int>(i);
    r.bundle.views.assign(r.stems.size(), ViewResult{});
    r.corrections.assign(r.stems.size(), core::ImageCorrection{});
    std::vector<bool> found(r.stems.size(), false);
    for (const nlohmann::json& im : images) {
      const std::string stem = im.at("stem").get<std::string>();
      const auto it = index.find(stem);
      if (it == index.end())
        throw core::Error("orient: --orientation " + dir + ": image '" + stem +
                          "' of its orientation.json is not among the given images (it holds: " +
                          held + "); give the images that orientation was made from");
      found[it->second] = true;
      ViewResult& v = r.bundle.views[it->second];
      v.excluded = im.at("excluded").get<bool>();
      v.reason = im.value("reason", "");
      v.correction = CorrectionFromJson(im.at("correction"));
      v.tie_points = im.value("tie_points", 0);
      v.before = StatsFromJson(im.at("residual_before_px"));
      v.after = StatsFromJson(im.at("residual_after_px"));
      r.corrections[it->second] = v.correction;
    }
    r.bundle.reference = index.at(r.previous.at("reference").get<std::string>());
    r.bundle.before = StatsFromJson(r.previous.at("residual_before_px"));
    r.bundle.after = StatsFromJson(r.previous.at("residual_after_px"));
    for (const nlohmann::json& jp : r.previous.at("pairs")) {
      PairTiePoints p;
      PairResult pr;
      p.image1 = pr.image1 = index.at(jp.at("image1").get<std::string>());
      p.image2 = pr.image2 = index.at(jp.at("image2").get<std::string>());
      for (const nlohmann::json& t : jp.at("tie_points")) {
        TieMatch m;
        m.p1 = {t.at(0).get<double>(), t.at(1).get<double>()};
        m.p2 = {t.at(2).get<double>(), t.at(3).get<double>()};
        m.height = t.at(4).get<double>();
        p.matches.push_back(m);
        pr.inlier.push_back(t.at(5).get<int>() != 0);
      }
      pr.tie_points = static_cast<int>(p.matches.size());
      pr.inliers = jp.value("inliers", 0);
      pr.parallax_before = StatsFromJson(jp.at("parallax_before_px"));
      pr.parallax_after = StatsFromJson(jp.at("parallax_after_px"));
      r.pairs.push_back(std::move(p));
      r.bundle.pairs.push_back(std::move(pr));
    }
  } catch (const nlohmann::json::exception& e) {
    throw core::Error("orient: --orientation " + dir + ": cannot read " + path.string() + " (" +
                      e.what() + "); give the --out folder of an earlier sat2dsm orient run");
  } catch (const std::out_of_range&) {
    throw core::Error("orient: --orientation " + dir + ": " + path.string() +
                      " names an image that is not among them; give the images that "
                      "orientation was made from");
  }
}

// A pair fixes only the cross-epipolar part of its relative bias, so a view is determined when it
// joins the block through two pairs (a chain of 5 pairs on 6 simulated views leaves 2.25 px of
// error, 9 pairs tying each view twice 0.07 px). Warns about the views `jobs` leaves short of that.
void WarnWeaklyTied(const std::vector<std::pair<int, int>>& jobs,
                    const std::vector<std::string>& stems) {
  std::vector<bool> in(stems.size(), false);
  in[jobs[0].first] = in[jobs[0].second] = true;
  for (bool grew = true; grew;) {
    grew = false;
    for (size_t v = 0; v < stems.size(); ++v) {
      int n = 0;
      for (const auto& [a, b] : jobs)
        n += (a == static_cast<int>(v) && in[b]) || (b == static_cast<int>(v) && in[a]);
      if (!in[v] && n >= 2) in[v] = grew = true;
    }
  }
  std::vector<std::string> weak;
  for (size_t v = 0; v < stems.size(); ++v)
    if (!in[v]) weak.push_back(stems[v]);
  if (!weak.empty())
    core::LogWarn("orientation",
                  "--pairs does not tie {} to the block by two pairs each: their biases along "
                  "the epipolar lines are left to the shift prior; add pairs (stages/pairs' "
                  "OrientationPairs builds such a set)",
                  fmt::join(weak, ", "));
}

// The pairs to match: OrientOptions::pairs, or every pair. A given set must connect all images,
// else the adjustment would have nothing tying some of them to the reference.
std::vector<std::pair<int, int>> PairJobs(const OrientOptions& o,
                                          const std::vector<std::string>& stems) {
  const int n = static_cast<int>(stems.size());
  std::vector<std::pair<int, int>> jobs = o.pairs;
  if (jobs.empty()) {
    for (int i = 0; i < n; ++i)
      for (int j = i + 1; j < n; ++j) jobs.emplace_back(i, j);
    return jobs;
  }
  std::vector<int> group(n);
  for (int i = 0; i < n; ++i) group[i] = i;
  auto find = [&](int v) {
    while (group[v] != v) v = group[v] = group[group[v]];
    return v;
  };
  for (const auto& [a, b] : jobs) {
    if (a < 0 || b < 0 || a >= n || b >= n || a == b)
      throw core::Error(
          fmt::format("orient: pair {}-{} is not a pair of two of the {} images (1-based numbers)",
                      a + 1, b + 1, n));
    group[find(b)] = find(a);
  }
  std::map<int, std::vector<std::string>> groups;
  for (int i = 0; i < n; ++i) groups[find(i)].push_back(stems[i]);
  if (groups.size() > 1) {
    std::string what;
    for (const auto& [root, members] : groups)
      what += fmt::format("{}{{{}}}", what.empty() ? "" : ", ", fmt::join(members, " "));
    throw core::Error(fmt::format(
        "orient: --pairs leaves the images in {} groups no pair ties together: {}; add a pair "
        "between each group and the others",
        groups.size(), what));
  }
  for (auto& [a, b] : jobs)
    if (a > b) std::swap(a, b);
  WarnWeaklyTied(jobs, stems);
  return jobs;
}

}  // namespace

core::Result<std::vector<std::pair<int, int>>> ParsePairList(const std::string& text, int images,
                                                             const std::string& option) {
  std::vector<std::pair<int, int>> out;
  std::stringstream ss(text);
  std::string entry;
  while (std::getline(ss, entry, ',')) {
    int a = 0, b = 0;
    char dash = 0;
    std::string rest;
    std::istringstream es(entry);
    const bool parsed = static_cast<bool>(es >> a >> dash >> b) && dash == '-' && !(es >> rest);
    if (!parsed || a < 1 || b < 1 || a > images || b > images || a == b)
      return core::Status::Failure(fmt::format(
          "{}: bad entry '{}': give pairs of two different image numbers from 1 to {} as I-J, "
          "comma-separated (e.g. 1-2,2-3)",
          option, entry, images));
    const std::pair<int, int> p{std::min(a, b) - 1, std::max(a, b) - 1};
    if (std::find(out.begin(), out.end(), p) != out.end())
      return core::Status::Failure(fmt::format("{}: pair '{}' is given twice", option, entry));
    out.push_back(p);
  }
  if (out.empty())
    return core::Status::Failure(option +
                                 ": no pair given; give I-J pairs of image numbers, e.g. 1-2,2-3");
  return out;
}

core::Status OrientOptions::Validate() const {
  if (core::Status s = tie_points.Validate(); !s.ok()) return s;
  if (core::Status s = registration.Validate(); !s.ok()) return s;
  if (!dsm.empty() && reference_dsm.empty())
    return core::Status::Failure("--dsm needs --reference-dsm: the surface to register it to");
  if (!dsm.empty() && orientation_dir.empty())
    return core::Status::Failure(
        "--dsm needs --orientation DIR: the orientation whose RPCs made the DSM (sat2dsm dsm "
        "--orientation DIR); the registration shift is composed after its corrections");
  if (threads < 0) return core::Status::Failure("threads must be >= 0 (0 = all cores)");
  if (tie_only_grid < 0 || tie_only_grid > tie_points.max_grid)
    return core::Status::Failure(fmt::format(
        "orientation.tie_windows {}: give 0 (as the other pairs) up to orientation.windows ({})",
        tie_only_grid, tie_points.max_grid));
  if (!pairs.empty() && !orientation_dir.empty())
    return core::Status::Failure(
        "--pairs chooses the pairs to match, but --orientation DIR matches nothing again (it "
        "takes DIR's tie points); drop one of them");
  if (!orientation_dir.empty() && reference_dsm.empty())
    return core::Status::Failure(
        "--orientation DIR re-registers an earlier orientation: give --reference-dsm (and "
        "--dsm to register a DSM instead of its tie points)");
  return bundle.Validate();
}

nlohmann::json OrientOptions::ToJson() const {
  const TiePointOptions& t = tie_points;
  const BundleOptions& b = bundle;
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  return {{"tie_points",
           {{"features", FeatureTypeName(t.feature)},
            {"window_size_px", t.window_size},
            {"margin_px", t.margin},
            {"max_grid", t.max_grid},
            {"tie_only_grid", tie_only_grid},
            {"max_features", t.max_features},
            {"detect_downsample", t.detect_downsample},
            {"ratio", t.ratio},
            {"ransac_threshold_px", t.ransac_threshold_px},
            {"pair_threshold_px", t.pair_threshold_px},
            {"min_window_inliers", t.min_window_inliers},
            {"max_matches_per_window", t.max_matches_per_window},
            {"max_height_hypotheses", t.max_height_hypotheses},
            {"percentile_low", t.percentile_low},
            {"percentile_high", t.percentile_high},
            {"prior_height_m", num(t.prior_height)}}},
          {"bundle",
           {{"model", Name(b.model)},
            {"loss", Name(b.loss)},
            {"loss_scale_px", b.loss_scale_px},
            {"gauge", Name(b.gauge)},
            {"outlier_floor_px", b.outlier_floor_px},
            {"outlier_sigmas", b.outlier_sigmas},
            {"outlier_rounds", b.outlier_rounds},
            {"min_tie_points", b.min_tie_points},
            {"min_pair_tie_points", b.min_pair_tie_points},
            {"on_weak_view", Name(b.on_weak_view)},
            {"shift_prior_px", b.shift_prior_px},
            {"affine_prior_px_per_kpx", b.affine_prior_px_per_kpx},
            {"max_iterations", b.max_iterations},
            {"track_merge_px", b.track_merge_px}}},
          {"pairs", pairs},
          {"orientation_from",
           orientation_dir.empty() ? nlohmann::json() : nlohmann::json(orientation_dir)},
          {"registration",
           {{"reference_dsm", reference_dsm},
            {"method", dsm.empty() ? "tie_points" : "dsm"},
            {"dsm", dsm.empty() ? nlohmann::json() : nlohmann::json(dsm)},
            {"blunder_m", registration.blunder_m},
            {"max_slope", registration.max_slope},
            {"max_iterations", registration.max_iterations},
            {"tolerance_m", registration.tolerance_m},
            {"min_points", registration.min_points}}}};
}

OrientResult Orient(const std::vector<std::string>& images, const OrientOptions& options) {
  options.Validate().ThrowIfError();
  if (images.size() < 2)
    throw core::Error("orient: needs at least 2 images, got " + std::to_string(images.size()) +
                      "; give two or more images of the same area");
  core::InitGdal();
  OrientResult r;
  r.images = images;
  std::vector<core::Dataset> ds;
  std::vector<core::RpcCamera> cams;
  std::set<std::string> seen;
  for (const std::string& path : images) {
    core::Result<core::Dataset> d = core::Dataset::Open(path);
    d.status().ThrowIfError();
    core::Result<core::RpcCamera> c = core::LoadRpcCamera(path);
    if (!c.ok()) throw core::Error("orient: " + c.message());
    const std::string stem = std::filesystem::path(path).stem().string();
    if (!seen.insert(stem).second)
      throw core::Error("orient: two images share the stem '" + stem +
                        "' and would write the same " + stem +
                        ".RPB; rename one or orient them separately");
    r.stems.push_back(stem);
    ds.push_back(std::move(d).value());
    cams.push_back(std::move(c).value());
  }
  BundleOptions bo = options.bundle;
  if (!options.reference.empty()) {
    bo.reference = -1;
    for (size_t i = 0; i < images.size(); ++i)
      if (options.reference == r.stems[i] || options.reference == images[i])
        bo.reference = static_cast<int>(i);
    if (bo.reference < 0)
      throw core::Error("orient: --reference '" + options.reference +
                        "' is none of the input images (give its file stem or path)");
  }
  if (bo.reference >= static_cast<int>(images.size()))
    throw core::Error("orient: reference index " + std::to_string(bo.reference) +
                      " out of range (" + std::to_string(images.size()) + " images)");

  if (!options.orientation_dir.empty()) {
    LoadPreviousOrientation(options.orientation_dir, r);
  } else {
    const auto t0 = std::chrono::steady_clock::now();
    const std::vector<std::pair<int, int>> jobs = PairJobs(options, r.stems);
    r.pairs.resize(jobs.size());
    // One pair per task; each task opens its own GDAL handles (a dataset is not safe to read
    // from two threads at once). Pairs are independent, so the result is the same for any
    // number of threads. Each worker takes the next pair of `order`, the pairs on all windows
    // first: the short tie-only ones then fill the end, instead of one long pair running alone.
    std::vector<bool> reduced(jobs.size());  // matched on tie_only_grid windows first
    for (size_t k = 0; k < jobs.size(); ++k)
      reduced[k] = options.tie_only_grid > 0 &&
                   options.tie_only_grid < options.tie_points.max_grid &&
                   options.tie_only_pairs.count(jobs[k]);
    std::vector<size_t> order(jobs.size());
    std::iota(order.begin(), order.end(), size_t{0});
    std::stable_partition(order.begin(), order.end(), [&](size_t k) { return !reduced[k]; });
    tiling::Progress progress("orientation tie points", static_cast<int64_t>(jobs.size()),
                              isatty(2) != 0, options.progress, "pairs");
    tbb::task_arena arena(options.threads > 0 ? options.threads : tbb::task_arena::automatic);
    std::atomic<size_t> next{0};
    arena.execute([&] {
      tiling::ParallelFor(static_cast<size_t>(arena.max_concurrency()), [&](size_t) {
        for (size_t n; (n = next.fetch_add(1)) < order.size();) {
          const size_t k = order[n];
          const auto [i, j] = jobs[k];
          const core::Dataset a = core::Dataset::Open(images[i]).value();
          const core::Dataset b = core::Dataset::Open(images[j]).value();
          TiePointOptions to = options.tie_points;
          if (reduced[k]) to.max_grid = options.tie_only_grid;
          PairTiePoints p = MatchPair(a, cams[i], b, cams[j], to);
          // Too few for a tie (a window on water, in a cloud): all the windows after all.
          if (reduced[k] && static_cast<int>(p.matches.size()) < options.bundle.min_tie_points)
            p = MatchPair(a, cams[i], b, cams[j], options.tie_points);
          p.image1 = i;
          p.image2 = j;
          core::LogInfo("orientation",
                        "pair {} - {}: {} tie points from {}/{} windows, median cross-epipolar "
                        "{:.3f} px, {:.2f} s",
                        r.stems[i], r.stems[j], p.matches.size(), p.windows_matched, p.windows,
                        p.median_cross_px, p.seconds);
          r.pairs[k] = std::move(p);
          progress.Tick();
        }
      });
    });
    progress.Finish();
    r.tie_point_seconds = Seconds(t0);

    std::vector<ViewInput> views;
    for (size_t i = 0; i < images.size(); ++i)
      views.push_back({&cams[i], ds[i].width(), ds[i].height(), r.stems[i]});
    const auto t1 = std::chrono::steady_clock::now();
    r.bundle = AdjustBundle(views, r.pairs, bo);
    r.adjustment_seconds = Seconds(t1);
    for (size_t i = 0; i < images.size(); ++i)
      r.corrections.push_back(r.bundle.views[i].correction);
  }

  // The cameras the tie points (or the DSM) were made with.
  std::vector<core::RpcCamera> adjusted = cams;
  for (size_t i = 0; i < images.size(); ++i) adjusted[i].set_correction(r.corrections[i]);
  if (!options.reference_dsm.empty()) {
    const auto t2 = std::chrono::steady_clock::now();
    r.registration =
        options.dsm.empty()
            ? RegisterToReference(TiePointsOnGround(adjusted, r.pairs, r.bundle),
                                  options.reference_dsm, adjusted, options.registration)
            : RegisterDsmToReference(options.dsm, options.reference_dsm, adjusted,
                                     options.registration);
    // Excluded views are not part of the adjusted block: their RPCs stay as given.
    for (size_t i = 0; i < images.size(); ++i) {
      if (r.bundle.views[i].excluded) continue;
      const Eigen::Vector2d d = r.registration->image_shift_px[i];
      r.corrections[i] = r.corrections[i].Then(core::ImageCorrection::Shift(d.x(), d.y()));
    }
    r.registration_seconds = Seconds(t2);
  }
  for (size_t i = 0; i < images.size(); ++i) {
    core::RpcCamera c = cams[i];
    c.set_correction(r.corrections[i]);
    double refit = 0;
    r.corrected.push_back(CorrectedRpcForImage(c, ds[i].width(), ds[i].height(), refit));
    r.refit_residual_px.push_back(refit);
  }
  return r;
}

core::RpcCoefficients CorrectedRpcForImage(const core::RpcCamera& cam, int64_t width,
                                           int64_t height, double& check_px) {
  check_px = 0;
  if (cam.correction().IsShift()) return cam.CorrectedCoefficients();
  const core::RpcCamera raw(cam.coefficients(), cam.source());
  auto sample = [&](int n, int nh, double offset, std::vector<Eigen::Vector3d>& ground,
                    std::vector<Eigen::Vector2d>& pixels) {
    for (int ih = 0; ih < nh; ++ih) {
      const double h = cam.min_height() + (cam.max_height() - cam.min_height()) * (ih + offset) /
                                              (nh - 1 + 2 * offset);
      for (int iy = 0; iy < n; ++iy) {
        for (int ix = 0; ix < n; ++ix) {
          const double col = width * (ix + offset) / (n - 1 + 2 * offset);
          const double row = height * (iy + offset) / (n - 1 + 2 * offset);
          const core::LocalizeResult g = raw.Localize(col, row, h);
          if (!g.converged) continue;
          ground.emplace_back(g.lon, g.lat, h);
          pixels.push_back(cam.correction().Apply({col, row}));
        }
      }
    }
  };
  std::vector<Eigen::Vector3d> ground, check_ground;
  std::vector<Eigen::Vector2d> pixels, check_pixels;
  sample(15, 7, 0.0, ground, pixels);
  sample(10, 4, 0.5, check_ground, check_pixels);
  core::Result<core::RpcFitResult> fit = core::FitRpc(ground, pixels);
  if (!fit.ok())
    throw core::Error("orient: cannot refit the affine-corrected RPC of " + cam.source() + ": " +
                      fit.message());
  core::RpcCoefficients out = fit->coefficients;
  const core::RpcCoefficients& in = cam.coefficients();
  out.min_lon = in.min_lon, out.min_lat = in.min_lat, out.max_lon = in.max_lon;
  out.max_lat = in.max_lat, out.err_bias = in.err_bias, out.err_rand = in.err_rand;
  const core::RpcCamera fitted(out, cam.source());
  for (size_t k = 0; k < check_ground.size(); ++k) {
    const Eigen::Vector3d& g = check_ground[k];
    check_px = std::max(check_px, (fitted.Project(g.x(), g.y(), g.z()) - check_pixels[k]).norm());
  }
  return out;
}

namespace {

// The previous orientation.json with the new registration composed in: corrections, RPB refit
// residuals, the registration shift per image (summed with an earlier one), the parameters.
nlohmann::json PatchPrevious(const OrientResult& r, const OrientOptions& options) {
  nlohmann::json j = r.previous;
  if (!j["registration"].is_null()) j["previous_registration"] = j["registration"];
  j["registration"] = r.registration ? ToJson(*r.registration) : nlohmann::json();
  const nlohmann::json params = options.ToJson();
  j["parameters"]["orientation_from"] = params["orientation_from"];
  j["parameters"]["registration"] = params["registration"];
  j["seconds"]["registration"] = r.registration_seconds;
  for (nlohmann::json& im : j["images"]) {
    const size_t i = static_cast<size_t>(
        std::find(r.stems.begin(), r.stems.end(), im["stem"].get<std::string>()) - r.stems.begin());
    const core::ImageCorrection& c = r.corrections[i];
    im["file"] = r.images[i];
    im["correction"] = {{"a", {{c.a(0, 0), c.a(0, 1)}, {c.a(1, 0), c.a(1, 1)}}},
                        {"b", {c.b(0), c.b(1)}}};
    im["refit_residual_px"] = r.refit_residual_px[i];
    if (r.registration && !r.bundle.views[i].excluded) {
      Eigen::Vector2d d = r.registration->image_shift_px[i];
      if (im["registration_shift_px"].is_array())
        d += Eigen::Vector2d(im["registration_shift_px"][0].get<double>(),
                             im["registration_shift_px"][1].get<double>());
      im["registration_shift_px"] = {d.x(), d.y()};
    }
  }
  return j;
}

}  // namespace

nlohmann::json ToJson(const OrientResult& r, const OrientOptions& options) {
  if (!r.previous.is_null()) return PatchPrevious(r, options);
  const BundleResult& b = r.bundle;
  nlohmann::json j;
  j["pixel_convention"] = "GDAL: (0,0) is the top-left corner of the first pixel";
  j["reference"] = r.stems[b.reference];
  j["parameters"] = options.ToJson();
  j["parameters"]["bundle"]["reference"] = r.stems[b.reference];
  j["residual_before_px"] = StatsJson(b.before);
  j["residual_after_px"] = StatsJson(b.after);
  j["tie_points_used"] = b.tie_points;
  j["tie_points_rejected"] = b.rejected;
  j["multi_view_tracks"] = b.tracks;
  j["solver"] = {{"iterations", b.iterations}, {"termination", b.termination}};
  j["seconds"] = {{"tie_points", r.tie_point_seconds},
                  {"adjustment", r.adjustment_seconds},
                  {"registration", r.registration_seconds}};
  j["registration"] = r.registration ? ToJson(*r.registration) : nlohmann::json();
  j["images"] = nlohmann::json::array();
  j["excluded"] = nlohmann::json::array();
  for (size_t i = 0; i < r.images.size(); ++i) {
    const ViewResult& v = b.views[i];
    // `corrections` is empty when the caller assembled the result from AdjustBundle alone.
    const core::ImageCorrection& c = i < r.corrections.size() ? r.corrections[i] : v.correction;
    const bool registered = r.registration && i < r.registration->image_shift_px.size();
    nlohmann::json im = {
        {"file", r.images[i]},
        {"stem", r.stems[i]},
        {"rpb", r.stems[i] + ".RPB"},
        {"excluded", v.excluded},
        {"correction",
         {{"a", {{c.a(0, 0), c.a(0, 1)}, {c.a(1, 0), c.a(1, 1)}}}, {"b", {c.b(0), c.b(1)}}}},
        {"bundle_shift_px", {v.correction.b(0), v.correction.b(1)}},
        {"registration_shift_px", registered ? nlohmann::json{r.registration->image_shift_px[i].x(),
                                                              r.registration->image_shift_px[i].y()}
                                             : nlohmann::json()},
        {"refit_residual_px", r.refit_residual_px[i]},
        {"tie_points", v.tie_points},
        {"residual_before_px", StatsJson(v.before)},
        {"residual_after_px", StatsJson(v.after)}};
    if (v.excluded) {
      im["reason"] = v.reason;
      j["excluded"].push_back({{"image", r.stems[i]}, {"reason", v.reason}});
    }
    j["images"].push_back(im);
  }
  j["pairs"] = nlohmann::json::array();
  for (size_t k = 0; k < r.pairs.size(); ++k) {
    const PairTiePoints& p = r.pairs[k];
    const PairResult& pr = b.pairs.size() > k ? b.pairs[k] : PairResult{};
    nlohmann::json tp = nlohmann::json::array();
    for (size_t m = 0; m < p.matches.size(); ++m) {
      const TieMatch& t = p.matches[m];
      const bool in = m < pr.inlier.size() && pr.inlier[m];
      tp.push_back({t.p1.x(), t.p1.y(), t.p2.x(), t.p2.y(), t.height, in ? 1 : 0});
    }
    j["pairs"].push_back(
        {{"image1", r.stems[p.image1]},
         {"image2", r.stems[p.image2]},
         {"overlap_in_image1", {p.overlap.x0, p.overlap.y0, p.overlap.width, p.overlap.height}},
         {"windows", p.windows},
         {"windows_matched", p.windows_matched},
         {"height_hypotheses", p.hypotheses_tried},
         {"matches", p.matches.size()},
         {"inliers", pr.inliers},
         {"seconds", p.seconds},
         {"parallax_before_px", StatsJson(pr.parallax_before)},
         {"parallax_after_px", StatsJson(pr.parallax_after)},
         {"tie_points_columns", "x1 y1 x2 y2 height_m inlier"},
         {"tie_points", tp}});
  }
  return j;
}

void WriteOrientation(const OrientResult& r, const OrientOptions& options,
                      const std::string& out_dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec)
    throw core::Error("orient: --out " + out_dir + ": cannot create the folder (" + ec.message() +
                      "); give a folder that can be created and written");
  for (size_t i = 0; i < r.images.size(); ++i) {
    const std::string path = (fs::path(out_dir) / (r.stems[i] + ".RPB")).string();
    core::WriteRpb(path, r.corrected[i]).ThrowIfError();
  }
  const fs::path json = fs::path(out_dir) / "orientation.json";
  core::WriteFileAtomic(json.string(), ToJson(r, options).dump(1) + "\n").ThrowIfError();
  core::LogInfo("orientation", "wrote {} .RPB files and {}", r.images.size(), json.string());
}

}  // namespace sat2dsm::orientation

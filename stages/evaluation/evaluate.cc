// Evaluation driver: input checks, alignment, statistics and report outputs.
#include "stages/evaluation/evaluate.h"

#include <fmt/format.h>
#include <ogr_spatialref.h>

#include <cmath>
#include <filesystem>

#include "core/gdal_io.h"
#include "core/log.h"
#include "stages/evaluation/render.h"

namespace sat2dsm::evaluation {
namespace {

constexpr char kLog[] = "eval";

int64_t CountValid(const core::Raster<float>& r) {
  int64_t n = 0;
  for (const float v : r.values()) n += !std::isnan(v);
  return n;
}

std::string CrsUnits(const DemGrid& g) {
  if (g.wkt.empty()) return "pixel";
  OGRSpatialReference srs;
  if (srs.importFromWkt(g.wkt.c_str()) != OGRERR_NONE) return "unknown";
  if (srs.IsGeographic()) return "degree";
  const char* name = nullptr;
  srs.GetLinearUnits(&name);
  return name ? name : "metre";
}

}  // namespace

core::Status EvaluateOptions::Validate() const {
  core::Status s = align.Validate();
  if (!s.ok()) return s;
  return metrics.Validate();
}

core::Result<Evaluation> Evaluate(const DemGrid& dsm, const DemGrid& truth,
                                  const EvaluateOptions& options) {
  core::Status st = options.Validate();
  if (!st.ok()) return st;
  st = CheckComparable(dsm, truth);
  if (!st.ok()) return st;
  const int64_t truth_valid_cells = CountValid(truth.z);
  if (truth_valid_cells == 0)
    return core::Status::Failure(truth.name +
                                 ": the truth has no valid height (every cell is nodata); check "
                                 "its nodata value");
  if (CountValid(dsm.z) == 0)
    return core::Status::Failure(dsm.name +
                                 ": the DSM has no valid height (every cell is nodata); check "
                                 "its nodata value");

  core::Raster<uint8_t> truth_valid(truth.width(), truth.height(), 0);
  for (size_t k = 0; k < truth.z.size(); ++k)
    truth_valid.data()[k] = !std::isnan(truth.z.data()[k]);

  auto as_given = ResampleOnto(dsm, truth);
  if (!as_given.ok()) return as_given.status();
  {
    std::vector<float> dh;
    int64_t missing = 0;
    for (size_t k = 0; k < truth.z.size(); ++k) {
      if (!truth_valid.data()[k]) continue;
      const float d = as_given->z.data()[k];
      if (std::isnan(d)) {
        ++missing;
      } else {
        dh.push_back(d - truth.z.data()[k]);
      }
    }
    if (dh.empty())
      return core::Status::Failure(fmt::format(
          "{} and {} overlap, but no cell has a height in both (the DSM's values fall on the "
          "truth's nodata); nothing to compare",
          dsm.name, truth.name));
  }

  Evaluation ev;
  auto aligned = Align(dsm, truth, options.align);
  if (!aligned.ok()) return aligned.status();
  ev.alignment = std::move(aligned).value();

  // Statistics before alignment, with the same outlier rule.
  {
    core::Raster<float> err0(truth.width(), truth.height(), NAN);
    for (size_t k = 0; k < err0.size(); ++k)
      if (truth_valid.data()[k]) err0.data()[k] = as_given->z.data()[k] - truth.z.data()[k];
    const core::Raster<float> no_slope(truth.width(), truth.height(), NAN);
    ev.before = ComputeAccuracy(err0, truth_valid, no_slope, options.metrics).all;
  }

  if (ev.alignment.method == AlignMethod::kNone) {
    ev.aligned = std::move(as_given).value();
  } else {
    auto moved = ResampleOnto(dsm, truth, ev.alignment.shift);
    if (!moved.ok()) return moved.status();
    ev.aligned = std::move(moved).value();
  }
  const float dz = static_cast<float>(ev.alignment.dz);
  for (float& v : ev.aligned.z.values())
    if (!std::isnan(v)) v += dz;
  ev.error = core::Raster<float>(truth.width(), truth.height(), NAN);
  for (size_t k = 0; k < ev.error.size(); ++k)
    if (truth_valid.data()[k]) ev.error.data()[k] = ev.aligned.z.data()[k] - truth.z.data()[k];

  const SlopeAspect sa = ComputeSlopeAspect(truth);
  ev.accuracy = ComputeAccuracy(ev.error, truth_valid, sa.slope_deg, options.metrics);
  core::LogInfo(
      kLog,
      "{} vs {}: shift {:.3f} px, {:.3f} px, dz {:.3f} m ({} iterations{}); RMSE {:.3f} m "
      "over {} cells (before alignment {:.3f} m)",
      dsm.name, truth.name, ev.alignment.dx_px, ev.alignment.dy_px, ev.alignment.dz,
      ev.alignment.iterations, ev.alignment.converged ? "" : ", NOT converged",
      ev.accuracy.all.rmse, ev.accuracy.all.count, ev.before.rmse);
  if (!ev.alignment.converged)
    core::LogWarn(kLog, "alignment did not converge in {} iterations; the shift may be inexact",
                  options.align.max_iterations);
  return ev;
}

nlohmann::json ToJson(const Evaluation& e, const DemGrid& truth, const EvaluateOptions& options) {
  nlohmann::json j = StatsToJson(e.accuracy.all);
  const Alignment& a = e.alignment;
  j["dx"] = a.shift.x;
  j["dy"] = a.shift.y;
  j["dx_px"] = a.dx_px;
  j["dy_px"] = a.dy_px;
  j["dz"] = a.dz;
  j["xy_units"] = CrsUnits(truth);
  j["method"] = AlignMethodName(a.method);
  j["iterations"] = a.iterations;
  j["converged"] = a.converged;
  j["fit_cells"] = a.inliers;
  j["blunder_m"] = options.align.blunder_m;
  j["outlier_sigma"] = options.metrics.outlier_sigma;
  j["rmse_before_alignment"] =
      std::isfinite(e.before.rmse) ? nlohmann::json(e.before.rmse) : nlohmann::json(nullptr);
  j["slope_unit"] = "percent";
  nlohmann::json per = nlohmann::json::object();
  for (const auto& c : e.accuracy.per_slope) per[c.label] = StatsToJson(c.stats);
  j["per_slope"] = per;
  return j;
}

core::Status WriteReportImages(const Evaluation& e, const DemGrid& truth, const std::string& dir,
                               double range_m) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec)
    return core::Status::Failure(dir + ": cannot create the picture folder (" + ec.message() +
                                 ") (--png)");
  core::Status s = WriteErrorMapPng(dir + "/error_map.png", e.error, range_m);
  if (!s.ok()) return s;
  s = WriteHillshadePng(dir + "/hillshade_truth.png", truth);
  if (!s.ok()) return s;
  s = WriteHillshadePng(dir + "/hillshade_dsm.png", e.aligned);
  if (!s.ok()) return s;
  return WriteErrorTiff(e, truth, dir + "/error.tif");
}

core::Status WriteErrorTiff(const Evaluation& e, const DemGrid& truth, const std::string& path) {
  core::GeoTiffOptions go;
  go.wkt = truth.wkt;
  go.transform = truth.transform;
  go.nodata = NAN;
  go.metadata["SAT2DSM_CONTENT"] = "aligned DSM minus truth, metres";
  return core::WriteGeoTiff(path, e.error, go);
}

}  // namespace sat2dsm::evaluation

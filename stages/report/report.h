// report.html: one self-contained page (pictures as PNG data: URIs, plots as inline SVG, no script,
// no network) for a `run` (its rasters and report.json) and for an `experiment` (Figure 5, the
// table, and the run sections of one DSM).
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/status.h"
#include "stages/report/plots.h"

namespace sat2dsm::stages::report {

struct RunReportInputs {
  std::string dsm, ortho, count;  // the run's rasters (paths)
  std::string truth;              // optional truth/reference DSM (error map + histogram)
  nlohmann::json report;          // the run's report.json content (plan, pairs, engine, phases...)
};

// The error map's colour range (metres): blue at -kErrorRangeM and below, red at +kErrorRangeM.
inline constexpr double kErrorRangeM = 5;
// Pictures are decimated to at most this many cells on a side.
inline constexpr int64_t kMaxPicturePx = 1200;

// The body sections of a run report (HTML, no <html> wrapper): summary, pictures, pair graph, time
// bars and, with a truth, the error map, the histogram and the metrics table. Fails naming the
// raster that cannot be read.
core::Result<std::string> RunReportSections(const RunReportInputs& in);

// Self-contained HTML (pictures embedded as data: URIs or inline SVG, no network), written
// atomically.
core::Status WriteRunReportHtml(const RunReportInputs& in, const std::string& out_html);

// Experiment: the figure, the table, and (optionally) the run-report sections of one DSM.
core::Status WriteStudyReportHtml(const std::vector<StudyRow>& rows, const std::string& title,
                                  const RunReportInputs* best, const std::string& out_html);

}  // namespace sat2dsm::stages::report

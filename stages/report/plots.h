// The report's plots as inline SVG text (no script, no external resource): Figure 5 (RMSE against
// K), the error histogram, horizontal time bars and the pair graph. Pure functions of their data.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "core/raster.h"

namespace sat2dsm::stages::report {

// One row of a study table (experiment); plain data, filled by the experiment module.
struct StudyRow {
  int k = 0;  // pairs fused
  std::string fusion, selection;
  double rmse = 0, mean = 0, nmad = 0;               // metres
  double within_05 = 0, within_1 = 0, within_2 = 0;  // fractions of the truth cells
  double nodata = 0;                                 // fraction of the truth cells
  // The same alignment's RMSE and fraction within 1 m over the study's common cells only (the
  // truth cells where every DSM of the study has a height): the Ks compared on equal support.
  double rmse_common = std::numeric_limits<double>::quiet_NaN();
  double within_1_common = std::numeric_limits<double>::quiet_NaN();
  // The RMSE of all cells after the vertical offset only (evaluation's kVertical: no horizontal
  // shift): the DSMs of one study compared without each taking its own least-squares shift.
  double rmse_vertical = std::numeric_limits<double>::quiet_NaN();
  // The RMSE of every truth cell, the DSM's holes filled first (evaluation::FillHoles, up to
  // multiview::kStudyFillCells away), as the seed's "RMSE of all the points": the Ks compared on
  // one support, each paying for its holes by their interpolation.
  double rmse_filled = std::numeric_limits<double>::quiet_NaN();
  std::vector<std::string> pairs;
  std::string dsm;  // its fused DSM (path; empty when not kept)
};

// Size and margins of every plot, in SVG pixels.
struct PlotFrame {
  double width = 640, height = 360;
  double left = 64, right = 170, top = 40, bottom = 52;
  double plot_width() const { return width - left - right; }
  double plot_height() const { return height - top - bottom; }
};

// A linear axis [lo, hi] with ticks every `step` (1, 2 or 5 times a power of ten, about `ticks`
// of them); lo and hi are multiples of step that enclose the data.
struct Axis {
  double lo = 0, hi = 1, step = 0.2;
};
Axis NiceAxis(double lo, double hi, int ticks = 5);

// RMSE (m) against K, one line per (fusion, selection) in the order first met, with markers;
// x from the smallest to the largest K (ticks at every K up to 12 values), y from NiceAxis(0,
// max RMSE). Points land at x = left + (k - kmin) / (kmax - kmin) * plot_width, y = top + (1 -
// rmse / y.hi) * plot_height, written with one decimal. `metric`: the RMSE plotted (all cells, or
// StudyRow::rmse_common).
std::string Figure5Svg(const std::vector<StudyRow>& rows, const std::string& title,
                       double StudyRow::*metric = &StudyRow::rmse);

// Counts of finite errors (metres) in bins of bin_m over [-range_m, range_m]; values outside go
// to below / above (the +range_m edge itself into the last bin). NaN cells are not counted.
struct Histogram {
  double lo = -5, bin_m = 0.25;
  std::vector<int64_t> counts;
  int64_t below = 0, above = 0;
  int64_t total() const;
};
Histogram ErrorHistogram(const core::Raster<float>& error, double range_m = 5, double bin_m = 0.25);
// Bars of the histogram (x: error in m, y: cells), the outside counts in the caption line.
std::string HistogramSvg(const Histogram& h);

// Horizontal bars, one per (label, value), value axis titled `unit` (e.g. "wall seconds").
std::string BarsSvg(const std::vector<std::pair<std::string, double>>& bars,
                    const std::string& unit);

// The views of pairs::ToJson as nodes on a sky plot (satellite azimuth clockwise from north,
// incidence as the distance from the centre, rings every 10 deg), the used pairs as solid edges
// labelled with the intersection angle and the score (sample RMSE when scored, else the heuristic
// score), the other candidates as thin dashed edges.
std::string PairGraphSvg(const nlohmann::json& pairs);

// j[k0][k1]..., null when a key is missing (a report.json of an older or other version).
nlohmann::json JsonAt(const nlohmann::json& j, std::initializer_list<const char*> keys);

// Text escaped for HTML and SVG (&, <, >, ").
std::string Escape(const std::string& text);

}  // namespace sat2dsm::stages::report

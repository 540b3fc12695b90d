// report.html assembly: sections of HTML around the pictures (PNG data: URIs) and the SVG plots.
#include "stages/report/report.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "core/file_io.h"
#include "stages/evaluation/evaluate.h"
#include "stages/evaluation/render.h"
#include "stages/report/preview.h"

namespace sat2dsm::stages::report {
namespace {

constexpr const char* kStyle = R"(
body { font-family: sans-serif; color: #111; background: #fff; max-width: 1240px; margin: 16px auto;
       padding: 0 12px; }
h1 { font-size: 22px; } h2 { font-size: 18px; border-bottom: 1px solid #999; margin-top: 28px; }
table { border-collapse: collapse; margin: 8px 0; }
td, th { border: 1px solid #bbb; padding: 3px 8px; text-align: right; font-size: 13px; }
th { background: #eee; } td.l, th.l { text-align: left; }
.pictures { display: flex; flex-wrap: wrap; gap: 16px; }
figure { margin: 0; break-inside: avoid; }
figure img { width: 380px; image-rendering: pixelated; border: 1px solid #999; }
figcaption { font-size: 12px; max-width: 380px; }
.swatch { display: inline-block; width: 12px; height: 12px; border: 1px solid #666;
          vertical-align: middle; margin: 0 3px 0 8px; }
svg { break-inside: avoid; }
)";

// A number with `decimals`, times `scale`, followed by `unit`; "-" when not a number.
std::string Number(const nlohmann::json& v, int decimals, const std::string& unit = "",
                   double scale = 1) {
  if (!v.is_number()) return "-";
  return fmt::format("{:.{}f}", v.get<double>() * scale, decimals) + unit;
}

// A string as it is, anything else as JSON text.
std::string Text(const nlohmann::json& v) {
  return v.is_string() ? v.get<std::string>() : v.dump();
}

std::string Row(const std::string& label, const std::string& value) {
  return "<tr><th class=\"l\">" + Escape(label) + "</th><td>" + Escape(value) + "</td></tr>\n";
}

std::string Page(const std::string& title, const std::string& body) {
  return "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>" +
         Escape(title) + "</title>\n<style>" + kStyle + "</style>\n</head>\n<body>\n<h1>" +
         Escape(title) + "</h1>\n" + body + "</body>\n</html>\n";
}

std::string Figure(const std::string& png, const std::string& alt, const std::string& caption) {
  return "<figure><img alt=\"" + Escape(alt) + "\" src=\"" + PngDataUri(png) + "\"><figcaption>" +
         caption + "</figcaption></figure>\n";
}

std::string SizeNote(const Preview& p) {
  return p.factor == 1 ? fmt::format("{} x {} cells", p.full_width, p.full_height)
                       : fmt::format("{} x {} cells, shown 1:{} ({} x {})", p.full_width,
                                     p.full_height, p.factor, p.grid.width(), p.grid.height());
}

std::vector<nlohmann::json> UsedPairs(const nlohmann::json& report) {
  std::vector<nlohmann::json> used;
  const nlohmann::json pairs = JsonAt(report, {"pairs", "pairs"});
  if (pairs.is_array())
    for (const auto& p : pairs)
      if (p.value("used", false)) used.push_back(p);
  std::sort(used.begin(), used.end(), [](const nlohmann::json& a, const nlohmann::json& b) {
    return a.value("rank", 0) < b.value("rank", 0);
  });
  return used;
}

std::string Stem(const nlohmann::json& report, const nlohmann::json& view) {
  const nlohmann::json views = JsonAt(report, {"pairs", "views"});
  if (!view.is_number_integer() || !views.is_array()) return "?";
  const auto i = view.get<size_t>();
  return i < views.size() ? views[i].value("stem", "?") : "?";
}

std::string Summary(const nlohmann::json& r, const std::vector<nlohmann::json>& used) {
  std::string names;
  for (const auto& p : used)
    names += (names.empty() ? "" : ", ") + Stem(r, p["view1"]) + "-" + Stem(r, p["view2"]);
  std::string s = "<h2>Summary</h2>\n<table>\n";
  s += Row("images", std::to_string(JsonAt(r, {"images"}).size()));
  s += Row("area", Number(JsonAt(r, {"area_km2"}), 4, " km²") +
                       " (EPSG:" + Number(JsonAt(r, {"plan", "aoi", "epsg"}), 0) + ")");
  s += Row("grid", Number(JsonAt(r, {"plan", "grid", "width"}), 0) + " x " +
                       Number(JsonAt(r, {"plan", "grid", "height"}), 0) + " cells of " +
                       Number(JsonAt(r, {"plan", "grid", "resolution_m"}), 2, " m"));
  s += Row("heights", Number(JsonAt(r, {"plan", "heights", "min_m"}), 1) + " .. " +
                          Number(JsonAt(r, {"plan", "heights", "max_m"}), 1, " m") + " (" +
                          Text(JsonAt(r, {"plan", "heights", "source"})) + ")");
  s += Row("pairs fused", std::to_string(used.size()) + (names.empty() ? "" : ": " + names));
  s += Row("ranking / fusion",
           Text(JsonAt(r, {"ranking"})) + " / " + Text(JsonAt(r, {"fusion", "method"})));
  s += Row("cells with a height", Number(JsonAt(r, {"valid_fraction"}), 1, " %", 100) + " (" +
                                      Number(JsonAt(r, {"filled_cells"}), 0) + " hole-filled)");
  s += Row("wall time", Number(JsonAt(r, {"wall_seconds"}), 1, " s"));
  s += Row("throughput", Number(JsonAt(r, {"km2_per_hour"}), 2, " km²/h"));
  s += Row("peak RSS", Number(JsonAt(r, {"peak_rss_bytes"}), 2, " GiB", 1.0 / (1 << 30)));
  s += Row("tiles / threads", Number(JsonAt(r, {"engine", "tiles"}), 0) + " / " +
                                  Number(JsonAt(r, {"engine", "threads"}), 0));
  s +=
      Row("block cache hit rate", Number(JsonAt(r, {"engine", "cache", "hit_rate"}), 1, " %", 100));
  return s + "</table>\n";
}

core::Result<std::string> Png(int64_t w, int64_t h, int bands, const std::vector<uint8_t>& px,
                              const std::string& what) {
  core::Result<std::string> png = evaluation::EncodePng(w, h, bands, px);
  if (!png.ok()) return core::Status::Failure("report.html, " + what + ": " + png.message());
  return png;
}

core::Result<std::string> Pictures(const RunReportInputs& in, const Preview& dsm, int pairs_used) {
  std::string s = "<h2>Pictures</h2>\n<div class=\"pictures\">\n";
  const int64_t w = dsm.grid.width(), h = dsm.grid.height();
  core::Result<std::string> png = Png(w, h, 3, evaluation::HillshadeRgb(dsm.grid), "hillshade");
  if (!png.ok()) return png.status();
  s += Figure(*png, "hillshade of the DSM",
              "Hillshade of " + Escape(in.dsm) + " (sun azimuth 315°, altitude 45°); " +
                  SizeNote(dsm) + "; black: no height.");
  if (!in.ortho.empty()) {
    core::Result<Preview> o = ReadPreview(in.ortho, kMaxPicturePx);
    if (!o.ok()) return o.status();
    png = Png(o->grid.width(), o->grid.height(), 1, StretchGrey(o->grid.z), "orthophoto");
    if (!png.ok()) return png.status();
    s += Figure(*png, "orthophoto",
                "Orthophoto " + Escape(in.ortho) +
                    ", grey values stretched between their 0.5 and "
                    "99.5 percentiles; " +
                    SizeNote(*o) + "; black: no value.");
  }
  if (!in.count.empty()) {
    core::Result<Preview> c = ReadPreview(in.count, kMaxPicturePx);
    if (!c.ok()) return c.status();
    int max_count = pairs_used;
    for (const float v : c->grid.z.values())
      if (std::isfinite(v)) max_count = std::max(max_count, static_cast<int>(std::lround(v)));
    png = Png(c->grid.width(), c->grid.height(), 3, CountRgb(c->grid.z, max_count), "count map");
    if (!png.ok()) return png.status();
    std::string legend = "<span class=\"swatch\" style=\"background:#969696\"></span>0 (filled)";
    for (int k = 1; k <= max_count; ++k)
      legend += fmt::format("<span class=\"swatch\" style=\"background:{}\"></span>{}",
                            CountColour(k, max_count), k);
    s += Figure(*png, "count map",
                "Pairs with a height per cell (" + Escape(in.count) + "); " + SizeNote(*c) +
                    "; black: no data.<br>" + legend);
  }
  return s + "</div>\n";
}

std::string PairsSection(const nlohmann::json& r, const std::vector<nlohmann::json>& used) {
  std::string s = "<h2>Pairs</h2>\n<div class=\"pictures\">\n<figure>" +
                  PairGraphSvg(JsonAt(r, {"pairs"})) + "</figure>\n<div>\n";
  s += "<table>\n<tr><th>rank</th><th class=\"l\">pair</th><th>intersection (deg)</th>"
       "<th>B/H</th><th>heuristic score</th><th>sample RMSE (m)</th></tr>\n";
  for (const auto& p : used)
    s += "<tr><td>" + Number(p.value("rank", nlohmann::json()), 0) + "</td><td class=\"l\">" +
         Escape(Stem(r, p["view1"]) + "-" + Stem(r, p["view2"])) + "</td><td>" +
         Number(p.value("intersection_deg", nlohmann::json()), 2) + "</td><td>" +
         Number(p.value("b_over_h", nlohmann::json()), 3) + "</td><td>" +
         Number(p.value("heuristic_score", nlohmann::json()), 3) + "</td><td>" +
         Number(p.value("sample_rmse_m", nlohmann::json()), 3) + "</td></tr>\n";
  return s + "</table>\n<p>The fused pairs, best first.</p>\n</div>\n</div>\n";
}

// (name, seconds) of a JSON object, the names in `order` first in that order, then the others.
std::vector<std::pair<std::string, double>> Bars(const nlohmann::json& seconds,
                                                 const std::vector<std::string>& order = {}) {
  std::vector<std::pair<std::string, double>> bars;
  if (!seconds.is_object()) return bars;
  for (const std::string& name : order)
    if (seconds.contains(name) && seconds[name].is_number())
      bars.emplace_back(name, seconds[name].get<double>());
  for (const auto& [name, v] : seconds.items())
    if (v.is_number() && std::find(order.begin(), order.end(), name) == order.end())
      bars.emplace_back(name, v.get<double>());
  return bars;
}

std::string Chart(const std::string& svg, const std::string& caption) {
  return "<figure>" + svg + "<figcaption>" + caption + "</figcaption></figure>\n";
}

std::string TimesSection(const nlohmann::json& r) {
  const std::vector<std::string> phases = {"plan",  "orientation", "selection_registration",
                                           "dense", "ortho",       "pair_dsms"};
  return "<h2>Time</h2>\n<div class=\"pictures\">\n" +
         Chart(BarsSvg(Bars(JsonAt(r, {"phase_wall_seconds"}), phases), "wall seconds"),
               "Wall seconds per phase of the run, in run order.") +
         Chart(BarsSvg(Bars(JsonAt(r, {"engine", "stage_seconds"})), "CPU seconds"),
               "CPU seconds per stage of the per-tile graph, summed over threads.") +
         Chart(BarsSvg(Bars(JsonAt(r, {"pair_step_cpu_seconds"})), "CPU seconds"),
               "CPU seconds per step of the pair branches.") +
         "</div>\n";
}

// The colour bar of the error map: -range..+range m, ticks every metre.
std::string ErrorColourBar(double range_m) {
  std::string s =
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"380\" height=\"44\" "
      "font-family=\"sans-serif\" font-size=\"11\"><defs><linearGradient id=\"ramp\">"
      "<stop offset=\"0\" stop-color=\"#0000ff\"/><stop offset=\"0.5\" stop-color=\"#ffffff\"/>"
      "<stop offset=\"1\" stop-color=\"#ff0000\"/></linearGradient></defs>"
      "<rect x=\"10\" y=\"2\" width=\"360\" height=\"14\" fill=\"url(#ramp)\" stroke=\"#000\"/>";
  for (int v = -static_cast<int>(range_m); v <= static_cast<int>(range_m); ++v) {
    const double x = 10 + 360 * (v + range_m) / (2 * range_m);
    s += fmt::format(
        "<line x1=\"{0:.1f}\" y1=\"16\" x2=\"{0:.1f}\" y2=\"20\" stroke=\"#000\"/>"
        "<text x=\"{0:.1f}\" y=\"31\" text-anchor=\"middle\">{1}</text>",
        x, v);
  }
  return s + "<text x=\"190\" y=\"42\" text-anchor=\"middle\">error (m)</text></svg>";
}

// The error (aligned DSM - truth, metres) on the truth preview's grid and the figures of the table.
// With report.json's accuracy (measured at full resolution) its shift is applied as it is, so the
// map shows the errors the table measures; without, the preview grids are evaluated.
struct PreviewError {
  core::Raster<float> error;
  nlohmann::json accuracy;
  std::string source;
};
core::Result<PreviewError> ErrorOnTruthGrid(const RunReportInputs& in, const Preview& dsm,
                                            const Preview& truth) {
  PreviewError out;
  out.accuracy = JsonAt(in.report, {"accuracy"});
  const nlohmann::json dx = JsonAt(out.accuracy, {"dx"}), dy = JsonAt(out.accuracy, {"dy"}),
                       dz = JsonAt(out.accuracy, {"dz"});
  if (dx.is_number() && dy.is_number() && dz.is_number()) {
    core::Result<evaluation::DemGrid> on =
        evaluation::ResampleOnto(dsm.grid, truth.grid, {dx.get<double>(), dy.get<double>()});
    if (!on.ok())
      return core::Status::Failure("report.html, truth " + in.truth + ": " + on.message());
    out.error = std::move(on->z);
    for (size_t i = 0; i < out.error.size(); ++i)
      out.error.data()[i] += static_cast<float>(dz.get<double>()) - truth.grid.z.data()[i];
    out.source = "report.json (full resolution)";
    return out;
  }
  const evaluation::EvaluateOptions options;
  core::Result<evaluation::Evaluation> e = evaluation::Evaluate(dsm.grid, truth.grid, options);
  if (!e.ok()) return core::Status::Failure("report.html, truth " + in.truth + ": " + e.message());
  out.error = std::move(e->error);
  out.accuracy = evaluation::ToJson(*e, truth.grid, options);
  out.source = "the error map's grid";
  return out;
}

core::Result<std::string> AccuracySection(const RunReportInputs& in, const Preview& dsm) {
  core::Result<Preview> truth = ReadPreview(in.truth, kMaxPicturePx);
  if (!truth.ok()) return truth.status();
  core::Result<PreviewError> pe = ErrorOnTruthGrid(in, dsm, *truth);
  if (!pe.ok()) return pe.status();
  core::Result<std::string> png =
      Png(pe->error.width(), pe->error.height(), 3,
          evaluation::ErrorMapRgb(pe->error, kErrorRangeM), "error map");
  if (!png.ok()) return png.status();
  const Histogram hist = ErrorHistogram(pe->error, kErrorRangeM);
  std::string s = "<h2>Accuracy against " + Escape(in.truth) + "</h2>\n<div class=\"pictures\">\n";
  s += Figure(*png, "error map",
              fmt::format("DSM - truth after the least-squares alignment, clipped at ±{:.0f} m; "
                          "black: no value; on the truth grid, ",
                          kErrorRangeM) +
                  SizeNote(*truth) + ".<br>" + ErrorColourBar(kErrorRangeM));
  s += "<figure>" + HistogramSvg(hist) + "<figcaption>Bins of 0.25 m on the grid of the error " +
       "map.</figcaption></figure>\n</div>\n";
  const nlohmann::json& acc = pe->accuracy;
  s += "<table>\n";
  s += Row("RMSE", Number(acc.value("rmse", nlohmann::json()), 3, " m"));
  s += Row("mean", Number(acc.value("mean", nlohmann::json()), 3, " m"));
  s += Row("median", Number(acc.value("median", nlohmann::json()), 3, " m"));
  s += Row("NMAD", Number(acc.value("nmad", nlohmann::json()), 3, " m"));
  s += Row("90th percentile of |error|", Number(acc.value("p90", nlohmann::json()), 3, " m"));
  s += Row("|error| < 0.5 m",
           Number(acc.value("completeness_0.5m", nlohmann::json()), 1, " %", 100));
  s += Row("|error| < 1 m", Number(acc.value("completeness_1m", nlohmann::json()), 1, " %", 100));
  s += Row("|error| < 2 m", Number(acc.value("completeness_2m", nlohmann::json()), 1, " %", 100));
  s += Row("no data", Number(acc.value("nodata_fraction", nlohmann::json()), 1, " %", 100));
  s += Row("alignment shift dx, dy, dz", Number(acc.value("dx", nlohmann::json()), 3) + ", " +
                                             Number(acc.value("dy", nlohmann::json()), 3) + ", " +
                                             Number(acc.value("dz", nlohmann::json()), 3, " m"));
  s += Row("cells compared", Number(acc.value("count", nlohmann::json()), 0) + " of " +
                                 Number(acc.value("truth_cells", nlohmann::json()), 0));
  return s + "</table>\n<p>Figures from " + pe->source +
         "; alignment by least squares with a 6 m blunder threshold.</p>\n";
}

std::string StudyTable(const std::vector<StudyRow>& rows) {
  std::string s =
      "<table>\n<tr><th>K</th><th class=\"l\">fusion</th><th class=\"l\">selection</th>"
      "<th>RMSE (m)</th><th>mean (m)</th><th>NMAD (m)</th><th>&lt; 0.5 m (%)</th>"
      "<th>&lt; 1 m (%)</th><th>&lt; 2 m (%)</th><th>no data (%)</th><th>RMSE common (m)</th>"
      "<th>&lt; 1 m common (%)</th><th>RMSE, dz only (m)</th><th>RMSE, holes filled (m)</th>"
      "<th class=\"l\">pairs</th></tr>\n";
  for (const StudyRow& r : rows) {
    std::string pairs;
    for (const std::string& p : r.pairs) pairs += (pairs.empty() ? "" : ", ") + p;
    s += fmt::format(
        "<tr><td>{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td><td>{:.3f}</td>"
        "<td>{:.3f}</td><td>{:.3f}</td><td>{:.1f}</td><td>{:.1f}</td><td>{:.1f}</td>"
        "<td>{:.1f}</td><td>{:.3f}</td><td>{:.1f}</td><td>{:.3f}</td><td>{:.3f}</td>"
        "<td class=\"l\">{}</td></tr>\n",
        r.k, Escape(r.fusion), Escape(r.selection), r.rmse, r.mean, r.nmad, 100 * r.within_05,
        100 * r.within_1, 100 * r.within_2, 100 * r.nodata, r.rmse_common, 100 * r.within_1_common,
        r.rmse_vertical, r.rmse_filled, Escape(pairs));
  }
  return s + "</table>\n";
}

}  // namespace

core::Result<std::string> RunReportSections(const RunReportInputs& in) {
  core::Result<Preview> dsm = ReadPreview(in.dsm, kMaxPicturePx);
  if (!dsm.ok()) return dsm.status();
  const std::vector<nlohmann::json> used = UsedPairs(in.report);
  std::string s = Summary(in.report, used);
  core::Result<std::string> pictures = Pictures(in, *dsm, static_cast<int>(used.size()));
  if (!pictures.ok()) return pictures.status();
  s += *pictures;
  if (!in.truth.empty()) {
    core::Result<std::string> acc = AccuracySection(in, *dsm);
    if (!acc.ok()) return acc.status();
    s += *acc;
  }
  return s + PairsSection(in.report, used) + TimesSection(in.report);
}

core::Status WriteRunReportHtml(const RunReportInputs& in, const std::string& out_html) {
  core::Result<std::string> body = RunReportSections(in);
  if (!body.ok()) return body.status();
  const std::string dir = std::filesystem::path(in.dsm).parent_path().string();
  return core::WriteFileAtomic(out_html, Page("sat2dsm run: " + dir, *body));
}

core::Status WriteStudyReportHtml(const std::vector<StudyRow>& rows, const std::string& title,
                                  const RunReportInputs* best, const std::string& out_html) {
  std::string body =
      "<h2>RMSE against the number of images fused</h2>\n" + Figure5Svg(rows, title) +
      "<h2>The same on the common cells</h2>\n<p>RMSE over the truth cells where "
      "every DSM of the study has a height (the same alignment per DSM): the Ks "
      "compared on equal support. The RMSE of all cells above also grows with "
      "the cells a larger K fills, mostly beside walls.</p>\n" +
      Figure5Svg(rows, title + ", common cells", &StudyRow::rmse_common) + StudyTable(rows);
  if (best) {
    core::Result<std::string> run = RunReportSections(*best);
    if (!run.ok()) return run.status();
    body += "<h2>One DSM of the study: " + Escape(best->dsm) + "</h2>\n" + *run;
  }
  return core::WriteFileAtomic(out_html, Page(title, body));
}

}  // namespace sat2dsm::stages::report

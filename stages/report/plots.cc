// SVG plots of the report. Colours are the Okabe-Ito palette (distinct for colour-blind readers)
// with a dash pattern and a marker shape per series, so the lines stay apart in grey print.
#include "stages/report/plots.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <map>

namespace sat2dsm::stages::report {
namespace {

constexpr const char* kColours[] = {"#0072B2", "#D55E00", "#009E73", "#CC79A7",
                                    "#E69F00", "#56B4E9", "#000000"};
constexpr const char* kDashes[] = {"", "7 4", "2 3", "9 3 2 3"};

std::string Num(double v) { return fmt::format("{:.1f}", v); }

// Tick label without trailing zeros (0.5, 1, 2.5).
std::string TickLabel(double v, double step) {
  const int decimals = step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  return fmt::format("{:.{}f}", std::abs(v) < 1e-12 ? 0.0 : v, decimals);
}

std::string Open(const PlotFrame& f, const std::string& title) {
  std::string s = fmt::format(
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{0}\" height=\"{1}\" viewBox=\"0 0 {0} "
      "{1}\" font-family=\"sans-serif\" font-size=\"12\">\n"
      "<rect x=\"0\" y=\"0\" width=\"{0}\" height=\"{1}\" fill=\"#ffffff\"/>\n",
      Num(f.width), Num(f.height));
  if (!title.empty())
    s += fmt::format("<text x=\"{}\" y=\"22\" font-size=\"15\" font-weight=\"bold\">{}</text>\n",
                     Num(f.left), Escape(title));
  return s;
}

// The frame's box, the ticks and grid lines of both axes and the axis titles.
std::string Axes(const PlotFrame& f, const Axis& x, const Axis& y, const std::string& x_title,
                 const std::string& y_title, double x_step) {
  const double pw = f.plot_width(), ph = f.plot_height();
  std::string s;
  for (double v = y.lo; v <= y.hi + 1e-9 * y.step; v += y.step) {
    const double py = f.top + (1 - (v - y.lo) / (y.hi - y.lo)) * ph;
    s += fmt::format(
        "<line x1=\"{0}\" y1=\"{1}\" x2=\"{2}\" y2=\"{1}\" stroke=\"#d9d9d9\"/>"
        "<text x=\"{3}\" y=\"{4}\" text-anchor=\"end\">{5}</text>\n",
        Num(f.left), Num(py), Num(f.left + pw), Num(f.left - 6), Num(py + 4), TickLabel(v, y.step));
  }
  for (double v = x.lo; v <= x.hi + 1e-9 * x_step; v += x_step) {
    const double px = f.left + (v - x.lo) / (x.hi - x.lo) * pw;
    s += fmt::format(
        "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#000000\"/>"
        "<text x=\"{0}\" y=\"{3}\" text-anchor=\"middle\">{4}</text>\n",
        Num(px), Num(f.top + ph), Num(f.top + ph + 5), Num(f.top + ph + 18), TickLabel(v, x_step));
  }
  s += fmt::format(
      "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#000000\"/>\n",
      Num(f.left), Num(f.top), Num(pw), Num(ph));
  s += fmt::format("<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n",
                   Num(f.left + pw / 2), Num(f.height - 12), Escape(x_title));
  s += fmt::format(
      "<text x=\"16\" y=\"{0}\" text-anchor=\"middle\" transform=\"rotate(-90 16 "
      "{0})\">{1}</text>\n",
      Num(f.top + ph / 2), Escape(y_title));
  return s;
}

std::string Marker(int shape, double x, double y, const char* colour) {
  switch (shape % 4) {
    case 0:
      return fmt::format("<circle cx=\"{}\" cy=\"{}\" r=\"4\" fill=\"{}\"/>", Num(x), Num(y),
                         colour);
    case 1:
      return fmt::format("<rect x=\"{}\" y=\"{}\" width=\"8\" height=\"8\" fill=\"{}\"/>",
                         Num(x - 4), Num(y - 4), colour);
    case 2:
      return fmt::format("<polygon points=\"{},{} {},{} {},{}\" fill=\"{}\"/>", Num(x), Num(y - 5),
                         Num(x + 5), Num(y + 4), Num(x - 5), Num(y + 4), colour);
    default:
      return fmt::format("<polygon points=\"{},{} {},{} {},{} {},{}\" fill=\"{}\"/>", Num(x),
                         Num(y - 5), Num(x + 5), Num(y), Num(x), Num(y + 5), Num(x - 5), Num(y),
                         colour);
  }
}

}  // namespace

nlohmann::json JsonAt(const nlohmann::json& j, std::initializer_list<const char*> keys) {
  const nlohmann::json* p = &j;
  for (const char* k : keys) {
    if (!p->is_object() || !p->contains(k)) return nullptr;
    p = &(*p)[k];
  }
  return *p;
}

std::string Escape(const std::string& text) {
  std::string s;
  for (const char c : text) {
    switch (c) {
      case '&':
        s += "&amp;";
        break;
      case '<':
        s += "&lt;";
        break;
      case '>':
        s += "&gt;";
        break;
      case '"':
        s += "&quot;";
        break;
      default:
        s += c;
    }
  }
  return s;
}

Axis NiceAxis(double lo, double hi, int ticks) {
  if (!(hi > lo)) hi = lo + 1;
  const double raw = (hi - lo) / std::max(1, ticks);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  double step = 10 * p;
  for (const double m : {1.0, 2.0, 5.0})
    if (raw <= m * p * (1 + 1e-9)) {
      step = m * p;
      break;
    }
  return {std::floor(lo / step + 1e-9) * step, std::ceil(hi / step - 1e-9) * step, step};
}

std::string Figure5Svg(const std::vector<StudyRow>& rows, const std::string& title,
                       double StudyRow::*metric) {
  const PlotFrame f;
  std::vector<std::string> series;
  std::map<std::string, std::vector<std::pair<int, double>>> points;
  int kmin = 1 << 30, kmax = -(1 << 30);
  double rmax = 0;
  for (const StudyRow& r : rows) {
    const std::string key = r.fusion + (r.selection.empty() ? "" : " / " + r.selection);
    if (!points.count(key)) series.push_back(key);
    const double rmse = r.*metric;
    if (!std::isfinite(rmse)) continue;
    points[key].emplace_back(r.k, rmse);
    kmin = std::min(kmin, r.k), kmax = std::max(kmax, r.k), rmax = std::max(rmax, rmse);
  }
  std::string s = Open(f, title);
  if (kmax < kmin) return s + "<text x=\"64\" y=\"80\">no finite RMSE to plot</text>\n</svg>\n";
  const Axis y = NiceAxis(0, rmax);
  Axis x{static_cast<double>(kmin), static_cast<double>(kmax), 1};
  if (kmax == kmin) x.lo -= 1, x.hi += 1;
  const double x_step = x.hi - x.lo <= 12 ? 1 : NiceAxis(x.lo, x.hi).step;
  s += Axes(f, x, y, "K (images fused)", "RMSE (m)", x_step);
  for (size_t i = 0; i < series.size(); ++i) {
    std::vector<std::pair<int, double>>& pts = points[series[i]];
    std::sort(pts.begin(), pts.end());
    const char* colour = kColours[i % std::size(kColours)];
    std::string line, marks;
    for (const auto& [k, r] : pts) {
      const double px = f.left + (k - x.lo) / (x.hi - x.lo) * f.plot_width();
      const double py = f.top + (1 - (r - y.lo) / (y.hi - y.lo)) * f.plot_height();
      line += (line.empty() ? "" : " ") + Num(px) + "," + Num(py);
      marks += Marker(static_cast<int>(i), px, py, colour);
    }
    s += fmt::format(
        "<polyline class=\"series\" data-series=\"{}\" points=\"{}\" fill=\"none\" stroke=\"{}\" "
        "stroke-width=\"2\" stroke-dasharray=\"{}\"/>{}\n",
        Escape(series[i]), line, colour, kDashes[i % std::size(kDashes)], marks);
    // Legend entry, right of the plot.
    const double lx = f.left + f.plot_width() + 14, ly = f.top + 10 + 20 * static_cast<double>(i);
    s += fmt::format(
        "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{}\" stroke-width=\"2\" "
        "stroke-dasharray=\"{}\"/>{}<text x=\"{}\" y=\"{}\">{}</text>\n",
        Num(lx), Num(ly), Num(lx + 30), Num(ly), colour, kDashes[i % std::size(kDashes)],
        Marker(static_cast<int>(i), lx + 15, ly, colour), Num(lx + 36), Num(ly + 4),
        Escape(series[i]));
  }
  return s + "</svg>\n";
}

int64_t Histogram::total() const {
  int64_t n = below + above;
  for (const int64_t c : counts) n += c;
  return n;
}

Histogram ErrorHistogram(const core::Raster<float>& error, double range_m, double bin_m) {
  Histogram h;
  h.lo = -range_m;
  h.bin_m = bin_m;
  const int bins = std::max(1, static_cast<int>(std::lround(2 * range_m / bin_m)));
  h.counts.assign(static_cast<size_t>(bins), 0);
  for (size_t i = 0; i < error.size(); ++i) {
    const double e = error.data()[i];
    if (!std::isfinite(e)) continue;
    if (e < -range_m) {
      ++h.below;
    } else if (e > range_m) {
      ++h.above;
    } else {
      const int b = std::min(bins - 1, static_cast<int>(std::floor((e - h.lo) / bin_m)));
      ++h.counts[static_cast<size_t>(b)];
    }
  }
  return h;
}

std::string HistogramSvg(const Histogram& h) {
  PlotFrame f;
  f.right = 24;
  const double hi = h.lo + h.bin_m * static_cast<double>(h.counts.size());
  const int64_t peak = h.counts.empty() ? 0 : *std::max_element(h.counts.begin(), h.counts.end());
  const Axis x{h.lo, hi, NiceAxis(h.lo, hi, 10).step};
  const Axis y = NiceAxis(0, std::max<double>(1, static_cast<double>(peak)));
  std::string s = Open(f, "Error histogram (DSM - truth)");
  s += Axes(f, x, y, "error (m)", "cells", x.step);
  const double bw = f.plot_width() / static_cast<double>(h.counts.size());
  for (size_t i = 0; i < h.counts.size(); ++i) {
    const double bh = static_cast<double>(h.counts[i]) / y.hi * f.plot_height();
    s += fmt::format(
        "<rect class=\"bin\" data-count=\"{}\" x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" "
        "fill=\"#0072B2\" stroke=\"#ffffff\" stroke-width=\"0.5\"/>\n",
        h.counts[i], Num(f.left + bw * static_cast<double>(i)), Num(f.top + f.plot_height() - bh),
        Num(bw), Num(bh));
  }
  s += fmt::format(
      "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{} cells; {} below {} m, {} above +{} "
      "m</text>\n",
      Num(f.left + f.plot_width()), Num(f.top - 8), h.total(), h.below, TickLabel(h.lo, 1), h.above,
      TickLabel(hi, 1));
  return s + "</svg>\n";
}

std::string BarsSvg(const std::vector<std::pair<std::string, double>>& bars,
                    const std::string& unit) {
  PlotFrame f;
  f.width = 400, f.left = 150, f.right = 50, f.top = 16, f.bottom = 46;
  f.height = f.top + f.bottom + 22 * static_cast<double>(std::max<size_t>(1, bars.size()));
  double vmax = 0;
  for (const auto& b : bars) vmax = std::max(vmax, b.second);
  const Axis x = NiceAxis(0, std::max(vmax, 1e-3));
  std::string s = Open(f, "");
  for (double v = x.lo; v <= x.hi + 1e-9 * x.step; v += x.step) {
    const double px = f.left + v / x.hi * f.plot_width();
    s += fmt::format(
        "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#d9d9d9\"/>"
        "<text x=\"{0}\" y=\"{3}\" text-anchor=\"middle\">{4}</text>\n",
        Num(px), Num(f.top), Num(f.top + f.plot_height()), Num(f.top + f.plot_height() + 16),
        TickLabel(v, x.step));
  }
  for (size_t i = 0; i < bars.size(); ++i) {
    const double y = f.top + 22 * static_cast<double>(i) + 3;
    const double w = bars[i].second / x.hi * f.plot_width();
    s += fmt::format(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text><rect x=\"{}\" y=\"{}\" "
        "width=\"{}\" height=\"16\" fill=\"#0072B2\"/><text x=\"{}\" y=\"{}\">{:.2f}</text>\n",
        Num(f.left - 6), Num(y + 12), Escape(bars[i].first), Num(f.left), Num(y), Num(w),
        Num(f.left + w + 4), Num(y + 12), bars[i].second);
  }
  s += fmt::format("<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\" stroke=\"#000000\"/>\n",
                   Num(f.left), Num(f.top), Num(f.top + f.plot_height()));
  s += fmt::format("<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n",
                   Num(f.left + f.plot_width() / 2), Num(f.height - 8), Escape(unit));
  return s + "</svg>\n";
}

std::string PairGraphSvg(const nlohmann::json& pj) {
  const nlohmann::json views =
      pj.is_object() ? pj.value("views", nlohmann::json::array()) : nlohmann::json::array();
  const nlohmann::json pairs =
      pj.is_object() ? pj.value("pairs", nlohmann::json::array()) : nlohmann::json::array();
  PlotFrame f;
  f.width = 500, f.height = 500;
  const double cx = 250, cy = 260, radius = 200;
  double max_inc = 10;
  for (const auto& v : views) {
    const nlohmann::json inc = JsonAt(v, {"satellite", "incidence_deg"});
    if (inc.is_number()) max_inc = std::max(max_inc, inc.get<double>());
  }
  const double rings = std::ceil(max_inc / 10);
  std::string s = Open(f, "Views and pairs (sky plot: azimuth, incidence)");
  for (int r = 1; r <= static_cast<int>(rings); ++r)
    s += fmt::format(
        "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"none\" stroke=\"#d9d9d9\"/><text x=\"{}\" "
        "y=\"{}\" fill=\"#555555\">{} deg</text>\n",
        Num(cx), Num(cy), Num(radius * r / rings), Num(cx + radius * r / rings + 2), Num(cy - 3),
        10 * r);
  s += fmt::format("<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-weight=\"bold\">N</text>\n",
                   Num(cx), Num(cy - radius - 8));
  std::vector<std::pair<double, double>> xy;
  for (const auto& v : views) {
    const nlohmann::json az = JsonAt(v, {"satellite", "azimuth_deg"});
    const nlohmann::json inc = JsonAt(v, {"satellite", "incidence_deg"});
    const double a = az.is_number() ? az.get<double>() * M_PI / 180 : 0;
    const double d = inc.is_number() ? inc.get<double>() / (10 * rings) * radius : 0;
    xy.emplace_back(cx + d * std::sin(a), cy - d * std::cos(a));
  }
  auto valid = [&](const nlohmann::json& p) {
    const int a = p.value("view1", -1), b = p.value("view2", -1);
    return a >= 0 && b >= 0 && a < static_cast<int>(xy.size()) && b < static_cast<int>(xy.size());
  };
  std::string labels;
  int used_labels = 0;
  for (const bool used : {false, true})
    for (const auto& p : pairs) {
      if (!valid(p) || p.value("used", false) != used) continue;
      const auto [x1, y1] = xy[p["view1"].get<size_t>()];
      const auto [x2, y2] = xy[p["view2"].get<size_t>()];
      s += fmt::format(
          "<line class=\"{}\" x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{}\" "
          "stroke-width=\"{}\"{}/>\n",
          used ? "pair-used" : "pair-candidate", Num(x1), Num(y1), Num(x2), Num(y2),
          used ? "#D55E00" : "#999999", used ? 3 : 1, used ? "" : " stroke-dasharray=\"4 3\"");
      if (!used) continue;
      const nlohmann::json angle = p.value("intersection_deg", nlohmann::json());
      const nlohmann::json rmse = p.value("sample_rmse_m", nlohmann::json());
      const nlohmann::json score = p.value("heuristic_score", nlohmann::json());
      std::string text = angle.is_number() ? fmt::format("{:.1f} deg", angle.get<double>()) : "";
      if (rmse.is_number())
        text += fmt::format(", {:.2f} m", rmse.get<double>());
      else if (score.is_number())
        text += fmt::format(", score {:.2f}", score.get<double>());
      // Beside the edge's middle, on alternate sides of it (nearly parallel edges of views close
      // together keep their labels apart).
      const double len = std::max(1e-9, std::hypot(x2 - x1, y2 - y1));
      const double side = used_labels++ % 2 ? -1 : 1;
      const double nx = -(y2 - y1) / len * side, ny = (x2 - x1) / len * side;
      labels += fmt::format(
          "<text x=\"{}\" y=\"{}\" text-anchor=\"{}\" stroke=\"#ffffff\" stroke-width=\"3\" "
          "paint-order=\"stroke\">{}</text>\n",
          Num((x1 + x2) / 2 + 10 * nx), Num((y1 + y2) / 2 + 10 * ny + 4),
          nx > 0.3 ? "start" : (nx < -0.3 ? "end" : "middle"), Escape(text));
    }
  s += labels;
  for (size_t i = 0; i < xy.size(); ++i)
    s += fmt::format(
        "<circle class=\"view\" cx=\"{}\" cy=\"{}\" r=\"7\" fill=\"#0072B2\" stroke=\"#ffffff\"/>"
        "<text x=\"{}\" y=\"{}\" font-weight=\"bold\">{}</text>\n",
        Num(xy[i].first), Num(xy[i].second), Num(xy[i].first + 9), Num(xy[i].second + 14),
        Escape(views[i].value("stem", std::to_string(i))));
  s += fmt::format(
      "<text x=\"16\" y=\"{}\" fill=\"#555555\">solid: fused pairs (angle, sample RMSE or "
      "heuristic score); dashed: other candidates</text>\n",
      Num(f.height - 10));
  return s + "</svg>\n";
}

}  // namespace sat2dsm::stages::report

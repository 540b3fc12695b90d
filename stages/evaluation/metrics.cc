// Error statistics: sums in double, order statistics by nth_element (no full sort).
#include "stages/evaluation/metrics.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace sat2dsm::evaluation {
namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string ClassLabel(double lo, double hi) {
  if (std::isinf(hi)) return fmt::format("{:g}%+", lo);
  return fmt::format("{:g}-{:g}%", lo, hi);
}
}  // namespace

core::Status MetricsOptions::Validate() const {
  if (!(outlier_sigma >= 0) || !std::isfinite(outlier_sigma))
    return core::Status::Failure(
        fmt::format("outlier sigma must be >= 0 (0 keeps every cell), got {}", outlier_sigma));
  if (slope_bounds_pct.empty() || slope_bounds_pct.front() != 0)
    return core::Status::Failure("slope class bounds must start at 0 percent");
  for (size_t i = 1; i < slope_bounds_pct.size(); ++i)
    if (!(slope_bounds_pct[i] > slope_bounds_pct[i - 1]) || !std::isfinite(slope_bounds_pct[i]))
      return core::Status::Failure("slope class bounds must be strictly increasing percents");
  return core::Status::Ok();
}

double Quantile(std::vector<float>& v, double q) {
  if (v.empty()) return kNaN;
  const double pos = q * static_cast<double>(v.size() - 1);
  const size_t k = static_cast<size_t>(std::floor(pos));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  const double lo = v[k];
  if (k + 1 >= v.size()) return lo;
  // The next order statistic is the minimum of the upper part.
  const double hi = *std::min_element(v.begin() + static_cast<std::ptrdiff_t>(k + 1), v.end());
  return lo + (pos - static_cast<double>(k)) * (hi - lo);
}

ErrorStats SummarizeErrors(std::vector<float>& errors, int64_t missing, double keep_lo,
                           double keep_hi) {
  ErrorStats s;
  s.missing = missing;
  s.truth_cells = static_cast<int64_t>(errors.size()) + missing;
  if (std::isfinite(keep_lo) || std::isfinite(keep_hi)) {
    const auto end = std::remove_if(errors.begin(), errors.end(),
                                    [&](float e) { return !(e > keep_lo && e < keep_hi); });
    s.outliers_removed = static_cast<int64_t>(errors.end() - end);
    errors.erase(end, errors.end());
  }
  s.count = static_cast<int64_t>(errors.size());
  s.nodata_fraction = s.truth_cells ? static_cast<double>(missing) / s.truth_cells : kNaN;
  if (errors.empty()) {
    s.rmse = s.mean = s.std = s.median = s.mae = s.nmad = s.p90 = s.p99 = s.min = s.max = kNaN;
    s.completeness_05 = s.completeness_1 = s.completeness_2 = s.truth_cells ? 0.0 : kNaN;
    return s;
  }
  double sum = 0, sum2 = 0, sum_abs = 0;
  double mn = std::numeric_limits<double>::infinity(), mx = -mn;
  int64_t c05 = 0, c1 = 0, c2 = 0;
  for (const float e : errors) {
    const double a = std::fabs(e);
    sum += e, sum2 += double(e) * e, sum_abs += a;
    mn = std::min(mn, double(e)), mx = std::max(mx, double(e));
    c05 += a < 0.5, c1 += a < 1.0, c2 += a < 2.0;
  }
  const double n = static_cast<double>(errors.size());
  s.mean = sum / n;
  s.rmse = std::sqrt(sum2 / n);
  s.std = std::sqrt(std::max(0.0, sum2 / n - s.mean * s.mean));
  s.mae = sum_abs / n;
  s.min = mn, s.max = mx;
  const double tc = static_cast<double>(s.truth_cells);
  s.completeness_05 = c05 / tc, s.completeness_1 = c1 / tc, s.completeness_2 = c2 / tc;
  s.median = Quantile(errors, 0.5);
  std::vector<float> dev(errors.size());
  for (size_t i = 0; i < errors.size(); ++i)
    dev[i] = static_cast<float>(std::fabs(errors[i] - s.median));
  s.nmad = 1.4826 * Quantile(dev, 0.5);
  for (size_t i = 0; i < errors.size(); ++i) dev[i] = std::fabs(errors[i]);
  s.p90 = Quantile(dev, 0.90);
  s.p99 = Quantile(dev, 0.99);
  return s;
}

AccuracyReport ComputeAccuracy(const core::Raster<float>& error,
                               const core::Raster<uint8_t>& truth_valid,
                               const core::Raster<float>& slope_deg,
                               const MetricsOptions& options) {
  options.Validate().ThrowIfError();
  if (error.width() != truth_valid.width() || error.height() != truth_valid.height() ||
      error.width() != slope_deg.width() || error.height() != slope_deg.height())
    throw core::Error("internal: error, truth mask and slope rasters differ in size");
  const size_t nclass = options.slope_bounds_pct.size();
  // Class bounds as degrees, to compare with the slope raster directly.
  std::vector<double> bounds_deg;
  for (const double p : options.slope_bounds_pct)
    bounds_deg.push_back(std::atan(p / 100) * 180 / M_PI);
  std::vector<float> all;
  std::vector<std::vector<float>> per(nclass);
  int64_t missing = 0;
  std::vector<int64_t> per_missing(nclass, 0);
  all.reserve(error.size());
  for (size_t i = 0; i < error.size(); ++i) {
    if (!truth_valid.data()[i]) continue;
    const float e = error.data()[i];
    const float sl = slope_deg.data()[i];
    int cls = -1;
    if (!std::isnan(sl))
      cls = static_cast<int>(std::upper_bound(bounds_deg.begin(), bounds_deg.end(), double(sl)) -
                             bounds_deg.begin()) -
            1;
    if (std::isnan(e)) {
      ++missing;
      if (cls >= 0) ++per_missing[cls];
      continue;
    }
    all.push_back(e);
    if (cls >= 0) per[cls].push_back(e);
  }
  double lo = -INFINITY, hi = INFINITY;
  if (options.outlier_sigma > 0 && !all.empty()) {
    double sum = 0, sum2 = 0;
    for (const float e : all) sum += e, sum2 += double(e) * e;
    const double n = static_cast<double>(all.size());
    const double mu = sum / n, sd = std::sqrt(std::max(0.0, sum2 / n - mu * mu));
    lo = mu - options.outlier_sigma * sd;
    hi = mu + options.outlier_sigma * sd;
  }
  AccuracyReport r;
  r.all = SummarizeErrors(all, missing, lo, hi);
  for (size_t c = 0; c < nclass; ++c) {
    SlopeClassStats sc;
    sc.lo_pct = options.slope_bounds_pct[c];
    sc.hi_pct = c + 1 < nclass ? options.slope_bounds_pct[c + 1] : INFINITY;
    sc.label = ClassLabel(sc.lo_pct, sc.hi_pct);
    sc.stats = SummarizeErrors(per[c], per_missing[c], lo, hi);
    r.per_slope.push_back(std::move(sc));
  }
  return r;
}

nlohmann::json StatsToJson(const ErrorStats& s) {
  auto num = [](double v) -> nlohmann::json {
    if (!std::isfinite(v)) return nullptr;
    return v;
  };
  nlohmann::json j;
  j["rmse"] = num(s.rmse);
  j["mean"] = num(s.mean);
  j["median"] = num(s.median);
  j["mae"] = num(s.mae);
  j["nmad"] = num(s.nmad);
  j["std"] = num(s.std);
  j["min"] = num(s.min);
  j["max"] = num(s.max);
  j["p90"] = num(s.p90);
  j["p99"] = num(s.p99);
  j["completeness_0.5m"] = num(s.completeness_05);
  j["completeness_1m"] = num(s.completeness_1);
  j["completeness_2m"] = num(s.completeness_2);
  j["nodata_fraction"] = num(s.nodata_fraction);
  j["count"] = s.count;
  j["truth_cells"] = s.truth_cells;
  j["outliers_removed"] = s.outliers_removed;
  return j;
}

}  // namespace sat2dsm::evaluation

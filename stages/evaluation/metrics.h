// Accuracy statistics of a DSM against a truth surface on the truth's grid: the seed's RMSE over
// all cells (blunders included) and the usual robust figures, overall and per slope class.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/status.h"

namespace sat2dsm::evaluation {

struct MetricsOptions {
  // 0 keeps every cell (the seed's way). k > 0 drops cells with |error - mean| >= k * std
  // (population std, over all cells with a value) before the statistics, like demcompare's
  // remove_outliers with k = 3. The same global bounds are applied to every slope class.
  double outlier_sigma = 0;
  // Slope class lower bounds in percent (100 * tan(slope)) of the truth's slope (Horn, ground
  // metres), ascending, first 0; the last class is open-ended. Defaults and unit follow
  // demcompare's slope classes ([0%;5%[, [5%;10%[, [10%;25%[, [25%;45%[, [45%;inf[).
  std::vector<double> slope_bounds_pct = {0, 5, 10, 25, 45};

  core::Status Validate() const;
};

// Figures over one set of cells. Heights in metres; error = DSM - truth (positive: DSM above).
struct ErrorStats {
  int64_t truth_cells = 0;  // truth cells with a value in the set
  int64_t count = 0;        // of those, cells with a DSM value, after outlier removal
  int64_t missing = 0;      // truth cells without a DSM value
  int64_t outliers_removed = 0;
  double rmse = 0, mean = 0, std = 0, median = 0, mae = 0, nmad = 0;
  double p90 = 0, p99 = 0;  // percentiles of |error| (linear interpolation, as numpy)
  double min = 0, max = 0;
  // Fractions of truth_cells whose |error| < 0.5, 1 and 2 m (missing cells count as failures).
  double completeness_05 = 0, completeness_1 = 0, completeness_2 = 0;
  double nodata_fraction = 0;  // missing / truth_cells
};

struct SlopeClassStats {
  std::string label;  // e.g. "10-25%", last "45%+"
  double lo_pct = 0;
  double hi_pct = 0;  // +inf for the last class
  ErrorStats stats;
};

struct AccuracyReport {
  ErrorStats all;
  std::vector<SlopeClassStats> per_slope;
};

// Statistics of `errors` (cells that have a value) with `missing` more truth cells without one.
// Cells outside [keep_lo, keep_hi] (open bounds) are dropped as outliers; pass infinities to keep
// everything. `errors` is reordered.
ErrorStats SummarizeErrors(std::vector<float>& errors, int64_t missing, double keep_lo = -INFINITY,
                           double keep_hi = INFINITY);

// Statistics over the truth grid. `error` is DSM - truth per cell (NaN where the DSM or the truth
// has no value), `truth_valid` says which truth cells have a value, `slope_deg` is the truth's
// slope (NaN: no class). All three rasters have the truth grid's size.
AccuracyReport ComputeAccuracy(const core::Raster<float>& error,
                               const core::Raster<uint8_t>& truth_valid,
                               const core::Raster<float>& slope_deg, const MetricsOptions& options);

// Linear-interpolated quantile q in [0, 1] (numpy's default); reorders `v`. NaN when empty.
double Quantile(std::vector<float>& v, double q);

// The stable JSON figures of one ErrorStats: rmse, mean, median, mae, nmad, std, min, max, p90,
// p99, completeness_0.5m, completeness_1m, completeness_2m, nodata_fraction, count, truth_cells,
// outliers_removed. Undefined figures (no cell) are null.
nlohmann::json StatsToJson(const ErrorStats& s);

}  // namespace sat2dsm::evaluation

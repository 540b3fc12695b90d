// One DSM evaluation: resample onto the truth grid, align, measure, report (JSON and pictures).
// The entry point for `sat2dsm eval`, the pipeline's run report and `sat2dsm experiment`.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "core/raster.h"
#include "core/status.h"
#include "stages/evaluation/alignment.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/metrics.h"

namespace sat2dsm::evaluation {

struct EvaluateOptions {
  AlignOptions align;
  MetricsOptions metrics;

  core::Status Validate() const;
};

struct Evaluation {
  Alignment alignment;
  ErrorStats before;        // the DSM as given, resampled onto the truth grid (dz = 0)
  AccuracyReport accuracy;  // after alignment
  // The DSM on the truth grid after alignment: dsm(p - shift) + dz (NaN: no value).
  DemGrid aligned;
  core::Raster<float> error;  // aligned - truth, metres; NaN where either has no value
};

// Evaluates `dsm` against `truth` on the truth's grid. Fails (with a message naming both) when
// the CRSs cannot be reconciled, the extents do not overlap, or there is no cell to compare.
core::Result<Evaluation> Evaluate(const DemGrid& dsm, const DemGrid& truth,
                                  const EvaluateOptions& options);

// The flat JSON report: dx, dy (truth CRS units), dx_px, dy_px (truth pixels), dz (m), rmse,
// mean, median, mae, nmad, std, min, max, p90, p99, completeness_0.5m/1m/2m, nodata_fraction,
// count, truth_cells, outliers_removed, per_slope {class: same figures}, and the run's settings.
nlohmann::json ToJson(const Evaluation& e, const DemGrid& truth, const EvaluateOptions& options);

// Writes error_map.png (+/- range_m colour ramp), hillshade_truth.png, hillshade_dsm.png and
// error.tif (float error, georeferenced like the truth) into `dir` (created if needed).
core::Status WriteReportImages(const Evaluation& e, const DemGrid& truth, const std::string& dir,
                               double range_m);

// Writes e.error (aligned DSM minus truth, metres, NaN = no value) to `path` as a float GeoTIFF
// georeferenced like the truth.
core::Status WriteErrorTiff(const Evaluation& e, const DemGrid& truth, const std::string& path);

}  // namespace sat2dsm::evaluation

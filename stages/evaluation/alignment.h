// Planimetric + vertical alignment of a DSM to a truth surface: the seed's least-squares 3D shift
// with a blunder threshold, and Nuth & Kaab (2011) as an alternative.
#pragma once

#include <cstdint>
#include <string>

#include "core/status.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/robust_shift.h"

namespace sat2dsm::evaluation {

enum class AlignMethod {
  kLeastSquares,  // Gauss-Newton on (dx, dy, dz) minimising sum of squared height residuals
  kNuthKaab,      // dh / tan(slope) = a cos(b - aspect) + c, iterated
  kNone,          // no alignment: the statistics of the DSM as it is
  // The DSM stays where it is horizontally (where its registration put it); dz by least squares
  // over the cells within blunder_m of it (iterated from the median difference). For comparing
  // DSMs of the same pairs without each getting its own horizontal shift.
  kVertical,
};

// "lsq", "nuth-kaab", "vertical" or "none"; the error names the option.
core::Result<AlignMethod> ParseAlignMethod(const std::string& name);
std::string AlignMethodName(AlignMethod m);

struct AlignOptions {
  AlignMethod method = AlignMethod::kLeastSquares;
  // Cells whose |residual| (metres) exceeds this are left out of the fit (the seed uses 6 m);
  // they still count in the statistics.
  double blunder_m = 6.0;
  // Before iterating, an integer-pixel search within +/- this many truth pixels picks the start
  // shift with the smallest NMAD of the height differences (so that shifts of several pixels,
  // beyond Gauss-Newton's linear range, still converge). 0 starts at zero shift.
  int search_radius_px = 10;
  int max_iterations = 30;
  // Converged when the shift increment is below this (truth pixels) and, for least squares, the
  // height increment below tolerance_m (metres).
  double tolerance_px = 1e-3;
  double tolerance_m = 1e-4;
  // The registration's least squares (method kLeastSquares; false: issue 4's metric, the
  // hard-cut iteration, which can cycle between two cell sets on a noisy DSM over a small
  // truth): RobustShiftFit with `loss` (constant blunder_m) on a cell set fixed at the start
  // shift, with a line search, so the cost only decreases; the integer start search is scored by
  // the same loss with cells losing their DSM value costed as blunders; relief below min_relief
  // (m/m, weakest horizontal direction) is reported in `robust` as not determined.
  bool line_search = false;
  ShiftLoss loss = ShiftLoss::kTruncated;
  double min_relief = 0.01;

  core::Status Validate() const;
};

// The DSM is moved by (dx, dy, dz) to match the truth: aligned(p) = dsm(p - shift) + dz.
struct Alignment {
  AlignMethod method = AlignMethod::kNone;
  double dx_px = 0, dy_px = 0;  // truth pixels, along columns and rows
  GeoShift shift;               // the same in the truth CRS's units
  double dz = 0;                // metres
  int iterations = 0;
  bool converged = true;
  int64_t inliers = 0;     // cells used in the last fit (|residual| <= blunder threshold)
  double start_dx_px = 0;  // the integer-pixel search result the iterations started from
  double start_dy_px = 0;
  // line_search only: why it stopped, standard errors (truth px, m), relief, outliers, history.
  RobustShiftResult robust;
};

// Truth-pixel offsets to a shift in the truth CRS (the geotransform's linear part).
GeoShift PixelsToGeo(const core::GeoTransform& t, double dx_px, double dy_px);

// Aligns `dsm` to `truth` (any grids and CRSs CheckComparable accepts). Fails when too few cells
// are within the blunder threshold to fit.
core::Result<Alignment> Align(const DemGrid& dsm, const DemGrid& truth,
                              const AlignOptions& options);

}  // namespace sat2dsm::evaluation

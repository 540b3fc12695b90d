// Least-squares and Nuth & Kaab alignment on the truth grid. Each iteration resamples the DSM
// from its own grid at the current shift (GDAL bilinear), so shifts never compound resampling.
#include "stages/evaluation/alignment.h"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <vector>

#include "core/log.h"
#include "stages/evaluation/metrics.h"

namespace sat2dsm::evaluation {
namespace {

constexpr char kLog[] = "eval";
// Nuth & Kaab: cells flatter than this carry no planimetric information and blow up
// dh / tan(slope); steeper ones are mostly noise (degrees).
constexpr double kNkMinSlopeDeg = 5.0;
constexpr double kNkMaxSlopeDeg = 70.0;
constexpr int kNkAspectBins = 72;  // 5 degree bins
constexpr int kNkMinPerBin = 20;   // cells for a bin median to be used
constexpr int64_t kMinFitCells = 30;
// The integer search looks at about this many cells (a regular subsample).
constexpr int64_t kSearchSamples = 15000;

bool Valid(float v) { return !std::isnan(v); }

// Median and NMAD of truth - dsm(p - (i, j) px) over a subsample; count of cells used.
struct SearchScore {
  double nmad = INFINITY;
  double median = 0;
  int64_t count = 0;
  double loss = INFINITY;  // line search: mean loss of dh - median, missing cells at rho(c)
};
SearchScore ScoreIntegerShift(const core::Raster<float>& w0, const core::Raster<float>& t, int i,
                              int j, int64_t stride, const AlignOptions& o) {
  std::vector<float> dh;
  int64_t missing = 0;
  const int64_t w = t.width(), h = t.height();
  for (int64_t y = 0; y < h; y += stride) {
    const int64_t sy = y - j;
    if (sy < 0 || sy >= h) continue;
    for (int64_t x = (y / stride) % stride; x < w; x += stride) {
      const int64_t sx = x - i;
      if (sx < 0 || sx >= w) continue;
      const float tv = t(x, y), dv = w0(sx, sy);
      if (Valid(tv) && Valid(dv)) dh.push_back(tv - dv);
      if (Valid(tv) && !Valid(dv)) ++missing;
    }
  }
  SearchScore s;
  s.count = static_cast<int64_t>(dh.size());
  if (dh.empty()) return s;
  s.median = Quantile(dh, 0.5);
  double rho = static_cast<double>(missing) * LossRho(o.loss, o.blunder_m, o.blunder_m);
  for (float& v : dh) {
    v = static_cast<float>(std::fabs(v - s.median));
    rho += LossRho(o.loss, v, o.blunder_m);
  }
  s.loss = rho / static_cast<double>(dh.size() + missing);
  s.nmad = 1.4826 * Quantile(dh, 0.5);
  return s;
}

core::Result<DemGrid> Shifted(const DemGrid& dsm, const DemGrid& truth, double px, double py) {
  return ResampleOnto(dsm, truth, PixelsToGeo(truth.transform, px, py));
}

// Median of truth - resampled DSM over cells with both values; NaN when none.
double MedianDifference(const core::Raster<float>& w, const core::Raster<float>& t) {
  std::vector<float> dh;
  dh.reserve(t.size());
  for (size_t k = 0; k < t.size(); ++k)
    if (Valid(t.data()[k]) && Valid(w.data()[k])) dh.push_back(t.data()[k] - w.data()[k]);
  return Quantile(dh, 0.5);
}

core::Status TooFewCells(const DemGrid& dsm, const DemGrid& truth, int64_t n, double blunder) {
  return core::Status::Failure(fmt::format(
      "aligning {} to {}: only {} cells have a height difference within the blunder threshold "
      "({} m), too few to fit a shift; check that the two surfaces describe the same area and "
      "datum, or raise --blunder",
      dsm.name, truth.name, n, blunder));
}

core::Result<Alignment> LeastSquares(const DemGrid& dsm, const DemGrid& truth,
                                     const AlignOptions& o, Alignment a) {
  const auto& t = truth.z;
  const int64_t w = t.width(), h = t.height();
  for (int it = 1; it <= o.max_iterations; ++it) {
    auto moved = Shifted(dsm, truth, a.dx_px, a.dy_px);
    if (!moved.ok()) return moved.status();
    const auto& d = moved->z;
    // Inliers: both heights present and |residual| within the blunder threshold.
    core::Raster<uint8_t> in(w, h, 0);
    for (size_t k = 0; k < t.size(); ++k) {
      const float tv = t.data()[k], dv = d.data()[k];
      in.data()[k] = Valid(tv) && Valid(dv) && std::fabs(dv + a.dz - tv) <= o.blunder_m;
    }
    Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    int64_t used = 0;
    for (int64_t y = 1; y + 1 < h; ++y) {
      for (int64_t x = 1; x + 1 < w; ++x) {
        // The DSM gradient is only trusted where the cell and its four neighbours are inliers:
        // next to a blunder the central difference is meaningless.
        if (!in(x, y) || !in(x - 1, y) || !in(x + 1, y) || !in(x, y - 1) || !in(x, y + 1)) continue;
        const double e = d(x, y) + a.dz - t(x, y);  // residual, metres
        // aligned(p) = dsm(p - s) + dz, so d(residual)/d(s) = -gradient (metres per pixel).
        const Eigen::Vector3d j(-0.5 * (d(x + 1, y) - d(x - 1, y)),
                                -0.5 * (d(x, y + 1) - d(x, y - 1)), 1.0);
        n.noalias() += j * j.transpose();
        b.noalias() += j * e;
        ++used;
      }
    }
    a.inliers = used;
    a.iterations = it;
    if (used < kMinFitCells) return TooFewCells(dsm, truth, used, o.blunder_m);
    // Relief check: the weakest planimetric direction must carry a mean squared gradient of at
    // least 1 mm per pixel, else the shift is undetermined.
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> relief(n.topLeftCorner<2, 2>());
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(n);
    if (relief.eigenvalues()[0] < 1e-6 * static_cast<double>(used) || ldlt.info() != Eigen::Success)
      return core::Status::Failure(fmt::format(
          "aligning {} to {}: the surface is too flat to determine a planimetric shift (no "
          "relief in the {} cells within the blunder threshold); use --align none",
          dsm.name, truth.name, used));
    const Eigen::Vector3d delta = -ldlt.solve(b);
    a.dx_px += delta[0];
    a.dy_px += delta[1];
    a.dz += delta[2];
    core::LogDebug(kLog, "lsq iteration {}: dx {:.4f} px, dy {:.4f} px, dz {:.4f} m, {} cells", it,
                   a.dx_px, a.dy_px, a.dz, used);
    if (std::fabs(delta[0]) < o.tolerance_px && std::fabs(delta[1]) < o.tolerance_px &&
        std::fabs(delta[2]) < o.tolerance_m) {
      a.converged = true;
      return a;
    }
  }
  a.converged = false;
  return a;
}

// AlignOptions::line_search: RobustShiftFit on s = (dx_px, dy_px, dz), residual
// dsm(p - s) + dz - truth(p) with the DSM's central-difference gradient, trusted by the smallest
// weight of its four neighbours (next to a blunder it means nothing). The cells are fixed at the
// start shift: truth cells whose resampled DSM has a value over the 5 x 5 cells around them, so
// that within two pixels of the start no cell loses its value or gradient as the bilinear
// footprint crosses a DSM hole (which made the cost jump at every non-integer shift). A fixed
// cell that does lose it costs as a blunder.
// One fit from a's shift on the cells fixed there.
core::Result<Alignment> LineSearchFromStart(const DemGrid& dsm, const DemGrid& truth,
                                            const AlignOptions& o, Alignment a) {
  const auto& t = truth.z;
  const int64_t w = t.width(), h = t.height();
  const double c = o.blunder_m;
  auto at_start = Shifted(dsm, truth, a.dx_px, a.dy_px);
  if (!at_start.ok()) return at_start.status();
  std::vector<int64_t> cells;
  for (int64_t y = 2; y + 2 < h; ++y)
    for (int64_t x = 2; x + 2 < w; ++x) {
      bool ok = Valid(t(x, y));
      for (int64_t v = -2; v <= 2 && ok; ++v)
        for (int64_t u = -2; u <= 2 && ok; ++u) ok = Valid(at_start->z(x + u, y + v));
      if (ok) cells.push_back(y * w + x);
    }
  core::Status failure;
  ShiftEvaluator evaluate = [&](const Eigen::Vector3d& s, bool jacobian, ShiftObservations& out) {
    out.e.clear(), out.j.clear(), out.trust.clear(), out.missing = 0;
    auto moved = Shifted(dsm, truth, s.x(), s.y());
    if (!moved.ok()) {
      failure = moved.status();
      return;
    }
    const float* d = moved->z.data();
    const float* tv = t.data();
    for (int64_t k : cells) {
      if (!Valid(d[k])) {
        ++out.missing;
        continue;
      }
      out.e.push_back(d[k] + s.z() - tv[k]);
      if (!jacobian) continue;
      const int64_t nb[4] = {k - 1, k + 1, k - w, k + w};
      double trust = 1;
      for (int n = 0; n < 4 && trust > 0; ++n)
        trust = Valid(d[nb[n]])
                    ? std::min(trust, LossWeight(o.loss, d[nb[n]] + s.z() - tv[nb[n]], c))
                    : 0;
      // aligned(p) = dsm(p - s) + dz, so d(residual)/d(s) = -gradient (metres per pixel).
      out.j.push_back(trust > 0 ? Eigen::Vector3d(-0.5 * (d[k + 1] - d[k - 1]),
                                                  -0.5 * (d[k + w] - d[k - w]), 1.0)
                                : Eigen::Vector3d::Zero());
      out.trust.push_back(trust);
    }
  };
  RobustShiftOptions ro;
  ro.loss = o.loss;
  ro.c_m = c;
  ro.max_iterations = o.max_iterations;
  ro.tolerance_h = o.tolerance_px;
  ro.tolerance_z_m = o.tolerance_m;
  ro.min_observations = kMinFitCells;
  const PixelMetres pm = GroundPixelSize(truth, truth.height() / 2.0);
  ro.metres_per_unit = std::sqrt(pm.x * pm.y);
  ro.min_relief = o.min_relief;
  RobustShiftResult r = RobustShiftFit(Eigen::Vector3d(a.dx_px, a.dy_px, a.dz), evaluate, ro);
  if (!failure.ok()) return failure;
  a.dx_px = r.s.x(), a.dy_px = r.s.y(), a.dz = r.s.z();
  a.iterations = r.iterations;
  a.inliers = r.used;
  a.converged = r.converged;
  if (r.stop == "too few observations") return TooFewCells(dsm, truth, r.used, o.blunder_m);
  a.robust = std::move(r);
  return a;
}

// The cell set is valid within two pixels of its start: a fit that ends more than a pixel away
// is run again from where it ended, on the cells valid there (at most kRestarts times).
core::Result<Alignment> LineSearchLeastSquares(const DemGrid& dsm, const DemGrid& truth,
                                               const AlignOptions& o, Alignment a) {
  constexpr int kRestarts = 5;
  int iterations = 0;
  std::vector<RobustShiftIteration> history;
  for (int k = 0;; ++k) {
    const double x0 = a.dx_px, y0 = a.dy_px;
    auto r = LineSearchFromStart(dsm, truth, o, a);
    if (!r.ok()) return r;
    a = std::move(r).value();
    iterations += a.iterations;
    history.insert(history.end(), a.robust.history.begin(), a.robust.history.end());
    const bool moved = std::hypot(a.dx_px - x0, a.dy_px - y0) > 1.0;
    if (!moved || !a.converged || k == kRestarts) {
      if (moved && a.converged) {
        a.converged = false;
        a.robust.converged = false;
        a.robust.stop = "max iterations";
      }
      break;
    }
    core::LogDebug(kLog, "line search ended {:.2f} px from its start: again from there",
                   std::hypot(a.dx_px - x0, a.dy_px - y0));
  }
  a.iterations = iterations;
  a.robust.iterations = iterations;
  a.robust.history = std::move(history);
  return a;
}

core::Result<Alignment> NuthKaab(const DemGrid& dsm, const DemGrid& truth, const AlignOptions& o,
                                 Alignment a) {
  const auto& t = truth.z;
  const SlopeAspect sa = ComputeSlopeAspect(truth);
  const PixelMetres pm = GroundPixelSize(truth, truth.height() / 2.0);
  const double col_sign = truth.transform.c[1] >= 0 ? 1.0 : -1.0;
  const double row_sign = truth.transform.c[5] < 0 ? 1.0 : -1.0;
  const double min_tan = std::tan(kNkMinSlopeDeg * M_PI / 180);
  const double max_tan = std::tan(kNkMaxSlopeDeg * M_PI / 180);
  a.converged = false;
  for (int it = 1; it <= o.max_iterations; ++it) {
    auto moved = Shifted(dsm, truth, a.dx_px, a.dy_px);
    if (!moved.ok()) return moved.status();
    const auto& d = moved->z;
    const double med = MedianDifference(d, t);
    std::vector<std::vector<float>> bins(kNkAspectBins);
    int64_t used = 0;
    for (size_t k = 0; k < t.size(); ++k) {
      const float tv = t.data()[k], dv = d.data()[k];
      if (!Valid(tv) || !Valid(dv)) continue;
      const double dh = tv - dv - med;
      if (std::fabs(dh) > o.blunder_m) continue;
      const double tan_s = std::tan(sa.slope_deg.data()[k] * M_PI / 180);
      if (!(tan_s >= min_tan && tan_s <= max_tan)) continue;
      const int bin = std::min(kNkAspectBins - 1,
                               static_cast<int>(sa.aspect_deg.data()[k] / 360.0 * kNkAspectBins));
      bins[bin].push_back(static_cast<float>(dh / tan_s));
      ++used;
    }
    a.inliers = used;
    a.iterations = it;
    // y = A cos(aspect) + B sin(aspect) + C on the bin medians; A = north, B = east (metres).
    Eigen::Matrix3d n = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    int nbins = 0;
    for (int k = 0; k < kNkAspectBins; ++k) {
      if (static_cast<int>(bins[k].size()) < kNkMinPerBin) continue;
      const double psi = (k + 0.5) * 2 * M_PI / kNkAspectBins;
      const Eigen::Vector3d j(std::cos(psi), std::sin(psi), 1.0);
      n.noalias() += j * j.transpose();
      b.noalias() += j * Quantile(bins[k], 0.5);
      ++nbins;
    }
    if (used < kMinFitCells || nbins < 3) return TooFewCells(dsm, truth, used, o.blunder_m);
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(n);
    if (ldlt.info() != Eigen::Success || ldlt.rcond() < 1e-12)
      return core::Status::Failure(fmt::format(
          "aligning {} to {}: too few slope aspects to fit Nuth & Kaab; use --align lsq", dsm.name,
          truth.name));
    const Eigen::Vector3d abc = ldlt.solve(b);
    // The DSM moves by (east, north) metres; truth pixels run east along columns and south
    // along rows for a north-up grid.
    const double ddx = abc[1] / pm.x * col_sign;
    const double ddy = -abc[0] / pm.y * row_sign;
    a.dx_px += ddx;
    a.dy_px += ddy;
    core::LogDebug(kLog, "nuth-kaab iteration {}: dx {:.4f} px, dy {:.4f} px, {} cells", it,
                   a.dx_px, a.dy_px, used);
    if (std::fabs(ddx) < o.tolerance_px && std::fabs(ddy) < o.tolerance_px) {
      a.converged = true;
      break;
    }
  }
  // Vertical offset as demcompare's Nuth & Kaab gives it: the mean difference over every cell
  // after the planimetric shift (blunders included).
  auto moved = Shifted(dsm, truth, a.dx_px, a.dy_px);
  if (!moved.ok()) return moved.status();
  double sum = 0;
  int64_t n = 0;
  for (size_t k = 0; k < t.size(); ++k) {
    const float tv = t.data()[k], dv = moved->z.data()[k];
    if (Valid(tv) && Valid(dv)) sum += tv - dv, ++n;
  }
  if (n == 0) return TooFewCells(dsm, truth, n, o.blunder_m);
  a.dz = sum / static_cast<double>(n);
  return a;
}

// kVertical: dz = mean of truth - DSM over the cells within o.blunder_m of the current dz,
// from the median difference, until it moves by less than o.tolerance_m.
core::Result<Alignment> VerticalOffset(const DemGrid& dsm, const DemGrid& truth,
                                       const AlignOptions& o, Alignment a) {
  auto w0 = Shifted(dsm, truth, 0, 0);
  if (!w0.ok()) return w0.status();
  const core::Raster<float>& t = truth.z;
  a.dz = MedianDifference(w0->z, t);
  if (std::isnan(a.dz)) return TooFewCells(dsm, truth, 0, o.blunder_m);
  for (a.iterations = 1; a.iterations <= o.max_iterations; ++a.iterations) {
    double sum = 0;
    int64_t n = 0;
    for (size_t k = 0; k < t.size(); ++k) {
      const float tv = t.data()[k], dv = w0->z.data()[k];
      if (Valid(tv) && Valid(dv) && std::fabs(tv - dv - a.dz) <= o.blunder_m) sum += tv - dv, ++n;
    }
    if (n == 0) return TooFewCells(dsm, truth, n, o.blunder_m);
    const double dz = sum / static_cast<double>(n);
    const bool done = std::fabs(dz - a.dz) < o.tolerance_m;
    a.dz = dz;
    a.inliers = n;
    if (done) {
      a.converged = true;
      break;
    }
  }
  return a;
}

}  // namespace

core::Result<AlignMethod> ParseAlignMethod(const std::string& name) {
  if (name == "lsq") return AlignMethod::kLeastSquares;
  if (name == "nuth-kaab") return AlignMethod::kNuthKaab;
  if (name == "none") return AlignMethod::kNone;
  if (name == "vertical") return AlignMethod::kVertical;
  return core::Status::Failure("unknown alignment method '" + name +
                               "' (--align): use lsq, nuth-kaab, vertical or none");
}

std::string AlignMethodName(AlignMethod m) {
  switch (m) {
    case AlignMethod::kLeastSquares:
      return "lsq";
    case AlignMethod::kNuthKaab:
      return "nuth-kaab";
    case AlignMethod::kNone:
      return "none";
    case AlignMethod::kVertical:
      return "vertical";
  }
  return "none";
}

core::Status AlignOptions::Validate() const {
  if (!(blunder_m > 0) || !std::isfinite(blunder_m))
    return core::Status::Failure(
        fmt::format("the blunder threshold (--blunder) must be > 0 metres, got {}", blunder_m));
  if (search_radius_px < 0 || search_radius_px > 100)
    return core::Status::Failure(
        fmt::format("the search radius must be 0..100 truth pixels, got {}", search_radius_px));
  if (max_iterations < 1 || max_iterations > 1000)
    return core::Status::Failure(
        fmt::format("max iterations must be 1..1000, got {}", max_iterations));
  if (!(tolerance_px > 0) || !(tolerance_m > 0))
    return core::Status::Failure("convergence tolerances must be > 0");
  return core::Status::Ok();
}

GeoShift PixelsToGeo(const core::GeoTransform& t, double dx_px, double dy_px) {
  return {dx_px * t.c[1] + dy_px * t.c[2], dx_px * t.c[4] + dy_px * t.c[5]};
}

core::Result<Alignment> Align(const DemGrid& dsm, const DemGrid& truth,
                              const AlignOptions& options) {
  const core::Status valid = options.Validate();
  if (!valid.ok()) return valid;
  Alignment a;
  a.method = options.method;
  if (options.method == AlignMethod::kNone) return a;
  if (options.method == AlignMethod::kVertical) return VerticalOffset(dsm, truth, options, a);

  auto w0 = Shifted(dsm, truth, 0, 0);
  if (!w0.ok()) return w0.status();
  if (options.search_radius_px > 0) {
    const int64_t stride = std::max<int64_t>(
        1, static_cast<int64_t>(std::sqrt(static_cast<double>(truth.z.size()) / kSearchSamples)));
    const SearchScore zero = ScoreIntegerShift(w0->z, truth.z, 0, 0, stride, options);
    SearchScore best = zero;
    const int r = options.search_radius_px;
    for (int j = -r; j <= r; ++j)
      for (int i = -r; i <= r; ++i) {
        // Require most of the zero-shift overlap so that a tiny overlap cannot win by luck.
        const SearchScore s = ScoreIntegerShift(w0->z, truth.z, i, j, stride, options);
        // Line search: the loss over every truth cell. The NMAD sees only the core of the
        // differences, mostly flat ground that does not depend on the horizontal shift; over a
        // small built-up truth it picks a wrong basin metres away.
        if (s.count * 2 >= zero.count &&
            (options.line_search ? s.loss < best.loss : s.nmad < best.nmad)) {
          best = s;
          a.dx_px = i;
          a.dy_px = j;
        }
      }
    a.dz = best.median;
  } else {
    a.dz = MedianDifference(w0->z, truth.z);
  }
  if (std::isnan(a.dz)) a.dz = 0;
  a.start_dx_px = a.dx_px;
  a.start_dy_px = a.dy_px;
  core::LogDebug(kLog, "start shift {} px, {} px, dz {:.3f} m", a.dx_px, a.dy_px, a.dz);

  auto result = options.method != AlignMethod::kLeastSquares
                    ? NuthKaab(dsm, truth, options, a)
                    : (options.line_search ? LineSearchLeastSquares(dsm, truth, options, a)
                                           : LeastSquares(dsm, truth, options, a));
  if (!result.ok()) return result;
  Alignment out = std::move(result).value();
  // The line search finds the truncated cost's minimum; the metric (issue 4's hard-cut
  // iteration, DSM-gradient Jacobian, five-inlier mask) has its fixed point up to ~0.6 px away on
  // steep built-up scenes. From the line search's minimum the metric's iteration is in its basin:
  // when it settles there (within two pixels), that is the answer, so that a registered DSM is
  // in place by the measure it is judged by; when it cycles or runs off, the line search's stands.
  if (options.method == AlignMethod::kLeastSquares && options.line_search && out.converged &&
      options.loss == ShiftLoss::kTruncated) {
    auto polished = LeastSquares(dsm, truth, options, out);
    if (polished.ok() && polished->converged &&
        std::hypot(polished->dx_px - out.dx_px, polished->dy_px - out.dy_px) < 2.0) {
      core::LogDebug(kLog, "metric polish: ({:.4f}, {:.4f}, {:.4f}) -> ({:.4f}, {:.4f}, {:.4f})",
                     out.dx_px, out.dy_px, out.dz, polished->dx_px, polished->dy_px, polished->dz);
      out.robust.polished = true;
      out.robust.polish_shift = {polished->dx_px - out.dx_px, polished->dy_px - out.dy_px,
                                 polished->dz - out.dz};
      out.dx_px = polished->dx_px, out.dy_px = polished->dy_px, out.dz = polished->dz;
      out.iterations += polished->iterations;
      out.inliers = polished->inliers;
    } else {
      core::LogDebug(kLog, "metric polish did not settle from ({:.4f}, {:.4f}, {:.4f})", out.dx_px,
                     out.dy_px, out.dz);
    }
  }
  out.shift = PixelsToGeo(truth.transform, out.dx_px, out.dy_px);
  return out;
}

}  // namespace sat2dsm::evaluation

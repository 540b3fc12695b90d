// sat2dsm eval DSM TRUTH: align a DSM to a reference surface and report its accuracy (JSON, and
// with --png an error map and hillshades).
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>

#include "apps/commands.h"
#include "core/file_io.h"
#include "core/gdal_io.h"
#include "stages/evaluation/evaluate.h"

namespace sat2dsm::apps {
namespace {

struct EvalArgs {
  std::string dsm, truth, json, png;
  std::string align = "lsq";
  double blunder = 6.0;
  double outlier_sigma = 0;
  int search_radius = 10;
  int max_iterations = 30;
  double png_range = 0;   // 0: the blunder threshold
  double fill_holes = 0;  // cells; 0: off
};

int Run(const EvalArgs& a) {
  evaluation::EvaluateOptions o;
  auto method = evaluation::ParseAlignMethod(a.align);
  if (!method.ok()) throw core::Error(method.message());
  o.align.method = *method;
  o.align.blunder_m = a.blunder;
  o.align.search_radius_px = a.search_radius;
  o.align.max_iterations = a.max_iterations;
  o.metrics.outlier_sigma = a.outlier_sigma;
  o.Validate().ThrowIfError();

  // The DSM only under the truth (and the alignment's margin): a whole-scene DSM against a 1 km
  // truth reads 1 km.
  auto truth = evaluation::LoadDem(a.truth);
  if (!truth.ok()) throw core::Error(truth.message());
  auto dsm = evaluation::LoadDemOver(a.dsm, &*truth);
  if (!dsm.ok()) throw core::Error(dsm.message());
  int64_t filled = 0;
  if (a.fill_holes > 0) {
    core::Result<int64_t> f = evaluation::FillHoles(*dsm, a.fill_holes);
    if (!f.ok()) throw core::Error(f.message());
    filled = *f;
  }
  auto ev = evaluation::Evaluate(*dsm, *truth, o);
  if (!ev.ok()) throw core::Error(ev.message());
  nlohmann::json j = evaluation::ToJson(*ev, *truth, o);
  j["dsm"] = a.dsm;
  j["truth"] = a.truth;
  if (a.fill_holes > 0) {
    j["fill_holes_cells"] = a.fill_holes;
    j["filled_dsm_cells"] = filled;
  }
  if (!a.png.empty()) {
    const double range = a.png_range > 0 ? a.png_range : a.blunder;
    evaluation::WriteReportImages(*ev, *truth, a.png, range).ThrowIfError();
  }
  if (a.json.empty()) {
    std::printf("%s\n", j.dump(2).c_str());
  } else {
    core::WriteFileAtomic(a.json, j.dump(2) + "\n").ThrowIfError();
    const auto& s = ev->accuracy.all;
    std::printf(
        "shift dx %.4f px, dy %.4f px, dz %.3f m; RMSE %.3f m, NMAD %.3f m, p90 %.3f m over %lld "
        "cells; completeness(<1 m) %.3f; report %s\n",
        ev->alignment.dx_px, ev->alignment.dy_px, ev->alignment.dz, s.rmse, s.nmad, s.p90,
        static_cast<long long>(s.count), s.completeness_1, a.json.c_str());
  }
  return 0;
}

}  // namespace

void RegisterEvalCommand(CLI::App& app, CommandContext& ctx) {
  auto args = std::make_shared<EvalArgs>();
  CLI::App* sub = app.add_subcommand(
      "eval",
      "align a DSM to a reference surface (least-squares 3D shift) and report its accuracy on "
      "the reference's grid. The DSM is moved by (dx, dy, dz) to match the truth; error = "
      "aligned DSM - truth. Exit code 0 ok, 1 error.");
  sub->add_option("dsm", args->dsm, "DSM to evaluate (any GDAL raster, band 1, nodata honoured)")
      ->required();
  sub->add_option("truth", args->truth, "reference surface; its grid is the evaluation grid")
      ->required();
  sub->add_option("--json", args->json, "write the JSON report to FILE (default: print it)");
  sub->add_option("--blunder", args->blunder,
                  "metres: cells whose residual exceeds this are left out of the fit (still "
                  "counted in the statistics)")
      ->capture_default_str();
  sub->add_option("--png", args->png,
                  "write error_map.png, hillshade_truth.png, hillshade_dsm.png and error.tif to "
                  "DIR");
  sub->add_option("--png-range", args->png_range,
                  "metres of error at full colour in error_map.png (default: the blunder "
                  "threshold)");
  sub->add_option("--align", args->align,
                  "lsq (the seed's least squares), nuth-kaab, vertical (dz only) or none")
      ->capture_default_str();
  sub->add_option("--outlier-sigma", args->outlier_sigma,
                  "drop errors beyond this many standard deviations from the mean before the "
                  "statistics (3 = demcompare's remove_outliers); 0 keeps all (the seed's way)")
      ->capture_default_str();
  sub->add_option("--search-radius", args->search_radius,
                  "truth pixels: integer-shift search before iterating (0 = start at no shift)")
      ->capture_default_str();
  sub->add_option("--max-iterations", args->max_iterations, "alignment iterations at most")
      ->capture_default_str();
  sub->add_option(
         "--fill-holes", args->fill_holes,
         "fill the DSM's no-data cells first (GDAL FillNodata: inverse distance from "
         "valid cells up to this many DSM cells away), so the statistics cover every truth "
         "cell the fill reaches, as the seed's RMSE of all the points; 0 = off")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  SetRunner(sub, ctx, [args] { return Run(*args); });
}

}  // namespace sat2dsm::apps

// sat2dsm dsm IMG1 IMG2 --out DSM.tif: the DSM of one stereo pair (epipolar rectification, SGM,
// triangulation, rasterisation) tile by tile through the tiling engine; writes a Float32 COG of
// heights above the ellipsoid (NaN = no data) and <out stem>.report.json.
#include "stages/dsm/dsm.h"

#include <cstdio>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/engine_cli.h"
#include "core/log.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

void RegisterDsmCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "dsm", "DSM from one stereo pair (rectification, SGM, triangulation; tiled, bounded memory)");
  struct Args {
    stages::dsm::DsmOptions o;
    std::vector<double> aoi, heights;
    EngineCliArgs engine;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("img1", a->o.image1, "left (reference) image with an RPC")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("img2", a->o.image2, "right image with an RPC")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("--out", a->o.out,
                  "output Cloud Optimized GeoTIFF (Float32 heights in metres above the WGS84 "
                  "ellipsoid, NaN = no data)")
      ->required();
  sub->add_option("--resolution", a->o.resolution,
                  "output cell size, metres (default: the pair's mean GSD)");
  sub->add_option("--aoi-utm", a->aoi,
                  "output extent XMIN YMIN XMAX YMAX, metres in --epsg (default: the pair's "
                  "common footprint)")
      ->expected(4);
  sub->add_option("--epsg", a->o.epsg,
                  "EPSG code of the output grid (default: the UTM zone of the pair's centre)");
  sub->add_option("--height-range", a->heights,
                  "HMIN HMAX, metres above the ellipsoid the surface may take (default: where "
                  "both RPCs are valid: height offset +- scale)")
      ->expected(2);
  sub->add_option("--orientation", a->o.orientation,
                  "folder written by 'sat2dsm orient': use its <image stem>.RPB (corrected RPCs) "
                  "instead of the images' own");
  sub->add_option("--band", a->o.band, "band of both images (1-based; 0 = the luminance of RGB)")
      ->capture_default_str();
  sub->add_option("--min-intersection-deg", a->o.min_intersection_deg,
                  "refuse pairs whose lines of sight meet at a smaller angle, degrees")
      ->capture_default_str();
  sub->add_option("--fill-radius", a->o.fill_radius,
                  "fill holes with valid cells on both sides within this many cells (0 = off)")
      ->capture_default_str();
  sub->add_option("--sgm-paths", a->o.sgm.num_paths, "SGM aggregation paths: 4, 8 or 16")
      ->capture_default_str();
  sub->add_option("--visibility-tolerance", a->o.visibility_tolerance_m,
                  "metres: drop points lying this far below the first DSM along a line of sight "
                  "(walls matched at the ground's disparity; 0 = off)")
      ->capture_default_str();
  sub->add_option("--cell-spread", a->o.cell_spread_m,
                  "metres: a cell whose points spread over more takes their upper quartile, not "
                  "the median (0 = median always)")
      ->capture_default_str();
  sub->add_option("--min-confidence", a->o.min_confidence,
                  "0..1: disparities whose SGM confidence (peak ratio) is below this are not "
                  "triangulated (0 = keep all; fewer cells, fewer wall errors)")
      ->capture_default_str();
  sub->add_option("--confidence-radius", a->o.confidence_radius_px,
                  "epipolar px: apply --min-confidence only this close to a height step (0 = "
                  "everywhere)")
      ->capture_default_str();
  AddEngineOptions(sub, a->engine);
  sub->add_option("--reference", a->o.reference,
                  "reference DSM (LiDAR, truth): the result is aligned to it and its accuracy "
                  "goes into the report")
      ->check(CLI::ExistingFile);
  sub->add_option("--report", a->o.report, "run report JSON (default: <out stem>.report.json)");

  SetRunner(sub, ctx, [a] {
    stages::dsm::DsmOptions o = a->o;
    if (!a->aoi.empty()) o.aoi = std::array<double, 4>{a->aoi[0], a->aoi[1], a->aoi[2], a->aoi[3]};
    if (!a->heights.empty()) o.height_range = std::array<double, 2>{a->heights[0], a->heights[1]};
    const tiling::EngineOptions e = ToEngineOptions(a->engine, "dsm");
    const stages::dsm::DsmRun r = stages::dsm::RunDsm(o, e).value();
    std::printf(
        "%s: %lld x %lld cells at %.2f m, %.1f%% valid; pair %s / %s at %.1f deg, disparities "
        "[%d, %d] px; %lld tiles (%lld failed) in %.2f s, peak RSS %s (budget %s)\n",
        o.out.c_str(), static_cast<long long>(r.plan.grid.width),
        static_cast<long long>(r.plan.grid.height), r.plan.grid.transform.PixelSizeX(),
        r.cells > 0 ? 100.0 * static_cast<double>(r.valid_cells) / static_cast<double>(r.cells)
                    : 0.0,
        r.plan.name1.c_str(), r.plan.name2.c_str(), r.plan.pair.intersection_deg, r.plan.pair.dmin,
        r.plan.pair.dmax, static_cast<long long>(r.report.tiles),
        static_cast<long long>(r.report.tiles_failed), r.report.wall_seconds,
        tiling::FormatBytes(r.report.peak_rss_bytes).c_str(),
        tiling::FormatBytes(r.report.memory.budget).c_str());
    if (r.reference.is_object())
      std::printf(
          "against %s after a (%.2f, %.2f, %.2f) m shift: rmse %.3f m, nmad %.3f m, |error| < 1 m "
          "%.1f%%\n",
          o.reference.c_str(), r.reference["dx"].get<double>(), r.reference["dy"].get<double>(),
          r.reference["dz"].get<double>(), r.reference["rmse"].get<double>(),
          r.reference["nmad"].get<double>(), 100 * r.reference["completeness_1m"].get<double>());
    if (r.report.tiles_failed > 0)
      core::LogWarn("dsm", "{} tiles failed and were written as nodata (see the report)",
                    r.report.tiles_failed);
    return 0;
  });
}

}  // namespace sat2dsm::apps

// sat2dsm fuse DSM DSM... --out FUSED.tif: the per-cell median of several per-pair DSMs on one
// grid, or the seed paper's adaptive median guided by an orthophoto (--fusion adaptive --guide),
// tile by tile through the tiling engine; writes a Float32 COG (NaN = no data) and
// <out stem>.report.json.
#include <cstdio>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/engine_cli.h"
#include "core/log.h"
#include "stages/fusion/fusion.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

void RegisterFuseCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "fuse",
      "median or adaptive median of several per-pair DSMs on one grid (tiled, bounded memory, "
      "COG)");
  struct Args {
    stages::fusion::FusionOptions o;
    std::string method = "median";
    EngineCliArgs engine;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("dsm", a->o.inputs,
                  "per-pair DSM GeoTIFFs (band 1; NaN or the band's nodata = no value), all on "
                  "one grid (same size, geotransform and CRS)")
      ->required();
  sub->add_option("--out", a->o.out, "output Cloud Optimized GeoTIFF (Float32, NaN = no data)")
      ->required();
  sub->add_option("--min-count", a->o.min_count,
                  "a cell gets a height only where at least this many DSMs have one (adaptive: "
                  "this many candidate heights in its window)")
      ->capture_default_str();
  sub->add_option("--fusion", a->method,
                  "median: per cell, the median of the DSMs' values; adaptive: the median of all "
                  "DSMs' values over the window cells whose guide grey level is close to the "
                  "cell's (the paper's eqs. 2-3; needs --guide)")
      ->check(CLI::IsMember({"median", "adaptive"}))
      ->capture_default_str();
  stages::fusion::AdaptiveMedianOptions& ad = a->o.adaptive;
  sub->add_option("--guide", a->o.guide,
                  "adaptive: orthophoto on the DSMs' grid (all bands; e.g. `sat2dsm ortho IMAGE "
                  "--dem DSM.tif` with the DSMs' --aoi-utm, --epsg, --resolution); its 0.5 / 99.5 "
                  "percentiles are mapped to 0..255");
  sub->add_option("--fusion-radius", ad.radius, "adaptive: window half side, cells (3: 7 x 7)")
      ->capture_default_str();
  sub->add_option("--sigma-s", ad.sigma_s, "adaptive: spatial sigma of the weight (eq. 2), cells")
      ->capture_default_str();
  sub->add_option("--sigma-c", ad.sigma_c,
                  "adaptive: intensity sigma of the weight (eq. 2), grey levels of the guide "
                  "stretched to 0..255")
      ->capture_default_str();
  sub->add_option("--gamma", ad.gamma,
                  "adaptive: a window cell is used where its weight exceeds this (eq. 3; >= 1: "
                  "the cell itself only)")
      ->capture_default_str();
  sub->add_option("--height-guard", ad.height_guard_m,
                  "adaptive: where a cell has 2+ heights of its own, its window's heights farther "
                  "than this from their median are left out, metres (0: off, the seed's window)")
      ->capture_default_str();
  AddEngineOptions(sub, a->engine);
  sub->add_option("--report", a->o.report, "run report JSON (default: <out stem>.report.json)");

  SetRunner(sub, ctx, [a] {
    stages::fusion::FusionOptions& o = a->o;
    o.method = a->method == "adaptive" ? stages::fusion::FusionMethod::kAdaptive
                                       : stages::fusion::FusionMethod::kMedian;
    const tiling::EngineOptions e = ToEngineOptions(a->engine, "fuse");
    const stages::fusion::FusionRun r = stages::fusion::RunFusion(o, e).value();
    std::printf(
        "%s: %s of %zu DSMs, %lld cells, %.1f%% valid (>= %d values); %lld tiles (%lld "
        "failed) in %.2f s, peak RSS %s (budget %s)\n",
        o.out.c_str(), a->method == "adaptive" ? "adaptive median" : "median", o.inputs.size(),
        static_cast<long long>(r.cells),
        r.cells > 0 ? 100.0 * static_cast<double>(r.valid_cells) / static_cast<double>(r.cells)
                    : 0.0,
        o.min_count, static_cast<long long>(r.report.tiles),
        static_cast<long long>(r.report.tiles_failed), r.report.wall_seconds,
        tiling::FormatBytes(r.report.peak_rss_bytes).c_str(),
        tiling::FormatBytes(r.report.memory.budget).c_str());
    if (r.report.tiles_failed > 0)
      core::LogWarn("fuse", "{} tiles failed and were written as nodata (see the report)",
                    r.report.tiles_failed);
    return 0;
  });
}

}  // namespace sat2dsm::apps

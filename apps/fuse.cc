// sat2dsm fuse DSM DSM... --out FUSED.tif: the per-cell median of several per-pair DSMs on one
// grid (the seed paper's fusion step), tile by tile through the tiling engine; writes a Float32
// COG (NaN = no data) and <out stem>.report.json.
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
      "fuse", "median of several per-pair DSMs on one grid (tiled, bounded memory, COG)");
  struct Args {
    stages::fusion::FusionOptions o;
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
                  "a cell gets a height only where at least this many DSMs have one")
      ->capture_default_str();
  AddEngineOptions(sub, a->engine);
  sub->add_option("--report", a->o.report, "run report JSON (default: <out stem>.report.json)");

  SetRunner(sub, ctx, [a] {
    const stages::fusion::FusionOptions& o = a->o;
    const tiling::EngineOptions e = ToEngineOptions(a->engine, "fuse");
    const stages::fusion::FusionRun r = stages::fusion::RunFusion(o, e).value();
    std::printf(
        "%s: median of %zu DSMs, %lld cells, %.1f%% valid (>= %d values); %lld tiles (%lld "
        "failed) in %.2f s, peak RSS %s (budget %s)\n",
        o.out.c_str(), o.inputs.size(), static_cast<long long>(r.cells),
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

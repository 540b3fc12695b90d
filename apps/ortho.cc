// sat2dsm ortho IMAGE --dem DEM.tif --out ORTHO.tif: orthorectify an image onto a DEM (or a
// given UTM grid) through its RPC, tile by tile through the tiling engine; writes a COG and a run
// report (<out stem>.report.json).
#include "stages/ortho/ortho.h"

#include <unistd.h>

#include <cstdio>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/engine_cli.h"
#include "core/log.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

void RegisterOrthoCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "ortho", "orthorectify an image onto a DEM through its RPC (tiled, bounded memory, COG)");
  struct Args {
    stages::ortho::OrthoOptions o;
    std::vector<double> aoi;
    std::string resampling = "bilinear";
    EngineCliArgs engine;
  };
  auto a = std::make_shared<Args>();
  sub->add_option("image", a->o.image, "image with an RPC (GeoTIFF tags, .RPB or _RPC.TXT)")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("--dem", a->o.dem,
                  "DEM GeoTIFF, heights in metres above the WGS84 ellipsoid (the RPC's height "
                  "reference; convert geoid heights first)")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("--out", a->o.out, "output Cloud Optimized GeoTIFF (Float32, NaN = no value)")
      ->required();
  sub->add_option("--resolution", a->o.resolution,
                  "output pixel size, metres (default: the DEM's pixel size)");
  sub->add_option("--aoi-utm", a->aoi, "output extent XMIN YMIN XMAX YMAX, metres in --epsg")
      ->expected(4);
  sub->add_option("--epsg", a->o.epsg, "EPSG code of the output grid (e.g. 32740 = UTM 40S)");
  sub->add_option("--band", a->o.band, "band of IMAGE (1-based; 0 = the luminance of RGB)")
      ->capture_default_str();
  sub->add_option("--resampling", a->resampling, "image kernel: bilinear or nearest")
      ->capture_default_str();
  sub->add_option("--orientation", a->o.orientation,
                  "folder written by 'sat2dsm orient': use its <image stem>.RPB (corrected RPC) "
                  "instead of the image's own");
  AddEngineOptions(sub, a->engine);
  sub->add_option("--report", a->o.report, "run report JSON (default: <out stem>.report.json)");

  SetRunner(sub, ctx, [a] {
    stages::ortho::OrthoOptions o = a->o;
    if (!a->aoi.empty()) o.aoi = std::array<double, 4>{a->aoi[0], a->aoi[1], a->aoi[2], a->aoi[3]};
    o.resampling = stages::ortho::ParseResampling(a->resampling).value();
    const tiling::EngineOptions e = ToEngineOptions(a->engine, "ortho");
    const tiling::RunReport r = stages::ortho::RunOrtho(o, e).value();
    std::printf(
        "%s: %lld tiles (%lld failed) in %.2f s, peak RSS %s (budget %s), cache hit rate "
        "%.1f%%\n",
        o.out.c_str(), static_cast<long long>(r.tiles), static_cast<long long>(r.tiles_failed),
        r.wall_seconds, tiling::FormatBytes(r.peak_rss_bytes).c_str(),
        tiling::FormatBytes(r.memory.budget).c_str(), 100.0 * r.cache.hit_rate());
    if (r.tiles_failed > 0)
      core::LogWarn("ortho", "{} tiles failed and were written as nodata (see the report)",
                    r.tiles_failed);
    return 0;
  });
}

}  // namespace sat2dsm::apps

// sat2dsm ortho IMAGE --dem DEM.tif --out ORTHO.tif: orthorectify an image onto a DEM (or a
// given UTM grid) through its RPC, tile by tile through the tiling engine; writes a COG and a run
// report (<out stem>.report.json).
#include "stages/ortho/ortho.h"

#include <unistd.h>

#include <cstdio>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "core/log.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

void RegisterOrthoCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "ortho", "orthorectify an image onto a DEM through its RPC (tiled, bounded memory, COG)");
  struct Args {
    stages::ortho::OrthoOptions o;
    std::vector<double> aoi;
    std::string memory_budget = "4G", resampling = "bilinear", on_error = "stop";
    int threads = 0;
    int64_t tile_size = 512;
    bool no_progress = false;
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
  sub->add_option("--band", a->o.band, "band of IMAGE (1-based)")->capture_default_str();
  sub->add_option("--resampling", a->resampling, "image kernel: bilinear or nearest")
      ->capture_default_str();
  sub->add_option("--memory-budget", a->memory_budget,
                  "memory for the block cache, the tiles in flight and GDAL's cache (e.g. 4G, "
                  "512M)")
      ->capture_default_str();
  sub->add_option("--threads", a->threads, "worker threads; 0 = all cores")->capture_default_str();
  sub->add_option("--tile-size", a->tile_size, "output tile side, pixels")->capture_default_str();
  sub->add_option("--on-tile-error", a->on_error,
                  "stop (the run fails naming the tile) or nodata (the tile is written as NaN "
                  "and listed in the report)")
      ->capture_default_str();
  sub->add_option("--report", a->o.report, "run report JSON (default: <out stem>.report.json)");
  sub->add_flag("--no-progress", a->no_progress, "no progress bar or progress log lines");

  SetRunner(sub, ctx, [a] {
    stages::ortho::OrthoOptions o = a->o;
    if (!a->aoi.empty()) o.aoi = std::array<double, 4>{a->aoi[0], a->aoi[1], a->aoi[2], a->aoi[3]};
    o.resampling = stages::ortho::ParseResampling(a->resampling).value();
    tiling::EngineOptions e;
    e.memory_budget = tiling::ParseByteSize(a->memory_budget, "--memory-budget").value();
    e.threads = a->threads;
    e.tile_size = a->tile_size;
    e.progress = !a->no_progress;
    e.label = "ortho";
    if (a->on_error == "stop") {
      e.on_error = tiling::TileErrorPolicy::kStop;
    } else if (a->on_error == "nodata") {
      e.on_error = tiling::TileErrorPolicy::kNodata;
    } else {
      throw core::Error("--on-tile-error '" + a->on_error + "': use stop or nodata");
    }
    if (core::Status s = e.Validate(); !s.ok()) throw core::Error("ortho: " + s.message());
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

// The shared tiling-engine options of the tiled subcommands (engine_cli.h).
#include "apps/engine_cli.h"

#include "core/status.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

void AddEngineOptions(CLI::App* sub, EngineCliArgs& a) {
  sub->add_option("--memory-budget", a.memory_budget,
                  "memory for the block cache, the tiles in flight and GDAL's cache (e.g. 4G, "
                  "512M)")
      ->capture_default_str();
  sub->add_option("--threads", a.threads, "worker threads; 0 = all cores")->capture_default_str();
  sub->add_option("--tile-size", a.tile_size, "output tile side, pixels")->capture_default_str();
  sub->add_option("--on-tile-error", a.on_error,
                  "stop (the run fails naming the tile) or nodata (the tile is written as NaN "
                  "and listed in the report)")
      ->capture_default_str();
  sub->add_flag("--no-progress", a.no_progress, "no progress bar or progress log lines");
}

tiling::EngineOptions ToEngineOptions(const EngineCliArgs& a, const std::string& label) {
  tiling::EngineOptions e;
  e.memory_budget = tiling::ParseByteSize(a.memory_budget, "--memory-budget").value();
  e.threads = a.threads;
  e.tile_size = a.tile_size;
  e.progress = !a.no_progress;
  e.label = label;
  if (a.on_error == "stop") {
    e.on_error = tiling::TileErrorPolicy::kStop;
  } else if (a.on_error == "nodata") {
    e.on_error = tiling::TileErrorPolicy::kNodata;
  } else {
    throw core::Error("--on-tile-error '" + a.on_error + "': use stop or nodata");
  }
  if (core::Status s = e.Validate(); !s.ok()) throw core::Error(label + ": " + s.message());
  return e;
}

}  // namespace sat2dsm::apps

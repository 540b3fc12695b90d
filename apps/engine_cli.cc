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
  sub->add_option("--tile-size", a.tile_size,
                  "output tile side, pixels (halved down to 128 when the budget needs it)")
      ->capture_default_str();
  sub->add_option("--on-tile-error", a.on_error,
                  "stop (the run fails naming the tile) or nodata (the tile is written as NaN "
                  "and listed in the report)")
      ->capture_default_str();
  sub->add_flag("--no-progress", a.no_progress, "no progress bar or progress log lines");
  sub->add_flag("--resume", a.resume,
                "continue an interrupted run from <out>.partial.tiles (its finished tiles are not "
                "recomputed); refused when the settings differ");
  a.sub = sub;
}

namespace {

// The parsed options of `sub` that change the output, as "name=value;..." (see ToEngineOptions).
std::string RunSettings(const CLI::App& sub) {
  std::string s = sub.get_name();
  for (const CLI::Option* o : sub.get_options()) {
    const std::string name = o->get_name();
    if (name == "--resume" || name == "--threads" || name == "--memory-budget" ||
        name == "--no-progress" || name == "--help" || o->count() == 0)
      continue;
    s += ";" + name + "=";
    for (const std::string& v : o->results()) s += v + ",";
  }
  return s;
}

}  // namespace

tiling::EngineOptions ToEngineOptions(const EngineCliArgs& a, const std::string& label) {
  tiling::EngineOptions e;
  e.memory_budget = tiling::ParseByteSize(a.memory_budget, "--memory-budget").value();
  e.threads = a.threads;
  e.tile_size = a.tile_size;
  e.progress = !a.no_progress;
  e.label = label;
  e.resume = a.resume;
  if (a.sub) e.settings = RunSettings(*a.sub);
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

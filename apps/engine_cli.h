// The tiling-engine options every tiled subcommand offers (--memory-budget, --threads,
// --tile-size, --on-tile-error, --no-progress, --resume), declared once.
#pragma once

#include <CLI/CLI.hpp>
#include <cstdint>
#include <string>

#include "tiling/engine.h"

namespace sat2dsm::apps {

struct EngineCliArgs {
  std::string memory_budget = "4G", on_error = "stop";
  int threads = 0;
  int64_t tile_size = 512;
  bool no_progress = false;
  bool resume = false;
  const CLI::App* sub = nullptr;  // the subcommand (its parsed options identify the run)
};

// Adds the options to `sub`, bound to `args` (which must outlive the parse).
void AddEngineOptions(CLI::App* sub, EngineCliArgs& args);

// The engine options from the parsed values; throws core::Error with the option's name when a
// value is not accepted. `label` names the log component and progress bar. The settings that
// identify the run for --resume are every parsed option of the subcommand except --resume,
// --threads, --memory-budget and --no-progress (which do not change the output).
tiling::EngineOptions ToEngineOptions(const EngineCliArgs& args, const std::string& label);

}  // namespace sat2dsm::apps

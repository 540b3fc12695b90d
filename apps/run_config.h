// The config of `sat2dsm run`, shared with `sat2dsm experiment` (which takes every run key and
// adds its own): the keys (declared once, with type, help and default), the shorthand flags, and
// the order they apply in: --config FILE, then the flags, then --set key=value.
#pragma once

#include <functional>
#include <set>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/engine_cli.h"
#include "core/config.h"
#include "stages/multiview/run.h"
#include "stages/sgm/sgm.h"

namespace sat2dsm::apps {

// The config: RunOptions plus the values that the options hold in other shapes.
struct RunConfig {
  stages::multiview::RunOptions o;
  EngineCliArgs engine;
  int tile_size = 512;
  bool progress = true;
  std::vector<double> aoi_utm, aoi_lonlat, angle_range = {10, 30}, height_range;
  std::string fusion = "adaptive", feature = "sift", model = "shift",
              subpixel_fit = stages::sgm::SubpixelFitName(o.pair.sgm.subpixel_fit);
  int sgm_paths = 8;
  bool edge_both_sides = false;
  // Multi-view tracks by default: pairwise tie points leave each image's along-epipolar shift
  // free (on the Pleiades triplet the pair DSMs sat at +2.05 / -1.96 / +0.06 m from the peer's,
  // with 1 px tracks at +0.56 / +0.53 / +0.57 m: one consistent offset the registration removes).
  RunConfig() { o.orient.bundle.track_merge_px = 1.0; }
};

// Every run key, bound to `c`.
void DeclareRunKeys(core::ConfigSchema& s, RunConfig& c);
// The typed options from the config's values (after the schema has loaded them).
void FinishRunConfig(RunConfig& c);

// The command line of a config-driven command: IMAGE..., --config, --set, the shorthand flags of
// the run keys, --no-progress, --help-config, --print-config.
struct ConfigArgs {
  std::vector<std::string> images, sets;
  std::string config;
  std::vector<std::vector<std::string>> flag_values;
  bool keep_pair_dsms = false, no_progress = false, help_config = false, print_config = false;
};
// `skip`: shorthand flags the command defines otherwise (e.g. experiment's --fusion list).
void AddConfigArgs(CLI::App* sub, ConfigArgs& a, const std::string& config_folder,
                   const std::set<std::string>& skip = {});
// Loads --config, then the flags (then `after_flags`: the command's own), then --set into
// `schema` (bound to `c`); throws core::Error naming the file, flag or key on a bad value.
void ApplyConfigArgs(const ConfigArgs& a, core::ConfigSchema& schema, RunConfig& c,
                     const std::function<void()>& after_flags = {});

}  // namespace sat2dsm::apps

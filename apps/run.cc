// sat2dsm run IMAGE... --out DIR | --config FILE.yaml [--set key=value ...]: the whole multi-view
// pipeline (stages/multiview/run.h). Every setting is a config key declared once below; the CLI
// flags are shorthands for keys, applied after the config file and before --set, and the
// effective config is written to DIR/config.yaml.
#include "stages/multiview/run.h"

#include <cstdio>
#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/engine_cli.h"
#include "apps/run_config.h"
#include "core/config.h"
#include "core/file_io.h"
#include "core/log.h"
#include "tiling/memory.h"

namespace sat2dsm::apps {

namespace {

namespace mv = stages::multiview;

std::function<std::string(double)> AtLeast(double lo) {
  return [lo](double v) { return v >= lo ? "" : fmt::format("must be >= {}", lo); };
}

std::function<std::string(int)> AtLeastCount(int lo) {
  return [lo](int v) { return v >= lo ? "" : fmt::format("must be {} or more", lo); };
}

std::function<std::string(int)> CountIn(int lo, int hi) {
  return [lo, hi](int v) {
    return v >= lo && v <= hi ? "" : fmt::format("must be in [{}, {}]", lo, hi);
  };
}

std::function<std::string(int)> OddCensus() {
  return [](int v) { return v >= 1 && v % 2 == 1 ? "" : std::string("must be odd and >= 1"); };
}

// The fusion node's keys (fusion.*), in DeclareRunKeys' order.
void DeclareFusionKeys(core::ConfigSchema& s, RunConfig& c) {
  mv::RunOptions& o = c.o;
  s.Add("fusion.method", &c.fusion, "adaptive (the seed's eqs. 2-3) or median",
        {"adaptive", "median"});
  s.Add("fusion.radius", &o.adaptive.radius, "adaptive window half side, cells");
  s.Add("fusion.sigma_s", &o.adaptive.sigma_s, "spatial sigma of eq. 2, cells");
  s.Add("fusion.sigma_c", &o.adaptive.sigma_c, "intensity sigma of eq. 2, grey levels (0..255)");
  s.Add("fusion.gamma", &o.adaptive.gamma, "weight threshold of eq. 3 (0..1)");
  s.Add("fusion.min_count", &o.adaptive.min_count, "heights a cell needs (1..K)");
  s.Add("fusion.height_guard_m", &o.adaptive.height_guard_m,
        "adaptive: where a cell has 2+ heights of its own, its window's heights farther than "
        "this from their median are left out, metres (0: off, the seed's window)");
  s.Add("fusion.fill_radius", &o.fill_radius,
        "hole fill of the fusion node, cells (0: off; filled cells have count 0); holes and "
        "steps are the per-cell median's, heights the fusion's");
  s.Add("fusion.fill_max_step_m", &o.fill_max_step_m,
        "the fill interpolates only between sides this close, metres (0: across steps too)",
        AtLeast(0));
  s.Add("fusion.raised_step_m", &o.raised_step_m,
        "a cell this far above the lowest median height within fusion.raised_radius needs "
        "fusion.raised_min_count pair heights, or it is no data, metres (0: off)",
        AtLeast(0));
  s.Add("fusion.raised_radius", &o.raised_radius, "see fusion.raised_step_m, cells",
        AtLeastCount(1));
  s.Add("fusion.raised_min_count", &o.raised_min_count, "see fusion.raised_step_m, heights",
        AtLeastCount(1));
  s.Add("fusion.step_guard_m", &o.step_guard_m,
        "adaptive: where the median surface spans more than this within "
        "fusion.step_guard_radius, the cell's own median, metres (0: off, the seed's window)",
        AtLeast(0));
  s.Add("fusion.step_guard_radius", &o.step_guard_radius, "see fusion.step_guard_m, cells",
        AtLeastCount(1));
  s.Add("fusion.guide_sigma", &o.guide_sigma,
        "adaptive: the guide smoothed by a Gaussian of this sigma before eq. 2, cells (0: off)",
        AtLeast(0));
}

}  // namespace

void DeclareRunKeys(core::ConfigSchema& s, RunConfig& c) {
  mv::RunOptions& o = c.o;
  s.Add("images", &o.images, "input images with RPCs (the command line's IMAGE... replace them)");
  s.Add("out", &o.out_dir, "output folder");
  s.Add("band", &o.band,
        "band matched in every image: 0 = the luminance (0.299 R + 0.587 G + 0.114 B of 3+ "
        "bands), or a 1-based band",
        [](int v) { return v >= 0 ? "" : std::string("must be 0 (luminance) or more"); });
  s.Add("aoi.utm", &c.aoi_utm,
        "xmin ymin xmax ymax in metres of aoi.epsg (empty: the images' "
        "common footprint)",
        4);
  s.Add("aoi.lonlat", &c.aoi_lonlat,
        "lon_min lat_min lon_max lat_max in degrees (instead of "
        "aoi.utm)",
        4);
  s.Add("aoi.epsg", &o.epsg, "EPSG code of the output grid (0: the UTM zone of the AOI)");
  s.Add("resolution", &o.resolution, "metres per output cell (0: the images' median GSD)",
        AtLeast(0));
  s.Add("pairs.count", &o.selection.pairs, "K: pairs fused", AtLeastCount(1));
  s.Add("pairs.angle_range", &c.angle_range,
        "intersection angle filter, degrees (the seed's 10 30)", 2);
  s.Add("pairs.min_aoi_overlap", &o.selection.min_aoi_overlap,
        "fraction of the AOI a pair must cover (0..1)", AtLeast(0));
  s.Add("pairs.ranking", &o.ranking,
        "heuristic or learned (by each pair's DSM against the "
        "LiDAR sample); empty: learned when a sample is given",
        {"", "heuristic", "learned"});
  s.Add("pairs.ranked_candidates", &o.ranked_candidates,
        "candidates (best by the heuristic) scored on the sample by the learned ranking");
  s.Add("pairs.oriented_candidates", &o.oriented_candidates,
        "at least this many of the heuristic's best candidates are tied by the orientation "
        "(0: pairs.count, or pairs.ranked_candidates with the learned ranking)",
        AtLeastCount(0));
  s.Add("registration.pairs", &o.registration_pairs,
        "the best pairs whose sample DSMs are fused for the registration to the LiDAR sample "
        "(or to the reference DSM)",
        AtLeastCount(1));
  s.Add("registration.window_m", &o.registration_window_m,
        "reference DSM: the DSM registration's window, the centred square of this side of the "
        "reference's overlap with the AOI, metres",
        AtLeast(50));
  DeclareFusionKeys(s, c);
  s.Add("lidar_sample", &o.lidar_sample, "small LiDAR DSM: learned ranking and registration");
  s.Add("reference_dsm", &o.reference_dsm,
        "reference DSM the DSMs are registered to over registration.window_m (a coarse one: the "
        "tie points)");
  s.Add("truth", &o.truth, "truth DSM: the accuracy goes into report.json and the last line");
  s.Add("heights.range", &c.height_range, "HMIN HMAX metres (empty: from the tie points)", 2);
  s.Add("heights.percentile", &o.height_percentile,
        "tie point heights' robust range: this percentile and 100 minus it");
  s.Add("heights.margin_m", &o.height_margin_m, "metres added on both sides", AtLeast(0));
  s.Add("heights.margin_fraction", &o.height_margin_fraction,
        "fraction of the tie points' span added on both sides", AtLeast(0));
  s.Add("orientation.feature", &c.feature, "tie point detector", {"sift", "orb", "akaze"});
  s.Add("orientation.model", &c.model, "RPC bias model", {"shift", "affine"});
  s.Add("orientation.windows", &o.orient.tie_points.max_grid,
        "tie point windows per side of each pair's overlap (at most windows x windows)",
        CountIn(1, 64));
  s.Add("orientation.tie_windows", &o.tie_windows,
        "tie point windows per side of the pairs that only tie a view to the block, not "
        "candidates (at most orientation.windows; 0: orientation.windows; a pair with too few "
        "tie points is matched again with orientation.windows)",
        CountIn(0, 64));
  s.Add("orientation.max_features", &o.orient.tie_points.max_features,
        "features detected per tie point window and image", AtLeastCount(16));
  s.Add("orientation.detect_downsample", &o.orient.tie_points.detect_downsample,
        "tie point features detected on windows reduced by this factor (1 or 2), mapped back to "
        "full-resolution pixels",
        CountIn(1, 2));
  s.Add("orientation.track_merge_px", &o.orient.bundle.track_merge_px,
        "matches of different pairs this close in a shared view become one multi-view track "
        "(pixels; 0: pairwise)",
        AtLeast(0));
  s.Add("matching.sgm_paths", &c.sgm_paths, "SGM paths: 4, 8 or 16");
  s.Add("matching.subpixel_fit", &c.subpixel_fit,
        "sub-pixel disparity from the winner's aggregated cost and its neighbours: equiangular "
        "(the symmetric V) or parabola",
        {"equiangular", "parabola"});
  s.Add("matching.census_width", &o.pair.sgm.census_width,
        "census window width, epipolar pixels (odd; width x height at most 65)", OddCensus());
  s.Add("matching.census_height", &o.pair.sgm.census_height,
        "census window height, epipolar pixels (odd)", OddCensus());
  s.Add("matching.visibility_tolerance_m", &o.pair.visibility_tolerance_m,
        "visibility test tolerance, metres (0: off)", AtLeast(0));
  s.Add("matching.min_confidence", &o.pair.min_confidence, "SGM peak-ratio threshold 0..1 (0: off)",
        AtLeast(0));
  s.Add("matching.lr_max_diff", &o.pair.sgm.lr_max_diff,
        "left-right check tolerance, pixels (-1: no check)");
  s.Add("matching.confidence_radius_px", &o.pair.confidence_radius_px,
        "matching.min_confidence applies only this close to a disparity step, epipolar pixels "
        "(0: everywhere)",
        AtLeastCount(0));
  s.Add("matching.edge_band_px", &o.pair.edge_band_px,
        "disparities this close to a step down of more than 2 m are dropped, epipolar pixels "
        "(0: off)",
        AtLeastCount(0));
  s.Add("matching.edge_both_sides", &c.edge_both_sides,
        "matching.edge_band_px on both sides of a step (false: the occluded side only)");
  s.Add("matching.speckle_window", &o.pair.sgm.speckle_window,
        "largest disparity blob removed as a speckle, epipolar pixels (0: off)", AtLeastCount(0));
  s.Add("matching.p1", &o.pair.sgm.p1, "SGM penalty of a 1-pixel disparity change, census bits");
  s.Add("matching.p2", &o.pair.sgm.p2, "SGM penalty of a larger jump, census bits");
  s.Add("matching.cell_spread_m", &o.pair.cell_spread_m,
        "points spreading more than this in a cell take their upper quantile (0: median)",
        AtLeast(0));
  s.Add("engine.threads", &c.engine.threads, "worker threads (0: all cores)", AtLeast(0));
  s.Add("engine.memory_budget", &c.engine.memory_budget, "memory budget, e.g. 4G or 512M");
  s.Add("engine.tile_size", &c.tile_size,
        "output tile side, cells (halved down to 128 when the memory budget needs it)");
  s.Add("engine.on_tile_error", &c.engine.on_error,
        "stop (the run fails naming the tile) or nodata (the tile is written as NaN, listed in "
        "report.json, and retried by a resume)",
        {"stop", "nodata"});
  s.Add("engine.resume", &c.engine.resume,
        "continue an interrupted run in the same folder: its finished dense and orthophoto "
        "tiles are kept; refused when the settings differ");
  s.Add("keep_pair_dsms", &o.keep_pair_dsms, "also write each pair's DSM to DIR/pairs/");
  s.Add("progress", &c.progress, "progress bar (terminal) or progress log lines");
}

void FinishRunConfig(RunConfig& c) {
  mv::RunOptions& o = c.o;
  auto four = [](const std::vector<double>& v) {
    return v.empty() ? std::optional<std::array<double, 4>>()
                     : std::array<double, 4>{v[0], v[1], v[2], v[3]};
  };
  o.aoi_utm = four(c.aoi_utm);
  o.aoi_lonlat = four(c.aoi_lonlat);
  o.selection.min_angle_deg = c.angle_range.at(0);
  o.selection.max_angle_deg = c.angle_range.at(1);
  if (!c.height_range.empty())
    o.height_range = std::array<double, 2>{c.height_range[0], c.height_range[1]};
  o.fusion = c.fusion == "median" ? stages::fusion::FusionMethod::kMedian
                                  : stages::fusion::FusionMethod::kAdaptive;
  o.orient.tie_points.feature = orientation::ParseFeatureType(c.feature, "orientation.feature");
  o.orient.registration.tie_point_remedy =
      "Use more tie points (a larger orientation.max_features or orientation.windows), or give a "
      "part of the reference as --lidar-sample (its DSMs are registered cell by cell)";
  o.orient.bundle.model =
      c.model == "affine" ? orientation::BiasModel::kAffine : orientation::BiasModel::kShift;
  o.pair.sgm.num_paths = c.sgm_paths;
  o.pair.sgm.subpixel_fit = stages::sgm::ParseSubpixelFit(c.subpixel_fit, "matching.subpixel_fit");
  o.pair.edge_occluded_side_only = !c.edge_both_sides;
  c.engine.tile_size = c.tile_size;
  c.engine.no_progress = !c.progress;
  o.orient.progress = c.progress;
}

namespace {

// Shorthand flags: flag -> key; values joined as a YAML list when the key takes several.
struct Flag {
  const char* flag;
  const char* key;
  int values;  // 1, or the list length
  const char* help;
};
constexpr Flag kFlags[] = {
    {"--out", "out", 1, "output folder"},
    {"--aoi-utm", "aoi.utm", 4, "XMIN YMIN XMAX YMAX metres (with --epsg)"},
    {"--epsg", "aoi.epsg", 1, "EPSG code of --aoi-utm / the output grid"},
    {"--aoi-lonlat", "aoi.lonlat", 4, "LON_MIN LAT_MIN LON_MAX LAT_MAX degrees"},
    {"--resolution", "resolution", 1, "metres per cell (default: the median GSD)"},
    {"--pairs", "pairs.count", 1, "K pairs fused (default 5)"},
    {"--angle-range", "pairs.angle_range", 2, "MIN MAX intersection angle, degrees (10 30)"},
    {"--ranking", "pairs.ranking", 1, "heuristic or learned"},
    {"--fusion", "fusion.method", 1, "adaptive (default) or median"},
    {"--lidar-sample", "lidar_sample", 1, "LiDAR sample DSM (learned ranking, registration)"},
    {"--reference-dsm", "reference_dsm", 1, "reference DSM for the registration"},
    {"--truth", "truth", 1, "truth DSM: accuracy in the report"},
    {"--height-range", "heights.range", 2, "HMIN HMAX metres (default: from the tie points)"},
    {"--threads", "engine.threads", 1, "worker threads (0 = all cores)"},
    {"--memory-budget", "engine.memory_budget", 1, "e.g. 4G, 512M"},
    {"--tile-size", "engine.tile_size", 1, "output tile side, cells"},
    {"--on-tile-error", "engine.on_tile_error", 1, "stop (default) or nodata"},
};

// What identifies a run for engine.resume: the effective config with the keys that do not change
// the outputs (resume, threads, memory budget, progress) at fixed values.
std::string ResumeSettings(const core::ConfigSchema& schema, RunConfig& c) {
  const EngineCliArgs engine = c.engine;
  const bool progress = c.progress;
  c.engine.resume = false;
  c.engine.threads = 0;
  c.engine.memory_budget = "";
  c.progress = true;
  std::string yaml = schema.ToYaml();
  c.engine = engine;
  c.progress = progress;
  return yaml;
}

}  // namespace

void AddConfigArgs(CLI::App* sub, ConfigArgs& a, const std::string& config_folder,
                   const std::set<std::string>& skip) {
  a.flag_values.resize(std::size(kFlags));
  sub->add_option("images", a.images, "images with RPCs (override the config's images)");
  sub->add_option("--config", a.config, "YAML config (keys: README, " + config_folder + ")");
  sub->add_option("--set", a.sets, "key=value overriding the config (repeatable)");
  for (size_t i = 0; i < std::size(kFlags); ++i)
    if (!skip.count(kFlags[i].flag))
      sub->add_option(kFlags[i].flag, a.flag_values[i], kFlags[i].help)->expected(kFlags[i].values);
  sub->add_flag("--no-progress", a.no_progress, "no progress bar or progress log lines");
  sub->add_flag("--help-config", a.help_config, "print every config key and exit");
  sub->add_flag("--print-config", a.print_config,
                "print the effective config (YAML, after --config, the flags and --set) and exit");
}

void ApplyConfigArgs(const ConfigArgs& a, core::ConfigSchema& schema, RunConfig& c,
                     const std::function<void()>& after_flags) {
  if (!a.config.empty()) schema.LoadYamlFile(a.config).ThrowIfError();
  for (size_t i = 0; i < std::size(kFlags); ++i) {
    const std::vector<std::string>& v = a.flag_values[i];
    if (v.empty()) continue;
    std::string value = v.size() == 1 && kFlags[i].values == 1 ? v[0] : "[";
    if (kFlags[i].values > 1)
      for (size_t k = 0; k < v.size(); ++k)
        value += (k ? ", " : "") + v[k] + (k + 1 == v.size() ? "]" : "");
    if (core::Status s = schema.Set(std::string(kFlags[i].key) + "=" + value); !s.ok())
      throw core::Error(std::string(kFlags[i].flag) + ": " + s.message());
  }
  if (a.keep_pair_dsms) schema.Set("keep_pair_dsms=true").ThrowIfError();
  if (a.no_progress) schema.Set("progress=false").ThrowIfError();
  if (after_flags) after_flags();
  for (const std::string& s : a.sets) schema.Set(s).ThrowIfError();
  if (!a.images.empty()) c.o.images = a.images;
}

void RegisterRunCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "run",
      "the whole multi-view pipeline: orientation, pair selection, registration, "
      "per-tile matching and adaptive-median fusion, orthophoto");
  auto a = std::make_shared<ConfigArgs>();
  AddConfigArgs(sub, *a, "configs/run/");
  sub->add_flag("--keep-pair-dsms", a->keep_pair_dsms, "also write each pair's DSM");
  auto resume = std::make_shared<bool>(false);
  sub->add_flag("--resume", *resume,
                "continue an interrupted run in --out DIR (engine.resume: true)");

  SetRunner(sub, ctx, [a, resume] {
    RunConfig c;
    core::ConfigSchema schema;
    DeclareRunKeys(schema, c);
    if (a->help_config) {
      std::printf("%s", schema.MarkdownTable().c_str());
      return 0;
    }
    ApplyConfigArgs(*a, schema, c, [&] {
      if (*resume) schema.Set("engine.resume=true").ThrowIfError();
    });
    if (a->print_config) {
      std::printf("%s", schema.ToYaml().c_str());
      return 0;
    }
    FinishRunConfig(c);
    tiling::EngineOptions e = ToEngineOptions(c.engine, "run");
    e.settings = ResumeSettings(schema, c);
    const mv::RunResult r = mv::RunMultiView(c.o, e).value();
    core::WriteFileAtomic((std::filesystem::path(c.o.out_dir) / "config.yaml").string(),
                          schema.ToYaml())
        .ThrowIfError();
    std::string used;
    for (const int k : r.plan.used) {
      const auto& p = r.plan.candidates[static_cast<size_t>(k)];
      used += fmt::format("{}{}-{}", used.empty() ? "" : ", ", r.plan.stems[p.view1],
                          r.plan.stems[p.view2]);
    }
    std::printf(
        "%s/dsm.tif: %lld x %lld cells at %g m, %.1f%% valid, %zu pairs fused (%s) by "
        "the %s; %.1f s, %.2f km2/h, peak RSS %s\n",
        c.o.out_dir.c_str(), static_cast<long long>(r.plan.grid.width),
        static_cast<long long>(r.plan.grid.height), r.plan.resolution,
        r.cells ? 100.0 * static_cast<double>(r.valid_cells) / r.cells : 0.0, r.plan.used.size(),
        used.c_str(),
        c.o.fusion == stages::fusion::FusionMethod::kAdaptive ? "adaptive median" : "median",
        r.wall_seconds, r.km2_per_hour, tiling::FormatBytes(tiling::PeakRssBytes()).c_str());
    if (e.resume)
      std::printf(
          "resumed: %lld of %lld dense tiles and %lld orthophoto tiles kept from the "
          "interrupted run\n",
          static_cast<long long>(r.report.tiles_skipped), static_cast<long long>(r.report.tiles),
          static_cast<long long>(r.ortho_tiles_skipped));
    if (r.report.tiles_failed > 0) {
      std::string ids;
      for (const tiling::TileError& t : r.report.errors)
        ids += (ids.empty() ? "" : ", ") + std::to_string(t.tile);
      std::printf(
          "%lld tiles failed and are no data (tiles %s; report.json engine.tile_errors); "
          "rerun with --resume to retry them\n",
          static_cast<long long>(r.report.tiles_failed), ids.c_str());
    }
    if (!r.accuracy.is_null())
      std::printf(
          "against %s after a (%.2f, %.2f, %.2f) m shift: rmse %.3f m, nmad %.3f m, "
          "|error| < 1 m %.1f%%\n",
          c.o.truth.c_str(), r.accuracy.value("dx", 0.0), r.accuracy.value("dy", 0.0),
          r.accuracy.value("dz", 0.0), r.accuracy.value("rmse", 0.0), r.accuracy.value("nmad", 0.0),
          100.0 * r.accuracy.value("completeness_1m", 0.0));
    return 0;
  });
}

}  // namespace sat2dsm::apps

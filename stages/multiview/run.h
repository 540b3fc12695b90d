// The whole multi-view pipeline of the seed paper in one streaming pass (`sat2dsm run`):
//
//   plan (views, AOI, candidate pairs)  ->  orientation (tie points of the pairs that need them,
//   bias bundle adjustment)  ->  scene height range from the tie points  ->  pair selection
//   (heuristic, or the seed's learned ranking by each pair's DSM over a LiDAR sample)  ->
//   registration to the sample or a reference DSM, applied to the RPCs  ->  per output tile ONE
//   flow graph: for each selected pair a branch (epipolar resampling, SGM, triangulation into the
//   tile's grid), then the fusion node (median or adaptive median of the K layers, guided by the
//   orthophoto intensity), then the hole fill  ->  orthophoto on the fused DSM.
//
// Every scene-wide decision (grid, heights, pairs, stretch, disparity ranges) is made once here,
// before any tile. Errors found while planning (no pair in the angle range, fewer than 2 images
// over the AOI, a sample outside the AOI, an image without RPC) are reported before anything is
// written.
#pragma once

#include <array>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "core/status.h"
#include "stages/dsm/dsm.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/fusion/adaptive_median.h"
#include "stages/multiview/layer_fusion.h"
#include "stages/orientation/orientation.h"
#include "stages/pairs/pairs.h"
#include "tiling/engine.h"

namespace sat2dsm::stages::multiview {

// DsmOptions' defaults with run's confidence filter near steps (RunOptions::pair).
inline dsm::DsmOptions StrictPairOptions() {
  dsm::DsmOptions d;
  d.min_confidence = 0.45;
  d.confidence_radius_px = 4;
  return d;
}

struct RunOptions {
  std::vector<std::string> images;  // two or more images with RPCs
  std::string out_dir;              // the run's folder (created; see README "run outputs")
  // Band matched in every image: 0 = the luminance (0.299 R + 0.587 G + 0.114 B for 3+ bands,
  // the band itself for one), or a 1-based band.
  int band = core::kLuminanceBand;
  // Output extent: `aoi_utm` (xmin, ymin, xmax, ymax metres in `epsg`), or `aoi_lonlat`
  // (lon_min, lat_min, lon_max, lat_max degrees, turned into the UTM zone of its centre), or
  // neither: the common footprint of all images.
  std::optional<std::array<double, 4>> aoi_utm, aoi_lonlat;
  int epsg = 0;
  double resolution = 0;  // metres per cell; 0 = the median GSD of the images, to the cm
  pairs::PairSelectionOptions selection;
  // "heuristic" or "learned" (needs lidar_sample); empty = learned with a sample, else heuristic.
  std::string ranking;
  // The learned ranking scores this many candidates (the best by the heuristic) on the sample.
  int ranked_candidates = 8;
  // The orientation ties (and a heuristic ranking with a sample scores) at least this many of the
  // heuristic's best candidates; 0: K, or ranked_candidates with the learned ranking. A study
  // over K sets it so that the orientation does not depend on K.
  int oriented_candidates = 0;
  // The registration to the sample fuses the sample DSMs of this many of the ranking's best
  // pairs (a fixed number, so that the corrected RPCs do not depend on K).
  int registration_pairs = 5;
  // With --reference-dsm: the tie points' registration is refined by the DSM's over the centred
  // square of this side (metres) of the reference's overlap with the AOI, the best
  // registration_pairs pairs made over it (a coarser reference keeps the tie points' alone).
  double registration_window_m = 400;
  // Tie point windows per side of the orientation's pairs that only tie a view to the block
  // (not candidates), at most orient.tie_points.max_grid; 0: as many as the candidates get. A
  // pair whose reduced windows give fewer than orient.bundle.min_tie_points is matched again
  // with all of them. 2 x 2 instead of 4 x 4 windows: the same accuracy over the six region
  // scenes, a fifth less wall time at 1 km (bench/RESULTS.md, stop 31).
  int tie_windows = 2;
  fusion::FusionMethod fusion = fusion::FusionMethod::kAdaptive;
  fusion::AdaptiveMedianOptions adaptive;
  // The hole fill of the fusion node (cells; 0 = off; dsm::FillHoles); filled cells have count
  // 0. Holes, sides and steps are the per-cell median surface's for both fusions (so the
  // adaptive median has the median's cells), the interpolated heights the fusion's.
  int fill_radius = 3;
  // The fill interpolates only between sides within this many metres of each other (a hole
  // across a wall or a tree crown no pair matched stays empty); 0 = across steps too.
  double fill_max_step_m = 1;
  // Unconfirmed raised cells (SurfaceRules, layer_fusion.h): a cell more than raised_step_m above
  // the lowest per-cell median height within raised_radius cells needs raised_min_count pair
  // heights, or it is no data (0 m = off).
  double raised_step_m = 2;
  int raised_radius = 2;
  int raised_min_count = 2;
  // The adaptive median's step guard (SurfaceRules): where the per-cell median surface spans
  // more than step_guard_m within step_guard_radius cells, the cell's own median (0 m = off).
  double step_guard_m = 5;
  int step_guard_radius = 2;
  // The adaptive median's guide smoothed by a Gaussian of this sigma (cells; 0 = off), so that
  // the image's texture and noise within one surface do not split the window (eq. 2 compares
  // single cells). 3 (1.5 m at 0.5 m): over the six region scenes 2 and 3 lower the mean RMSE
  // (1.2282 -> 1.2238 / 1.2253 m) and raise completeness on all six, 4 is worse again; on the
  // Pleiades triplet, whose texture is stronger, 2 / 3 / 4 give 0.303 / 0.297 / 0.294 m against
  // the peer (0.320 unsmoothed). bench/RESULTS.md, stop 33.
  double guide_sigma = 3;
  std::string lidar_sample;   // small LiDAR DSM: learned ranking + registration
  std::string reference_dsm;  // reference DSM: registration of the tie points (no sample)
  std::string truth;          // full truth DSM: the accuracy goes into the report
  bool keep_pair_dsms = false;
  // Heights: the tie points' [percentile, 100 - percentile] widened by margin_m plus
  // margin_fraction of their span, within the RPCs' validity; or given.
  std::optional<std::array<double, 2>> height_range;
  double height_percentile = 1.0;
  double height_margin_m = 15.0;
  double height_margin_fraction = 0.2;
  orientation::OrientOptions orient;  // tie points, bundle (track merging on), registration
  // Per-pair matching/triangulation settings (no fill). Stricter than `dsm`'s own defaults: a
  // disparity whose SGM confidence is below 0.45 within 4 epipolar pixels of a height step (the
  // shadowed and occluded strips beside walls, where the roof's disparity spreads over the
  // ground) is dropped, since the other pairs and the hole fill cover its cell (README, Run).
  dsm::DsmOptions pair = StrictPairOptions();

  core::Status Validate() const;
};

// The planning pass's decisions.
struct RunPlan {
  std::vector<std::string> stems;
  std::vector<core::RpcCamera> cameras;  // as read (before orientation)
  std::vector<core::Window> extents;
  std::array<double, 4> aoi{};  // metres in epsg
  int epsg = 0;
  double resolution = 0;
  tiling::OutputGrid grid;
  double h_min = 0, h_max = 0;  // metres above the ellipsoid
  std::string height_source;    // "tie points", "tie points over the AOI", "given", "rpc validity"
  int tie_points = 0;           // used for the height range
  std::vector<pairs::ViewGeometry> views;
  std::vector<pairs::PairCandidate> candidates;
  std::vector<std::pair<int, int>> orientation_pairs;
  std::vector<int> used;  // candidate indices of the fused pairs, best first
  // The LiDAR sample's extent on the grid (metres in epsg, whole cells inside the AOI), or the
  // reference DSM's registration window.
  std::optional<std::array<double, 4>> sample_extent;
  // The reference DSM's cells under that window, read once by the plan (with --reference-dsm).
  std::shared_ptr<const evaluation::DemGrid> reference_window;
  int guide_view = -1;  // view whose intensity guides the adaptive fusion
  nlohmann::json ToJson() const;
};

struct RunResult {
  RunPlan plan;
  tiling::RunReport report;                     // the dense graph
  int64_t ortho_tiles_skipped = 0;              // orthophoto tiles a resume took from its journal
  std::map<std::string, double> phase_seconds;  // wall seconds per phase
  double wall_seconds = 0;
  double km2_per_hour = 0;
  int64_t cells = 0, valid_cells = 0, filled_cells = 0;
  nlohmann::json accuracy;  // against options.truth (null without)
  nlohmann::json json;      // report.json
};

// Runs everything and writes DIR/dsm.tif, count.tif, ortho.tif, pairs.json, rpc/ (corrected
// RPCs and orientation.json), report.html (stages/report), then report.json, the last file (and
// pairs/ with keep_pair_dsms).
core::Result<RunResult> RunMultiView(const RunOptions& options,
                                     const tiling::EngineOptions& engine);

}  // namespace sat2dsm::stages::multiview

// The per-pair DSM: one stereo pair (two images with RPCs) to a DSM on a UTM grid, tile by tile
// through the tiling engine. Per output tile: ground box over the scene height range -> local
// epipolar rectification under the pair plan (that of the fixed ground block holding the tile
// centre, so tiles of a block share their epipolar pixels) -> bicubic resampling of both views
// (image windows read through the engine's block cache) -> coarse-to-fine SGM with its halo ->
// triangulation of every valid disparity -> per-cell median of the 3D points -> small hole fill (a
// grid stage). Resampling, matching and triangulation are separate steps of the branch stage,
// hence separate nodes of the engine's graph (PairDsmStage).
//
// API for other stages (e.g. registration to a reference DSM, fusion):
//   DsmOptions o; o.image1 = ...; o.image2 = ...; o.out = "dsm.tif";
//   core::Result<DsmRun> r = RunDsm(o, tiling::EngineOptions{});  // COG + <stem>.report.json
// or, to run the same pipeline into memory / through another sink:
//   core::Result<DsmSetup> s = PrepareDsm(o, engine_options);
//   s->engine->Run(s->pipeline(), s->plan.grid, sink);
#pragma once

#include <Eigen/Core>
#include <array>
#include <atomic>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"
#include "stages/epipolar/rectify.h"
#include "stages/sgm/sgm.h"
#include "tiling/engine.h"
#include "tiling/footprint.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::dsm {

// Ground metres per image pixel at (lon, lat, h): the square root of the area one pixel covers.
double GsdAt(const core::RpcCamera& cam, double lon, double lat, double h);
// The border of image window `extent` (16 samples per edge) localised at height h (metres), as
// lon/lat degrees; points that do not converge are left out.
std::vector<Eigen::Vector2d> ImageFootprint(const core::RpcCamera& cam, const core::Window& extent,
                                            double h);

struct DsmOptions {
  std::string image1, image2;  // the pair; image 1 is the left (reference) view
  int band = 1;                // 1-based band of both images, or 0: their luminance
  std::string out;             // output COG (Float32, heights above the ellipsoid, NaN = no data)
  std::string report;          // run report JSON; empty = <out stem>.report.json
  // Folder with <image stem>.RPB per image (what `sat2dsm orient --out DIR` writes): the
  // corrected RPCs are used instead of the images' own. Empty = the images' own RPCs.
  std::string orientation;
  double resolution = 0;  // metres per output cell; 0 = the pair's mean GSD at the scene centre
  // Output extent in metres in `epsg`; unset = the bounding box of the pair's common footprint
  // (at the middle height), in the UTM zone of its centre.
  std::optional<std::array<double, 4>> aoi;  // xmin, ymin, xmax, ymax
  int epsg = 0;
  // Heights the surface may take, metres above the ellipsoid; unset = the intersection of the
  // two RPCs' validity ranges (height offset +- height scale).
  std::optional<std::array<double, 2>> height_range;
  double min_intersection_deg = 5;  // pairs meeting at a smaller angle are refused (degrees)
  // Holes of the rasterised DSM are filled where valid cells lie on both sides along a row,
  // column or diagonal within this many cells (linear interpolation, lowest of the directions:
  // holes are mostly occluded ground). 0 disables the fill.
  int fill_radius = 3;
  // A direction whose two sides differ by more than this (metres) crosses a step (a wall with
  // the occluded or removed strip beside it, a tree no pair matched): it gives the hole no
  // value, and a hole every direction of which crosses a step stays empty. 0 interpolates
  // across steps too.
  double fill_step_m = 0;
  // Foreground fattening at walls (discontinuity.h): disparities within `edge_band_px` epipolar
  // pixels of a step down by more than `edge_step_m` metres are removed before triangulation
  // (their cells then come from the lower neighbour through the hole fill). 0 disables it.
  int edge_band_px = 0;
  double edge_step_m = 2.0;
  int edge_max_gap_px = 16;             // longest occluded run between the sides, epipolar pixels
  bool edge_occluded_side_only = true;  // only the side facing the right view's occlusions
  // Walls (discontinuity.h RemoveSteepDisparities): disparities whose local slope over
  // +-`wall_radius_px` epipolar pixels exceeds `wall_slope_m` metres of height per epipolar
  // pixel are not triangulated. 0 disables it.
  double wall_slope_m = 0;
  int wall_radius_px = 2;
  // Disparities whose SGM confidence (peak ratio, 0..1, sgm.h MatchTile) is below this are not
  // triangulated. 0 keeps every disparity that passed the matcher's checks.
  double min_confidence = 0;
  // With `confidence_radius_px` > 0 the threshold applies only within that many epipolar pixels
  // of a disparity step of more than `edge_step_m` metres (discontinuity.h RemoveUnconfident).
  int confidence_radius_px = 0;
  // Guided weighted median of the disparities (discontinuity.h GuidedMedian): radius in
  // epipolar pixels (0 disables it) and the grey-level scale of the weights (stretched 0..255).
  int guided_radius = 0;
  double guided_sigma_grey = 8;
  // Cell value: the median of the cell's points, or, when they spread over more than
  // `cell_spread_m` metres (a wall or a roof edge), their `cell_upper_quantile`. 0 = median always.
  double cell_spread_m = 2;
  // Ramps (discontinuity.h RemoveRamps): radius in epipolar pixels (0 disables), the step in
  // metres (edge_step_m) and the tolerance in disparity pixels.
  int ramp_radius_px = 0;
  double ramp_tolerance_px = 1.0;
  // Visibility: a point lying more than this many metres below the tile's first (median) DSM
  // somewhere along its line of sight to either satellite cannot have been seen (e.g. a wall
  // pixel matched at the ground's disparity lands inside the building, under the roof) and is
  // dropped before the final rasterisation (lines of sight followed up to 25 m above the point:
  // the stage's rasterisation halo). 0 disables the test.
  double visibility_tolerance_m = 1;
  // The occluding surface of the visibility test: per cell, the `visibility_quantile` of its
  // points (0 = the cell rule above, i.e. the first DSM; e.g. 0.75 = the upper quartile, an upper
  // envelope that a roof margin keeps even when wall points pulled its median down), then the
  // maximum over the (2 `visibility_dilate_cells` + 1)^2 square around the cell. The test runs
  // `visibility_passes` times, each against the surface of the points the previous pass kept (the
  // stage's context grows with the passes).
  double visibility_quantile = 0;
  int visibility_dilate_cells = 0;
  int visibility_passes = 1;
  double cell_upper_quantile = 0.75;
  // Side of the fixed ground blocks, metres: all tiles whose centre lies in one block share the
  // block's local affine rectification (the RPC affine approximation stays well below 0.1 px of
  // row error over a few hundred metres), so the result barely depends on the tile size.
  double rectification_block_m = 512;
  // Disparities are triangulated exactly (two-ray Gauss-Newton on the RPCs, per pixel) or, by
  // default, interpolated trilinearly from exact triangulations on a (u, v, d) lattice of
  // `lattice_step_px` x `lattice_step_px` x `lattice_step_d` (validated in the tests to < 1 cm).
  bool exact_triangulation = false;
  int lattice_step_px = 32;  // epipolar pixels
  int lattice_step_d = 8;    // disparity pixels
  // Optional reference surface (LiDAR, truth, a peer's DSM): when set, the written DSM is
  // evaluated against it (stages/evaluation: least-squares 3D shift, then the accuracy figures)
  // and the figures go into the report under "reference".
  std::string reference;
  // Matcher settings; dmin/dmax are replaced by the pair plan's range.
  sgm::SgmOptions sgm;

  core::Status Validate() const;
};

// The once-per-pair decisions (planning pass, before tiling).
struct DsmPlan {
  tiling::OutputGrid grid;
  std::optional<core::RpcCamera> camera1, camera2;  // always set by PlanDsm
  core::Window extent1, extent2;                    // image pixels
  std::string name1, name2;                         // image stems, for messages
  std::string rpc_source1, rpc_source2;
  double h_min = 0, h_max = 0;  // metres above the ellipsoid
  double gsd1 = 0, gsd2 = 0;    // metres per image pixel at the scene centre
  epipolar::PairPlan pair;
  // Scene-wide linear grey stretch (both images, joint 0.5 / 99.5 percentiles): value' =
  // (value - stretch_lo) * stretch_gain, about 0..255 (SGM's P2 gradient scale assumes this).
  double stretch_lo = 0, stretch_gain = 1;
  sgm::SgmOptions sgm;  // with the plan's dmin / dmax

  nlohmann::json ToJson() const;
};

// Builds the plan: cameras (LoadRpcCamera with the orientation folder), heights, grid, pair plan,
// stretch. Errors: pair without overlap, intersection angle too small (the angle is given),
// missing corrected RPC (the file is named), ...
core::Result<DsmPlan> PlanDsm(const DsmOptions& options);

// CPU seconds per step summed over threads (the engine only times the whole stage).
struct StepSeconds {
  double rectify = 0, resample = 0, match = 0, triangulate = 0, rasterize = 0;
  nlohmann::json ToJson() const;
};

// The branch stage: sources `source1` / `source2` are the two images registered with the engine.
// It runs in three steps, each its own node of the engine's graph (tiling::SourceStage::Step),
// per rectification-block piece of the window:
//   0 "resample":    tile geometry (rectification, the footprints below), both views on their
//                    epipolar windows (epipolar::ResampleEpipolar), stretch and validity masks;
//   1 "match":       coarse-to-fine SGM (sgm::MatchTile) over the disparity window, the
//                    disparity filters (discontinuity.h);
//   2 "triangulate": valid disparities -> ground points (lattice or exact), the visibility
//                    test and the per-cell rasterisation into the output window.
// The footprints: TileGeometry::image1 / image2 (what resampling reads), sgm (the epipolar
// windows matching reads), left_out (the left pixels triangulation needs).
class PairDsmStage : public tiling::SourceStage {
 public:
  PairDsmStage(DsmPlan plan, const DsmOptions& options, int source1, int source2);
  std::string name() const override { return "pair_dsm"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;
  size_t ScratchBytes(const core::Window& out) const override;
  size_t ThreadScratchBytes(const core::Window& out) const override;
  // The SGM context of the thread that owns `scratch`, shared by all pair stages.
  static sgm::SgmContext& MatcherScratch(tiling::Scratch& scratch);
  static constexpr int kSteps = 3;
  int steps() const override { return kSteps; }
  std::string step_name(int k) const override;
  void Step(int k, tiling::StepData& data, tiling::Scratch& scratch) const override;

  const DsmPlan& plan() const { return plan_; }
  StepSeconds step_seconds() const;

  // The tile geometry of an output window (pure), widened by the visibility test's margin. `seen`
  // is false when no ground point of the window is seen by both views (the window is then all NaN).
  struct TileGeometry {
    bool seen = false;
    epipolar::Rectification rect;  // shifted so that the SGM footprint never leaves the grid
    core::Window left_out;         // left epipolar pixels whose points can fall in the window
    sgm::SgmFootprint sgm;         // epipolar windows SGM reads (left: left_out + halo)
    tiling::SourceRequest image1, image2;
  };
  TileGeometry Geometry(const core::Window& out) const;
  // `out` cut along the rectification blocks (DsmOptions::rectification_block_m): each piece is
  // processed with its own block's rectification. One piece when `out` lies in one block.
  std::vector<core::Window> BlockPieces(const core::Window& out) const;

 private:
  struct Piece;  // one rectification block's part of a window through the steps
  struct Work;   // the pieces of a window (the steps' state)
  // Ground points: grid CRS x, y (metres) and heights (metres), per-thread scratch.
  struct Points {
    std::vector<double>&x, &y, &h;
  };
  TileGeometry GeometryWith(const core::Window& out, const tiling::CrsTransform& lonlat) const;
  // The geometry of each piece of `out` seen by both views (the memory plan's figures).
  std::vector<TileGeometry> SeenPieces(const core::Window& out) const;
  // The steps for one piece.
  void Resample(std::span<const core::Raster<float>> inputs, Piece& p,
                tiling::Scratch& scratch) const;
  void Match(Piece& p, tiling::Scratch& scratch) const;
  void Triangulate(const Piece& p, core::Raster<float>& out, tiling::Scratch& scratch) const;
  // Epipolar pixels of context the disparity filters need around the left window.
  int64_t DisparityContext() const;
  void FilterDisparities(core::Raster<float>& disp, const core::Raster<float>& conf,
                         const core::Raster<float>& left) const;
  // Whether disparity d of left pixel (u, v) is triangulated: both pixels came from the images.
  static bool ValidMatch(const Piece& p, int64_t u, int64_t v, float d);
  void TriangulateExact(const Piece& p, Points& pts) const;  // lon/lat (degrees), h
  void TriangulateLattice(const Piece& p, const tiling::CrsTransform& to_grid,
                          tiling::Scratch& scratch, Points& pts) const;  // grid x, y, h
  // The points' cells over out's window plus the visibility margin, the visibility test, the
  // cell rule into `out`.
  void Rasterize(const Points& pts, core::Raster<float>& out) const;
  // The visibility test (DsmOptions::visibility_*) on `cells` (indices in `w`, the tile `tw`
  // plus its margin; `at` their cell-relative positions): drops the hidden points.
  void DropHidden(const core::Window& tw, const core::Window& w,
                  const std::vector<Eigen::Vector2d>& at,
                  std::vector<std::pair<int64_t, float>>& cells) const;
  // The occluding surface of one visibility pass from the kept points, over `w`.
  void OccludingSurface(const core::Window& w, std::vector<std::pair<int64_t, float>> kept,
                        std::vector<float>& surface) const;

  DsmPlan plan_;
  DsmOptions options_;  // the run's settings (options_.sgm: use plan_.sgm, which has the range)
  // Horizontal motion along each view's line of sight toward the satellite, output-grid pixels
  // (columns, rows) per metre of height, at the scene centre.
  Eigen::Vector2d toward_sat_[2];
  int64_t vis_margin_ = 0;  // output cells of context the visibility test needs
  // options_.edge_step_m in disparity pixels at the smaller |disparity per metre| over the scene:
  // the step threshold of the disparity filters (confidence near steps, ramps, fattening band).
  float edge_step_px_ = 0;
  int source1_, source2_;
  epipolar::View view1_, view2_;
  mutable std::atomic<int64_t> ns_[5] = {};  // CPU ns per step (see StepSeconds)
  // Footprints run in the engine's single-threaded planning pass; Process uses per-thread copies.
  mutable std::mutex plan_mutex_;
  std::unique_ptr<tiling::CrsTransform> plan_lonlat_;
};

// The cell rule of the rasterisation: `cells` holds (cell index, point height) pairs (sorted
// here); every cell index gets the median of its heights, or their `upper_quantile` when they
// spread over more than `spread_m` metres (0 = median always), written to out[cell index].
void RasterizeCells(std::vector<std::pair<int64_t, float>>& cells, double spread_m,
                    double upper_quantile, float* out);

// The hole fill (see DsmOptions::fill_radius, fill_step_m) over out's window. A hole is a cell
// where `decide` is NaN; its sides along a row, column or diagonal are the nearest cells within
// `radius` where `decide` is finite, a direction whose sides' `decide` heights differ by more
// than `step_m` (> 0) is skipped, and the hole takes the lowest of the remaining directions'
// linear interpolations of `values` at the sides (NaN when none remains). Every other cell takes
// `values`. Cells outside a raster's window are NaN; `values` must be finite where `decide` is.
// `decide` == `values` is the plain fill; the fusion node decides on the per-cell median surface
// and interpolates its fused heights.
void FillHoles(const core::Raster<float>& values, const core::Raster<float>& decide, int radius,
               double step_m, core::Raster<float>& out);

// Fills small holes (see DsmOptions::fill_radius); a grid stage, so the tile halo follows.
class HoleFillStage : public tiling::GridStage {
 public:
  // `step_m`: see DsmOptions::fill_step_m (0 = interpolate across steps; otherwise steps are
  // not bridged).
  HoleFillStage(int radius, core::Window grid, double step_m = 0)
      : radius_(radius), grid_(grid), step_m_(step_m) {}
  std::string name() const override { return "hole_fill"; }
  tiling::SourceRequest Footprint(const core::Window& out) const override;
  void Process(const core::Raster<float>& input, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;

 private:
  int radius_;
  core::Window grid_;
  double step_m_;
};

struct DsmSetup {
  DsmPlan plan;
  std::unique_ptr<tiling::Engine> engine;
  std::unique_ptr<PairDsmStage> stage;
  std::unique_ptr<HoleFillStage> fill;  // null when fill_radius == 0
  tiling::Pipeline pipeline() const;
};
core::Result<DsmSetup> PrepareDsm(const DsmOptions& options, const tiling::EngineOptions& engine);

struct DsmRun {
  tiling::RunReport report;
  DsmPlan plan;
  StepSeconds steps;
  int64_t valid_cells = 0, cells = 0;  // of the written DSM
  nlohmann::json json;                 // what was written to the report file
  nlohmann::json reference;            // evaluation::ToJson against DsmOptions::reference, or null
};
// Everything `sat2dsm dsm` does: plan, engine run to the COG, report JSON.
core::Result<DsmRun> RunDsm(const DsmOptions& options, const tiling::EngineOptions& engine);

}  // namespace sat2dsm::stages::dsm

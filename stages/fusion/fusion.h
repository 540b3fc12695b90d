// Multi-pair DSM fusion (the seed paper's step 4): the per-cell median of several per-pair DSMs
// that share one grid, or the paper's adaptive median (eqs. 2-3, guided by an orthophoto on that
// grid), tile by tile through the tiling engine, so memory stays within the engine's budget
// whatever the grid size. The median discards the pair-dependent matching bias that any single
// viewing geometry leaves (issue 7).
//
//   FusionOptions o; o.inputs = {"pair_12.tif", "pair_23.tif", "pair_13.tif"}; o.out = "fused.tif";
//   core::Result<FusionRun> r = RunFusion(o, tiling::EngineOptions{});  // COG + <stem>.report.json
#pragma once

#include <atomic>
#include <cstdint>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "core/status.h"
#include "stages/fusion/adaptive_median.h"
#include "tiling/engine.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::fusion {

enum class FusionMethod {
  kMedian,    // per cell, the median of the inputs' values
  kAdaptive,  // the median over the guide-similar cells of a window (AdaptiveMedian)
};

struct FusionOptions {
  // Per-pair DSM GeoTIFFs (Float32 or any GDAL raster type), band 1; NaN and the band's nodata
  // value are "no value". All on ONE grid: same size, geotransform (to 1e-9 relative) and CRS.
  std::vector<std::string> inputs;
  std::string out;     // output COG (Float32 heights, NaN = no data)
  std::string report;  // run report JSON; empty = <out stem>.report.json
  // A cell is written only where at least this many inputs have a value (1 .. inputs.size()).
  int min_count = 1;
  FusionMethod method = FusionMethod::kMedian;
  // kAdaptive: the guide raster, all its bands (e.g. `sat2dsm ortho` of one view on a DSM of this
  // grid), on the DSMs' grid. Its joint 0.5 / 99.5 percentiles are mapped to 0 .. 255 before
  // eq. 2, so `adaptive.sigma_c` means the same for 8-bit, 11-bit and float guides.
  std::string guide;
  AdaptiveMedianOptions adaptive;  // kAdaptive only; its min_count is ignored (min_count above)

  core::Status Validate() const;
};

// Median of the values in `v` (reordered in place; none may be NaN): the middle value for an odd
// count, the mean of the two middle values (computed in double) for an even one; NaN when empty.
// `hint` (optional): a value expected near the median (e.g. the neighbouring cell's), used as the
// first pivot of the selection; it changes the speed only, never the result.
float MedianOf(std::span<float> v, float hint = std::numeric_limits<float>::quiet_NaN());

// Per-cell tallies of a fusion run, added to by every tile (thread-safe). Each output cell is
// counted once: the stage's window is the tile's core (no halo, no grid stages after it).
class FusionCounts {
 public:
  explicit FusionCounts(size_t inputs);
  // histogram[k]: cells where exactly k inputs had a value (k = 0 .. inputs).
  std::vector<int64_t> histogram() const;
  std::vector<int64_t> input_valid_cells() const;  // per input, cells with a value
  int64_t valid_cells() const;                     // cells written with a value
  // Adds one tile's tallies (histogram of size inputs + 1, per-input counts, valid cells).
  void Add(std::span<const int64_t> histogram, std::span<const int64_t> input_valid, int64_t valid);

 private:
  std::vector<std::atomic<int64_t>> histogram_, input_valid_;
  std::atomic<int64_t> valid_{0};
};

// The stage: one source per input DSM, all on the output grid, so the footprint of an output
// window is that same window in every input (clipped to the grid; no halo: the median is per
// cell). Per cell, the median of the inputs' finite values (MedianOf); NaN where fewer than
// `min_count` inputs have one.
class MedianFusionStage : public tiling::SourceStage {
 public:
  // `sources`: engine source ids of the inputs, in input order; `extent`: the common grid's full
  // window; `counts` (may be null) receives the per-tile tallies and must outlive the runs.
  MedianFusionStage(std::vector<int> sources, core::Window extent, int min_count,
                    FusionCounts* counts = nullptr);

  std::string name() const override { return "fusion"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;

 private:
  std::vector<int> sources_;
  core::Window extent_;
  int min_count_;
  FusionCounts* counts_;
};

// The adaptive median stage: sources are the K input DSMs then the guide's C bands, all on the
// output grid; the footprint of an output window is that window grown by the radius (the engine
// derives the tile halo from it), clipped to the grid. Per cell, AdaptiveMedian with
// `options.sigma_c` already in the guide's own units.
class AdaptiveFusionStage : public tiling::SourceStage {
 public:
  AdaptiveFusionStage(std::vector<int> layers, std::vector<int> guide, core::Window extent,
                      AdaptiveMedianOptions options, FusionCounts* counts = nullptr);

  std::string name() const override { return "fusion"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;
  size_t ScratchBytes(const core::Window& out) const override;  // the kernel's + the counts

 private:
  std::vector<int> layers_, guide_;
  core::Window extent_;
  AdaptiveMedianOptions options_;
  FusionCounts* counts_;
};

// Opens and checks the inputs (one grid, a CRS each) and builds the engine and the stage; shared
// by RunFusion and the tests, which run the same pipeline into memory. Nothing is written.
struct FusionSetup {
  std::unique_ptr<tiling::Engine> engine;
  std::unique_ptr<FusionCounts> counts;
  std::unique_ptr<tiling::SourceStage> stage;  // MedianFusionStage or AdaptiveFusionStage
  tiling::OutputGrid grid;                     // the inputs' common grid
  // kAdaptive: the guide's robust range (joint 0.5 / 99.5 percentiles, guide units) and the
  // sigma_c handed to the kernel, sigma_c * (hi - lo) / 255 in guide units.
  double guide_lo = 0, guide_hi = 0, guide_sigma_c = 0;
  int guide_bands = 0;
  tiling::Pipeline pipeline() const;
};
core::Result<FusionSetup> PrepareFusion(const FusionOptions& options,
                                        const tiling::EngineOptions& engine);

struct FusionRun {
  tiling::RunReport report;
  int64_t cells = 0, valid_cells = 0;      // of the written DSM
  std::vector<int64_t> input_valid_cells;  // per input, in input order
  std::vector<int64_t> count_histogram;    // [k]: cells where exactly k inputs had a value
  nlohmann::json json;                     // what was written to the report file
};
// Everything `sat2dsm fuse` does: checks, engine run to the COG, report JSON.
core::Result<FusionRun> RunFusion(const FusionOptions& options,
                                  const tiling::EngineOptions& engine);

}  // namespace sat2dsm::stages::fusion

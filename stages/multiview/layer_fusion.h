// The fusion node of the multi-view graph: per tile, the K per-pair height layers (one branch per
// pair) become one DSM, by the per-cell median or the seed's adaptive median (eqs. 2-3), whose
// guide is the orthophoto intensity of one view made on the tile from the first (median) surface.
// A second output layer counts the pairs with a height at each cell.
#pragma once

#include <memory>
#include <mutex>
#include <string>

#include "core/rpc.h"
#include "stages/fusion/adaptive_median.h"
#include "stages/fusion/fusion.h"
#include "tiling/footprint.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::stages::multiview {

// The view whose intensity guides the adaptive median (the most nadir used view).
struct GuideView {
  core::RpcCamera camera;
  int source = 0;         // engine source id of its image
  core::Window extent;    // its pixels
  double stretch_lo = 0;  // intensity' = (value - stretch_lo) * stretch_gain, about 0..255
  double stretch_gain = 1;
  std::string name;
};

class LayerFusionStage : public tiling::FusionStage {
 public:
  // `h_min`, `h_max`: the scene's height range (metres; the guide's footprint).
  LayerFusionStage(fusion::FusionMethod method, fusion::AdaptiveMedianOptions options,
                   tiling::OutputGrid grid, GuideView guide, double h_min, double h_max);
  std::string name() const override { return "fusion"; }
  tiling::SourceRequest BranchFootprint(const core::Window& out) const override;
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  int extra_layers() const override { return 1; }
  void Process(std::span<const core::Raster<float>> branches,
               std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               std::span<core::Raster<float>> extra, tiling::Scratch& scratch) const override;

 private:
  int64_t radius() const {
    return method_ == fusion::FusionMethod::kAdaptive ? options_.radius : 0;
  }
  // The guide over `window` (grid cells) from the median surface `first` (covering it).
  void Guide(const core::Raster<float>& first, const core::Raster<float>& image,
             core::Raster<float>& guide, tiling::Scratch& scratch) const;

  fusion::FusionMethod method_;
  fusion::AdaptiveMedianOptions options_;
  tiling::OutputGrid grid_;
  GuideView guide_;
  double h_min_, h_max_;
  mutable std::mutex plan_mutex_;  // footprints run in the engine's single-threaded planning
  std::unique_ptr<tiling::CrsTransform> plan_lonlat_;
};

// A branch that reads one height layer already on the output grid (engine source `source`, e.g. a
// pair DSM written by a LayerStackStage pass): the output window itself, NaN outside `extent`.
class LayerSourceStage : public tiling::SourceStage {
 public:
  LayerSourceStage(int source, core::Window extent) : source_(source), extent_(extent) {}
  std::string name() const override { return "layer"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override;
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch& scratch) const override;

 private:
  int source_;
  core::Window extent_;
};

}  // namespace sat2dsm::stages::multiview

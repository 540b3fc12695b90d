// The fusion node of the multi-view graph: per tile, the K per-pair height layers (one branch per
// pair) become one DSM, by the per-cell median or the seed's adaptive median (eqs. 2-3), whose
// guide is the orthophoto intensity of one view made on the tile from the first (median) surface.
// A second output layer counts the pairs with a height at each cell. Where the surface is (which
// raised cells lack confirmation, which holes the fill closes and across which steps not) is
// decided on the first surface for both methods (SurfaceRules), the heights come from the fusion;
// so the adaptive median changes the heights of the median's cells, never which cells have one.
#pragma once

#include <algorithm>
#include <cmath>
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
  // The guide is smoothed by a Gaussian of this sigma (cells; 0 = off) before eq. 2, so that
  // the image's texture and noise within one surface do not split the adaptive window.
  double smooth_sigma = 0;
  int smooth_radius() const {
    return smooth_sigma > 0 ? static_cast<int>(std::ceil(2 * smooth_sigma)) : 0;
  }
};

// The node's rules on the per-cell median surface of the layers, around the fusion proper.
struct SurfaceRules {
  int fill_radius = 0;     // the hole fill (dsm::FillHoles; cells, 0 = none)
  double fill_step_m = 0;  // its step test (metres, 0 = across steps too)
  // Unconfirmed raised cells (0 = off): a cell whose median height stands more than this
  // (metres) above the lowest median height within `raised_radius` cells needs at least
  // `raised_min_count` heights (at most K, the layers: a single pair is not asked to confirm
  // itself); with fewer it is no data, neither filled nor a fill side, and its
  // heights are left out of every adaptive window. Such cells are mostly the ground strip beside
  // a wall onto which one pair spread the roof (the occluded or shadowed side it cannot match).
  double raised_step_m = 0;
  int raised_radius = 2;
  int raised_min_count = 2;
  // The step guard of the adaptive median (0 = off): where the first surface spans more than
  // this (metres) within `step_guard_radius` cells, the cell takes its own heights' median (AW =
  // {x0}). The guide cannot always tell a roof from the ground beside it (similar grey levels,
  // shadow); the heights can, and there the window would mix the two sides.
  double step_guard_m = 0;
  int step_guard_radius = 2;
};

class LayerFusionStage : public tiling::FusionStage {
 public:
  // `h_min`, `h_max`: the scene's height range (metres; the guide's footprint).
  LayerFusionStage(fusion::FusionMethod method, fusion::AdaptiveMedianOptions options,
                   tiling::OutputGrid grid, GuideView guide, double h_min, double h_max,
                   SurfaceRules rules);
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
  // The branch halo: the first surface is exact where the rules read it (the fill's reach, the
  // raised cells' and the step guard's windows) and the layers where the adaptive window does.
  int64_t halo() const {
    const int64_t guard = method_ == fusion::FusionMethod::kAdaptive && rules_.step_guard_m > 0
                              ? rules_.step_guard_radius
                              : 0;
    const int64_t window = radius() > 0 ? radius() + guide_.smooth_radius() : 0;
    return rules_.fill_radius + (rules_.raised_step_m > 0 ? rules_.raised_radius : 0) +
           std::max(window, guard);
  }
  // The fused heights over fused's window (the output window grown by the fill radius).
  void Fuse(std::span<const core::Raster<float>> branches, const core::Raster<float>& first,
            std::span<const core::Raster<float>> inputs, core::Raster<float>& fused,
            tiling::Scratch& scratch) const;
  // The guide over `window` (grid cells) from the median surface `first` (covering it).
  void Guide(const core::Raster<float>& first, const core::Raster<float>& image,
             core::Raster<float>& guide, tiling::Scratch& scratch) const;

  fusion::FusionMethod method_;
  fusion::AdaptiveMedianOptions options_;
  tiling::OutputGrid grid_;
  GuideView guide_;
  double h_min_, h_max_;
  SurfaceRules rules_;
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

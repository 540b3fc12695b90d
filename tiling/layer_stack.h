// The fusion node that fuses nothing: branch b of a tile becomes output layer b (the main output
// is branch 0, extra layer b - 1 branch b), so one pass writes several layers on the grid (the
// bands of an orthophoto, every pair's height layer of a study). Every branch computes exactly
// the output window: no halo.
#pragma once

#include <span>
#include <string>

#include "tiling/stage.h"

namespace sat2dsm::tiling {

class LayerStack : public FusionStage {
 public:
  explicit LayerStack(int layers, std::string name = "stack")
      : layers_(layers), name_(std::move(name)) {}
  std::string name() const override { return name_; }
  SourceRequest BranchFootprint(const core::Window& out) const override { return {0, out, 0, {}}; }
  int extra_layers() const override { return layers_ - 1; }
  void Process(std::span<const core::Raster<float>> branches, std::span<const core::Raster<float>>,
               core::Raster<float>& out, std::span<core::Raster<float>> extra,
               Scratch&) const override {
    out = branches[0];
    for (size_t k = 1; k < branches.size(); ++k) extra[k - 1] = branches[k];
  }

 private:
  int layers_;
  std::string name_;
};

}  // namespace sat2dsm::tiling

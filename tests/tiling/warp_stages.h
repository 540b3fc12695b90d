// Synthetic stages for the engine tests: an affine bilinear warp of one source (a "view") and a
// box-sum grid filter, both with exact footprints, so tiled and untiled runs can be compared bit
// for bit.
#pragma once

#include <array>
#include <cmath>
#include <limits>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "tiling/footprint.h"
#include "tiling/stage.h"
#include "tiling/tile_grid.h"

namespace sat2dsm::tiling::testing_stages {

// Output pixel centre (x+0.5, y+0.5) reads source `source` at an affine position, bilinear.
// Throws for the output window containing `fail_at` (the error test).
class AffineWarp : public SourceStage {
 public:
  AffineWarp(std::string name, int source, core::Window extent, std::array<double, 6> a,
             std::optional<std::pair<int64_t, int64_t>> fail_at = std::nullopt)
      : name_(std::move(name)), source_(source), extent_(extent), a_(a), fail_at_(fail_at) {}
  std::string name() const override { return name_; }
  void Map(double x, double y, double& c, double& r) const {
    c = a_[0] * x + a_[1] * y + a_[2];
    r = a_[3] * x + a_[4] * y + a_[5];
  }
  std::vector<SourceRequest> Footprint(const core::Window& out) const override {
    std::vector<double> cs, rs;
    for (double x : {out.x0 + 0.5, out.x1() - 0.5})
      for (double y : {out.y0 + 0.5, out.y1() - 0.5}) {
        double c, r;
        Map(x, y, c, r);
        cs.push_back(c);
        rs.push_back(r);
      }
    SourceRequest req;
    req.source = source_;
    req.core = BoundingWindow(cs, rs);
    req.halo = 1;  // bilinear
    req.bounds = extent_;
    return {req};
  }
  void Process(std::span<const core::Raster<float>> in, core::Raster<float>& out,
               Scratch&) const override {
    if (fail_at_ && out.window().Contains(fail_at_->first, fail_at_->second))
      throw core::Error("synthetic failure");
    const core::Raster<float>& img = in[0];
    const core::Window& iw = img.window();
    auto at = [&](int64_t x, int64_t y) {
      return iw.Contains(x, y) ? img(x - iw.x0, y - iw.y0)
                               : std::numeric_limits<float>::quiet_NaN();
    };
    for (int64_t y = 0; y < out.height(); ++y)
      for (int64_t x = 0; x < out.width(); ++x) {
        double c, r;
        Map(out.window().x0 + x + 0.5, out.window().y0 + y + 0.5, c, r);
        const double u = c - 0.5, v = r - 0.5;
        const int64_t x0 = static_cast<int64_t>(std::floor(u)),
                      y0 = static_cast<int64_t>(std::floor(v));
        const double ax = u - x0, ay = v - y0;
        out(x, y) = static_cast<float>((1 - ay) * ((1 - ax) * at(x0, y0) + ax * at(x0 + 1, y0)) +
                                       ay * ((1 - ax) * at(x0, y0 + 1) + ax * at(x0 + 1, y0 + 1)));
      }
  }

 private:
  std::string name_;
  int source_;
  core::Window extent_;
  std::array<double, 6> a_;
  std::optional<std::pair<int64_t, int64_t>> fail_at_;
};

// Sum over a (2r+1)^2 box (NaN propagates): gives the tiles a grid halo of r.
class BoxSum : public GridStage {
 public:
  explicit BoxSum(int64_t r) : r_(r) {}
  std::string name() const override { return "box"; }
  SourceRequest Footprint(const core::Window& out) const override { return {0, out, r_, {}}; }
  void Process(const core::Raster<float>& in, core::Raster<float>& out, Scratch&) const override {
    const core::Window& iw = in.window();
    for (int64_t y = 0; y < out.height(); ++y)
      for (int64_t x = 0; x < out.width(); ++x) {
        double s = 0;
        for (int64_t dy = -r_; dy <= r_; ++dy)
          for (int64_t dx = -r_; dx <= r_; ++dx) {
            const int64_t ix = out.window().x0 + x + dx, iy = out.window().y0 + y + dy;
            s += iw.Contains(ix, iy) ? in(ix - iw.x0, iy - iw.y0)
                                     : std::numeric_limits<float>::quiet_NaN();
          }
        out(x, y) = static_cast<float>(s);
      }
  }

 private:
  int64_t r_;
};

// The 333 x 270 output grid of the engine tests (1 m, UTM 31N): not a multiple of any tile size.
inline OutputGrid TestGrid() {
  OutputGrid g;
  g.transform = core::GeoTransform::NorthUp(500000, 4800000, 1.0);
  g.width = 333;
  g.height = 270;
  g.epsg = 32631;
  g.wkt = *WktFromEpsg(32631);
  return g;
}

}  // namespace sat2dsm::tiling::testing_stages

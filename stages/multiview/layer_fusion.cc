// The fusion node of the multi-view graph.
#include "stages/multiview/layer_fusion.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "stages/fusion/fusion.h"
#include "stages/ortho/ortho.h"

namespace sat2dsm::stages::multiview {

namespace {
constexpr float kNanF = std::numeric_limits<float>::quiet_NaN();
}  // namespace

LayerFusionStage::LayerFusionStage(fusion::FusionMethod method,
                                   fusion::AdaptiveMedianOptions options, tiling::OutputGrid grid,
                                   GuideView guide, double h_min, double h_max)
    : method_(method),
      options_(options),
      grid_(std::move(grid)),
      guide_(std::move(guide)),
      h_min_(h_min),
      h_max_(h_max),
      plan_lonlat_(std::make_unique<tiling::CrsTransform>(grid_.wkt)) {}

tiling::SourceRequest LayerFusionStage::BranchFootprint(const core::Window& out) const {
  return {0, out, radius(), grid_.full_window()};
}

std::vector<tiling::SourceRequest> LayerFusionStage::Footprint(const core::Window& out) const {
  if (method_ != fusion::FusionMethod::kAdaptive) return {};
  // The guide is needed over the whole adaptive window of every output cell.
  const core::Window w = out.Expanded(radius()).Intersect(grid_.full_window());
  std::lock_guard<std::mutex> lock(plan_mutex_);
  return {tiling::RpcFootprint(guide_.camera, grid_, *plan_lonlat_, w, h_min_, h_max_,
                               ortho::KernelRadius(ortho::Resampling::kBilinear), guide_.extent,
                               guide_.source)};
}

void LayerFusionStage::Guide(const core::Raster<float>& first, const core::Raster<float>& image,
                             core::Raster<float>& guide, tiling::Scratch& scratch) const {
  const tiling::CrsTransform& lonlat = scratch.Object<tiling::CrsTransform>(
      this, [&] { return std::make_unique<tiling::CrsTransform>(grid_.wkt); });
  const core::Window& w = guide.window();
  const size_t n = static_cast<size_t>(w.width);
  std::vector<double>& lon = scratch.Doubles(0);
  std::vector<double>& lat = scratch.Doubles(1);
  std::vector<double>& h = scratch.Doubles(2);
  std::vector<double>& col = scratch.Doubles(3);
  std::vector<double>& row = scratch.Doubles(4);
  for (auto* v : {&lon, &lat, &h, &col, &row}) v->resize(n);
  const core::Window& fw = first.window();
  for (int64_t y = w.y0; y < w.y1(); ++y) {
    for (size_t i = 0; i < n; ++i) {
      const int64_t x = w.x0 + static_cast<int64_t>(i);
      grid_.PixelCentre(x, y, lon[i], lat[i]);
      h[i] = first(x - fw.x0, y - fw.y0);  // NaN stays NaN through the projection
    }
    lonlat.Transform(n, lon.data(), lat.data());
    guide_.camera.Project(lon.data(), lat.data(), h.data(), n, col.data(), row.data());
    float* dst = guide.row(y - w.y0);
    for (size_t i = 0; i < n; ++i) {
      const float v = std::isfinite(col[i]) && std::isfinite(row[i]) && !image.empty()
                          ? ortho::Bilinear(image, guide_.extent, col[i], row[i])
                          : kNanF;
      dst[i] = static_cast<float>((v - guide_.stretch_lo) * guide_.stretch_gain);
    }
  }
}

void LayerFusionStage::Process(std::span<const core::Raster<float>> branches,
                               std::span<const core::Raster<float>> inputs,
                               core::Raster<float>& out, std::span<core::Raster<float>> extra,
                               tiling::Scratch& scratch) const {
  // The first surface: the per-cell median over the whole branch window.
  const core::Window& bw = branches[0].window();
  core::Raster<float> first(bw, kNanF);
  std::vector<float> v;
  for (size_t i = 0; i < first.size(); ++i) {
    v.clear();
    for (const core::Raster<float>& b : branches)
      if (std::isfinite(b.data()[i])) v.push_back(b.data()[i]);
    if (static_cast<int>(v.size()) >= options_.min_count) first.data()[i] = fusion::MedianOf(v);
  }
  core::Raster<float>& count = extra[0];
  const core::Window& w = out.window();
  if (method_ == fusion::FusionMethod::kMedian) {
    for (int64_t y = 0; y < w.height; ++y)
      for (int64_t x = 0; x < w.width; ++x) {
        const int64_t fx = w.x0 - bw.x0 + x, fy = w.y0 - bw.y0 + y;
        out(x, y) = first(fx, fy);
        float c = 0;
        for (const core::Raster<float>& b : branches) c += std::isfinite(b(fx, fy)) ? 1.0f : 0.0f;
        count(x, y) = c;
      }
    return;
  }
  core::Raster<float> guide(bw, kNanF);
  Guide(first, inputs[0], guide, scratch);
  const core::Raster<float> guides[1] = {std::move(guide)};
  fusion::AdaptiveMedian(branches, guides, options_, out, &count, scratch);
}

std::vector<tiling::SourceRequest> LayerSourceStage::Footprint(const core::Window& out) const {
  return {{source_, out.Intersect(extent_), 0, extent_}};
}

void LayerSourceStage::Process(std::span<const core::Raster<float>> inputs,
                               core::Raster<float>& out, tiling::Scratch&) const {
  const core::Raster<float>& r = inputs[0];
  const core::Window& w = out.window();
  for (int64_t y = 0; y < w.height; ++y)
    for (int64_t x = 0; x < w.width; ++x)
      out(x, y) = r.window().Contains(w.x0 + x, w.y0 + y)
                      ? r(w.x0 + x - r.window().x0, w.y0 + y - r.window().y0)
                      : kNanF;
}

}  // namespace sat2dsm::stages::multiview

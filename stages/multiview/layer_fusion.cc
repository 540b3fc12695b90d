// The fusion node of the multi-view graph.
#include "stages/multiview/layer_fusion.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "stages/dsm/dsm.h"
#include "stages/fusion/fusion.h"
#include "stages/ortho/ortho.h"

namespace sat2dsm::stages::multiview {

namespace {
constexpr float kNanF = std::numeric_limits<float>::quiet_NaN();

// Row-major index in `outer` of the cell (x, y) of the window `inner` (inside `outer`).
size_t IndexIn(const core::Window& outer, const core::Window& inner, int64_t x, int64_t y) {
  return static_cast<size_t>((inner.y0 - outer.y0 + y) * outer.width + inner.x0 - outer.x0 + x);
}

// The lowest and highest finite value of `z` within `r` cells of each cell (row-major over z's
// window; +inf / -inf where there is none), separably: along rows, then along columns.
void WindowMinMax(const core::Raster<float>& z, int r, std::vector<float>& lo,
                  std::vector<float>& hi) {
  const int64_t w = z.window().width, h = z.window().height;
  constexpr float kInf = std::numeric_limits<float>::infinity();
  std::vector<float> rlo(z.size()), rhi(z.size());
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      float a = kInf, b = -kInf;
      for (int64_t k = std::max<int64_t>(0, x - r); k <= std::min(w - 1, x + r); ++k) {
        const float v = z(k, y);  // NaN: neither comparison holds
        if (v < a) a = v;
        if (v > b) b = v;
      }
      rlo[static_cast<size_t>(y * w + x)] = a;
      rhi[static_cast<size_t>(y * w + x)] = b;
    }
  lo.assign(z.size(), kInf);
  hi.assign(z.size(), -kInf);
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      const size_t i = static_cast<size_t>(y * w + x);
      for (int64_t k = std::max<int64_t>(0, y - r); k <= std::min(h - 1, y + r); ++k) {
        lo[i] = std::min(lo[i], rlo[static_cast<size_t>(k * w + x)]);
        hi[i] = std::max(hi[i], rhi[static_cast<size_t>(k * w + x)]);
      }
    }
}

// NaN-aware Gaussian of `sigma` cells (radius r) over g, separably: each output cell is the
// weighted mean of the finite cells around it; a NaN cell stays NaN.
void SmoothGuide(core::Raster<float>& g, double sigma, int r) {
  std::vector<double> k(static_cast<size_t>(2 * r + 1));
  for (int d = -r; d <= r; ++d)
    k[static_cast<size_t>(d + r)] = std::exp(-0.5 * d * d / (sigma * sigma));
  const int64_t w = g.window().width, h = g.window().height;
  std::vector<float> tmp(g.size());
  auto pass = [&](const float* src, float* dst, int64_t step_x, int64_t step_y) {
    for (int64_t y = 0; y < h; ++y)
      for (int64_t x = 0; x < w; ++x) {
        const size_t i = static_cast<size_t>(y * w + x);
        if (std::isnan(src[i])) {
          dst[i] = kNanF;
          continue;
        }
        double s = 0, ws = 0;
        for (int d = -r; d <= r; ++d) {
          const int64_t xx = x + d * step_x, yy = y + d * step_y;
          if (xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
          const float v = src[static_cast<size_t>(yy * w + xx)];
          if (std::isnan(v)) continue;
          s += k[static_cast<size_t>(d + r)] * v;
          ws += k[static_cast<size_t>(d + r)];
        }
        dst[i] = static_cast<float>(s / ws);
      }
  };
  pass(g.data(), tmp.data(), 1, 0);
  pass(tmp.data(), g.data(), 0, 1);
}

}  // namespace

LayerFusionStage::LayerFusionStage(fusion::FusionMethod method,
                                   fusion::AdaptiveMedianOptions options, tiling::OutputGrid grid,
                                   GuideView guide, double h_min, double h_max, SurfaceRules rules)
    : method_(method),
      options_(options),
      grid_(std::move(grid)),
      guide_(std::move(guide)),
      h_min_(h_min),
      h_max_(h_max),
      rules_(rules),
      plan_lonlat_(std::make_unique<tiling::CrsTransform>(grid_.wkt)) {}

tiling::SourceRequest LayerFusionStage::BranchFootprint(const core::Window& out) const {
  return {0, out, halo(), grid_.full_window()};
}

std::vector<tiling::SourceRequest> LayerFusionStage::Footprint(const core::Window& out) const {
  if (method_ != fusion::FusionMethod::kAdaptive) return {};
  // The guide is needed over the whole adaptive window of every output cell.
  const core::Window w = out.Expanded(halo()).Intersect(grid_.full_window());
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
  if (guide_.smooth_sigma > 0) SmoothGuide(guide, guide_.smooth_sigma, guide_.smooth_radius());
}

void LayerFusionStage::Fuse(std::span<const core::Raster<float>> branches,
                            const core::Raster<float>& first,
                            std::span<const core::Raster<float>> inputs, core::Raster<float>& fused,
                            tiling::Scratch& scratch) const {
  const core::Window& w = fused.window();
  const core::Window& bw = first.window();
  if (method_ == fusion::FusionMethod::kMedian) {
    for (int64_t y = 0; y < w.height; ++y)
      for (int64_t x = 0; x < w.width; ++x) fused(x, y) = first.data()[IndexIn(bw, w, x, y)];
    return;
  }
  core::Raster<float> guide(bw, kNanF);
  Guide(first, inputs[0], guide, scratch);
  const core::Raster<float> guides[1] = {std::move(guide)};
  fusion::AdaptiveMedian(branches, guides, options_, fused, nullptr, scratch);
  if (rules_.step_guard_m <= 0) return;
  // The step guard: where the first surface spans more than step_guard_m within
  // step_guard_radius cells, the cell's own heights (AW = {x0}, the per-cell median).
  std::vector<float> lo, hi;
  WindowMinMax(first, rules_.step_guard_radius, lo, hi);
  for (int64_t y = 0; y < w.height; ++y)
    for (int64_t x = 0; x < w.width; ++x)
      if (const size_t i = IndexIn(bw, w, x, y); hi[i] - lo[i] > rules_.step_guard_m)
        fused(x, y) = first.data()[i];
}

void LayerFusionStage::Process(std::span<const core::Raster<float>> branches,
                               std::span<const core::Raster<float>> inputs,
                               core::Raster<float>& out, std::span<core::Raster<float>> extra,
                               tiling::Scratch& scratch) const {
  // The first surface: the per-cell median over the whole branch window.
  const core::Window& bw = branches[0].window();
  core::Raster<float> first(bw, kNanF);
  std::vector<uint8_t> counts(first.size());
  std::vector<float> v;
  for (size_t i = 0; i < first.size(); ++i) {
    v.clear();
    for (const core::Raster<float>& b : branches)
      if (std::isfinite(b.data()[i])) v.push_back(b.data()[i]);
    counts[i] = static_cast<uint8_t>(std::min<size_t>(v.size(), 255));
    if (static_cast<int>(v.size()) >= options_.min_count) first.data()[i] = fusion::MedianOf(v);
  }
  const core::Window& w = out.window();
  core::Raster<float>& count = extra[0];
  for (int64_t y = 0; y < w.height; ++y)
    for (int64_t x = 0; x < w.width; ++x) count(x, y) = counts[IndexIn(bw, w, x, y)];
  // Unconfirmed raised cells leave the surface and the layers.
  std::vector<uint8_t> drop;
  std::vector<core::Raster<float>> kept;
  if (rules_.raised_step_m > 0) {
    std::vector<float> lo, hi;
    WindowMinMax(first, rules_.raised_radius, lo, hi);
    // One pair cannot confirm itself: the count asked for is at most K.
    const int need = std::min(rules_.raised_min_count, static_cast<int>(branches.size()));
    drop.assign(first.size(), 0);
    size_t dropped = 0;
    for (size_t i = 0; i < first.size(); ++i)  // NaN: not raised
      dropped += drop[i] = counts[i] < need && first.data()[i] - lo[i] > rules_.raised_step_m;
    if (dropped == 0) {
      drop.clear();  // nothing leaves: the layers as they are, no copy
    } else {
      kept.assign(branches.begin(), branches.end());
      for (size_t i = 0; i < drop.size(); ++i)
        if (drop[i]) {
          first.data()[i] = kNanF;
          for (core::Raster<float>& b : kept) b.data()[i] = kNanF;
        }
    }
  }
  const std::span<const core::Raster<float>> layers =
      drop.empty() ? branches : std::span<const core::Raster<float>>(kept);
  // The fused heights where the fill reads them; the cells and the fill's steps come from first.
  core::Raster<float> fused(w.Expanded(rules_.fill_radius).Intersect(bw), kNanF);
  Fuse(layers, first, inputs, fused, scratch);
  dsm::FillHoles(fused, first, rules_.fill_radius, rules_.fill_step_m, out);
  if (!drop.empty())
    for (int64_t y = 0; y < w.height; ++y)
      for (int64_t x = 0; x < w.width; ++x)
        if (drop[IndexIn(bw, w, x, y)]) out(x, y) = kNanF;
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

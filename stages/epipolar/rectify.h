// Epipolar resampling of an RPC pair for one ground tile (s2p-style local rectification): affine
// camera approximations at the tile centre give, per image, a 2x3 affine from epipolar to image
// pixels such that corresponding points share a row. The disparity range comes from the scene's
// height range and is planned once per pair (PairPlan); tile rectifications follow the plan.
#pragma once

#include <Eigen/Core>
#include <span>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/rpc.h"
#include "core/status.h"
#include "core/window.h"
#include "tiling/stage.h"

namespace sat2dsm::stages::epipolar {

using Affine23 = Eigen::Matrix<double, 2, 3>;

// A ground area: a window of a projected CRS (UTM) plus the heights the surface may take there.
struct GroundTile {
  int epsg = 0;                                   // projected CRS of the window
  double xmin = 0, ymin = 0, xmax = 0, ymax = 0;  // metres in `epsg`
  double h_min = 0, h_max = 0;                    // metres above the ellipsoid

  core::Status Validate() const;
};

// One view of the pair: its (bias-corrected) camera and image extent.
struct View {
  const core::RpcCamera* camera = nullptr;
  core::Window extent;  // image pixels
  std::string name;     // for messages
};

struct PairPlanOptions {
  double margin_px = 2;            // pixels added to both ends of the disparity range
  double margin_fraction = 0.05;   // of the range width, added to both ends
  int samples = 7;                 // scene sampled on samples x samples ground points
  double min_px_per_metre = 1e-3;  // |d disparity / d height| below this: no usable baseline
};

// The once-per-pair decisions. Every tile's rectification puts disparity 0 at height h_ref on the
// tile centre, so d ~ k (h - h_ref) with k (pixels per metre) nearly constant over the scene; the
// range [dmin, dmax] covers [h_min, h_max] everywhere the plan sampled.
struct PairPlan {
  GroundTile scene;
  double h_ref = 0;             // metres
  double k_min = 0, k_max = 0;  // disparity pixels per metre over the scene samples
  int dmin = 0, dmax = 0;       // epipolar pixels, right x = left x - d
  double overlap_fraction = 0;  // of the scene samples seen by both views
  double intersection_deg = 0;  // at the scene centre
};

core::Result<PairPlan> PlanPair(const View& v1, const View& v2, const GroundTile& scene,
                                const PairPlanOptions& options = {});

// The rectification of one tile. Epipolar pixels use the GDAL convention; both epipolar images
// share `window` (0, 0, width, height): the left one covers the tile, the right one the same
// rows and every column a left pixel can match within [dmin, dmax].
struct Rectification {
  Affine23 epi_to_img1, epi_to_img2;  // epipolar pixel (u, v, 1) -> image pixel
  Affine23 img1_to_epi, img2_to_epi;
  core::Window window;
  int dmin = 0, dmax = 0;
  Eigen::Vector3d ref_ground;  // lon, lat (degrees), h_ref (metres): the affine cameras' centre

  Eigen::Vector2d ToImage1(double u, double v) const {
    return epi_to_img1 * Eigen::Vector3d(u, v, 1);
  }
  Eigen::Vector2d ToImage2(double u, double v) const {
    return epi_to_img2 * Eigen::Vector3d(u, v, 1);
  }
  Eigen::Vector2d ToEpi1(const Eigen::Vector2d& p) const {
    return img1_to_epi * Eigen::Vector3d(p.x(), p.y(), 1);
  }
  Eigen::Vector2d ToEpi2(const Eigen::Vector2d& p) const {
    return img2_to_epi * Eigen::Vector3d(p.x(), p.y(), 1);
  }
};

// Fails with a message naming the view when the tile is not seen by it (its footprint at
// [h_min, h_max] leaves the image), or when the tile lies outside the plan's scene heights.
core::Result<Rectification> RectifyTile(const PairPlan& plan, const View& v1, const View& v2,
                                        const GroundTile& tile);

// Keys bicubic (a = -0.5) at continuous image position (c, r) (GDAL convention) of `img`, whose
// window() is in image pixels. NaN when any of the 16 taps lies outside `img` or is NaN.
float SampleBicubic(const core::Raster<float>& img, double c, double r);
inline constexpr int64_t kBicubicHalo = 2;  // pixels beyond the bounding box of sample points

// Resamples the epipolar `window` of one image from `img` (which must cover
// EpipolarFootprint(epi_to_img, window, extent)); NaN where the kernel leaves the image.
void ResampleEpipolar(const Affine23& epi_to_img, const core::Raster<float>& img,
                      core::Raster<float>& out);

// How many pixels of the epipolar window `epi` ResampleEpipolar through `m` can give a value
// from an image of `extent` at most: those whose centre maps within one pixel of the extent
// (the bicubic kernel needs its 4 x 4 taps inside, so every pixel with a value is counted).
int64_t PixelsInside(const Affine23& m, const core::Window& epi, const core::Window& extent);

// The image window epipolar window `out` needs (bicubic halo included), clipped to `extent`.
tiling::SourceRequest EpipolarFootprint(const Affine23& epi_to_img, const core::Window& out,
                                        const core::Window& extent, int source);

// The resampling of one image onto its epipolar grid as a tiled stage (source `source`).
class EpipolarResampleStage : public tiling::SourceStage {
 public:
  EpipolarResampleStage(const Affine23& epi_to_img, const core::Window& image_extent, int source)
      : m_(epi_to_img), extent_(image_extent), source_(source) {}
  std::string name() const override { return "epipolar"; }
  std::vector<tiling::SourceRequest> Footprint(const core::Window& out) const override {
    return {EpipolarFootprint(m_, out, extent_, source_)};
  }
  void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
               tiling::Scratch&) const override {
    ResampleEpipolar(m_, inputs[0], out);
  }

 private:
  Affine23 m_;
  core::Window extent_;
  int source_;
};

// Both epipolar images of a tile read through Dataset windows (left, right).
struct EpipolarPair {
  core::Raster<float> left, right;
};
core::Result<EpipolarPair> ResampleTile(const Rectification& rect, const core::Raster<float>& img1,
                                        const core::Raster<float>& img2);

// Ground point of epipolar pixel (u, v) of the left image with disparity d: image pixels through
// the affines, then the two RPC rays intersected (Gauss-Newton on lon, lat, h minimising the
// reprojection error in both images).
struct GroundPoint {
  bool ok = false;
  double lon = core::kNaN, lat = core::kNaN, h = core::kNaN;  // degrees, metres
  double residual_px = core::kNaN;  // RMS reprojection error over the two images
};
GroundPoint Triangulate(const Rectification& rect, const core::RpcCamera& cam1,
                        const core::RpcCamera& cam2, double u, double v, double d);

// Residual vertical parallax of matches (image 1 pixel, image 2 pixel) after rectification:
// row(epi 2) - row(epi 1), pixels.
struct ParallaxStats {
  int count = 0;
  double median_abs = core::kNaN, rms = core::kNaN, max_abs = core::kNaN, mean = core::kNaN;
};
ParallaxStats VerticalParallax(
    const Rectification& rect,
    std::span<const std::pair<Eigen::Vector2d, Eigen::Vector2d>> matches);

// Matches computed on a rectified pair (SIFT, ratio test, disparity inside [dmin, dmax] with a
// 2-pixel margin, rows within `max_dy` pixels): their vertical parallax, pixels.
ParallaxStats MeasureParallaxOnPair(const EpipolarPair& pair, int dmin, int dmax,
                                    double max_dy = 3.0);

}  // namespace sat2dsm::stages::epipolar

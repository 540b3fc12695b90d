// Coarse-to-fine semi-global matching of a rectified pair (census cost, 4/8/16 paths, per-pixel
// disparity ranges narrowed from the coarser pyramid level). Tile kernel: no I/O, no global state.
#pragma once

#include <tbb/enumerable_thread_specific.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/status.h"
#include "core/window.h"

namespace sat2dsm::stages::sgm {

// Disparity convention everywhere: right x = left x - d (pixels of the rectified images).
struct SgmOptions {
  int dmin = 0;   // smallest disparity searched, pixels
  int dmax = 64;  // largest disparity searched, pixels (inclusive)

  int census_width = 9;   // census window, pixels (odd; width * height - 1 <= 64 bits)
  int census_height = 7;  // pixels (odd)

  int num_paths = 8;  // aggregation directions: 4, 8 or 16
  int p1 = 10;        // penalty for a 1-px disparity change, in census-bit units
  int p2 = 120;       // penalty for larger jumps on flat intensity, census-bit units
  // P2 shrinks where the image has an edge along the path: P2 / (1 + |dI| / p2_gradient_scale),
  // never below p1 + 1. Grey levels of the input rasters (the CLI stretches inputs to 0..255).
  // 0 disables the adaptation.
  float p2_gradient_scale = 16.0f;

  // Pyramid: -1 = automatic from the disparity range only (never from the tile size, so that all
  // tiles make the same choice), 0 = single level with the full range at full resolution.
  int pyramid_levels = -1;
  int refine_radius = 2;  // pixels added on each side of the range derived from the coarser level

  // Context in full-resolution pixels kept around an output window so that SGM paths entering
  // it have converged; the only tunable halo (the footprint adds census and pyramid margins).
  int aggregation_halo = 48;

  int lr_max_diff = 1;   // left-right check tolerance, pixels; < 0 disables the check
  bool subpixel = true;  // sub-pixel fit on the aggregated costs
  // The fit through the winner's cost and its two neighbours: the symmetric V (equiangular
  // lines, the steeper side's slope on both) or a parabola. On census costs the parabola's
  // offsets lock to whole pixels (Cones: 0.27 px mean error at half-pixel truths, 0.13 px at
  // whole ones; the V 0.22 / 0.18 px at the same mean), which the DSM of a narrow pair shows as
  // height terraces (the Pleiades triplet's 6-13 degree pairs: about 4 m of height per pixel).
  enum class SubpixelFit { kEquiangular, kParabola };
  SubpixelFit subpixel_fit = SubpixelFit::kEquiangular;
  int speckle_window = 100;    // max area of a removed disparity blob, pixels; 0 disables
  float speckle_range = 2.0f;  // max disparity step inside one blob, pixels

  // kAuto: the best kernels of this CPU (AVX-512, else AVX2, else portable); kAvx2: at most AVX2;
  // kScalar: the portable kernels. All give bit-identical results (tests compare them).
  enum class Simd { kAuto, kScalar, kAvx2 };
  Simd simd = Simd::kAuto;

  // Clear message naming the option and the accepted values.
  core::Status Validate() const;
  // Pyramid levels actually used (resolves -1).
  int Levels() const;
};

// Which input windows a tile needs. `left` contains the output window plus the halo; `right`
// covers every right pixel any left pixel of `left` can match, plus the census margin. Both are
// aligned to the coarsest pyramid grid and clipped to the images.
struct SgmFootprint {
  core::Window left;
  core::Window right;
};

// Pure function of the options, the output window (left image pixels) and the image sizes.
SgmFootprint Footprint(const SgmOptions& options, const core::Window& output, int64_t left_width,
                       int64_t left_height, int64_t right_width, int64_t right_height);

// Left-image margin around an output window in pixels (before alignment and clipping).
int64_t HaloPixels(const SgmOptions& options);

// Upper bound of the memory MatchTile uses for a left window of left_width x height pixels and a
// right one of right_width x height, bytes: what the SgmContext holds afterwards (every buffer at
// the full-resolution level with the whole padded range [dmin, dmax] at every pixel, the most a
// per-pixel range can be; holes in the coarse disparities do get it) plus MatchTile's own
// pyramid and level rasters. `valid_pixels` (< 0: all): how many left pixels a `left_valid` mask
// can mark valid at most; the others get one SIMD step of candidates. For the memory plan of a
// stage that matches (a context lives per thread and never shrinks).
size_t MatchBytesBound(const SgmOptions& options, int64_t left_width, int64_t height,
                       int64_t right_width, int64_t valid_pixels = -1);

// Per-thread scratch memory, reused across tiles (allocated once, grown on demand).
class SgmContext {
 public:
  SgmContext() = default;
  // Largest amount of scratch memory this context has held, bytes.
  size_t peak_bytes() const { return peak_bytes_; }
  // Disparity evaluations (pixels x candidate disparities summed over all levels) of the last tile.
  uint64_t last_evaluations() const { return last_evaluations_; }
  // Sum over pixels of the full-resolution per-pixel range widths of the last tile.
  uint64_t last_full_res_evaluations() const { return last_full_res_evaluations_; }

  // Internal buffers (public for the implementation file; treat as opaque).
  std::vector<uint8_t> cost;     // jagged cost volume, census-bit units
  std::vector<uint16_t> sum;     // aggregated costs over the forward paths
  std::vector<uint32_t> offset;  // per-pixel start in the jagged volumes
  std::vector<int32_t> lo;       // per-pixel first disparity
  std::vector<uint16_t> count;   // per-pixel number of disparities (multiple of 16)
  std::vector<uint64_t> census_left, census_right;
  std::vector<float> census_padded;  // image rows extended for the AVX-512 census
  std::vector<uint16_t> path_rows;   // per-direction ring of 3 rows of path costs
  std::vector<uint16_t> path_min;    // per-direction ring of 3 rows of min path cost
  std::vector<uint16_t> framed;      // predecessor costs in the current pixel's disparity frame
  std::vector<uint16_t> zeros;
  std::vector<uint8_t> invalid_left, invalid_right;  // census window touches nodata (NaN)
  std::vector<uint16_t> path_line;                   // horizontal paths: two pixels each
  std::vector<uint16_t> row_total, best_right;       // one row of aggregated costs / right WTA
  std::vector<uint16_t> row_best;                    // one row of least aggregated costs
  std::vector<int16_t> right_row, disp_right;        // right-image winners (row, level)
  std::vector<int32_t> disp_left;                    // left-image integer winners
  std::vector<int32_t> right_wide;                   // one row of disp_right, 32-bit
  std::vector<uint16_t> win_cost, win_below, win_above, win_second;  // costs around the winners
  std::vector<uint64_t> census_reversed;                             // one right row, reversed
  std::vector<uint8_t> invalid_reversed;
  std::vector<uint16_t> p2_rows;              // adapted P2 per direction of the current row
  std::vector<int16_t> speckle_value;         // speckle filter: fixed-point disparities
  std::vector<int32_t> speckle_run;           // speckle filter: column bounds of each run
  std::vector<int32_t> run_parent, run_size;  // speckle filter: union-find over runs
  std::vector<int32_t> run_row;               // speckle filter: first run of each row
  // Shape (w, h, first disparity, count) of the uniform ranges and offsets now held in lo, count
  // and offset (w = -1: none), so that the next uniform level of the same shape (the next call,
  // or the coarsest level of the next tile) does not rewrite them (10 bytes per pixel).
  struct UniformShape {
    int w = -1, h = 0, lo = 0, n = 0;
    bool operator==(const UniformShape&) const = default;
  };
  UniformShape uniform_shape;
  bool uniform_offsets = false;  // offset matches uniform_shape
  // Leading entries of invalid_left / invalid_right known to be 0 (images without nodata).
  size_t valid_left = 0, valid_right = 0;
  void Track();
  uint64_t last_evaluations_ = 0;
  uint64_t last_full_res_evaluations_ = 0;

 private:
  size_t peak_bytes_ = 0;
};

// Speckle removal as MatchTile applies it to each level (level_scale = 2^level): removes every
// 4-connected blob of valid (finite) disparities, neighbours within speckle_range / level_scale
// px, of at most speckle_window / level_scale^2 pixels (set to NaN). Disparities are compared in
// cv::filterSpeckles' 16x fixed point and the result equals that function's; scratch from `ctx`.
void RemoveSpeckles(const SgmOptions& options, core::Raster<float>* disparity, float level_scale,
                    SgmContext* ctx);

// Fills `disparity` (its window() = output window in left-image pixels, NaN = invalid) and, when
// not null, `confidence` (same window, 0..1). `left` and `right` carry their windows in image
// coordinates and must cover Footprint(options, disparity->window(), ...) for the pair.
// Non-finite pixels (NaN, e.g. outside the image after epipolar resampling) are nodata: a left
// pixel whose census window touches one gets no disparity, and no disparity points to a right
// pixel whose census window touches one. `left_valid` and `right_valid` (null: every pixel; else
// the image's window, 0 = no data) mark finite pixels of no data, e.g. the margins a caller fills
// with noise, whose disparities the caller does not use: a left one gets the smallest disparity
// range (one SIMD step), its neighbours' ranges do not depend on its coarse disparities and the
// paths restart after it, as at the image border; a left pixel's range loses the candidates at
// its ends whose right pixel is of no data (the smallest range when none is left). The other
// pixels' disparities then no longer depend on the margins' content or on where a tile's
// window starts in them.
core::Status MatchTile(const SgmOptions& options, const core::Raster<float>& left,
                       const core::Raster<float>& right, core::Raster<float>* disparity,
                       core::Raster<float>* confidence, SgmContext* context,
                       const core::Raster<uint8_t>* left_valid = nullptr,
                       const core::Raster<uint8_t>* right_valid = nullptr);

// Scene-wide checks made once per pair before tiling: same size, texture, overlap of the range.
// `left_name`/`right_name` appear in messages (file names for the CLI).
core::Status CheckPair(const SgmOptions& options, const core::Raster<float>& left,
                       const core::Raster<float>& right, const std::string& left_name,
                       const std::string& right_name);

struct MatchStats {
  int tiles = 0;
  uint64_t evaluations = 0;    // all levels
  size_t peak_tile_bytes = 0;  // largest scratch memory of one context
  double seconds = 0;
};

// One scratch context per worker thread, kept across calls so that buffers are reused.
using SgmContexts = tbb::enumerable_thread_specific<SgmContext>;

// Whole-pair matching in memory: tiles of `tile_size` pixels (0 = one tile) processed in parallel
// with oneTBB (one context per thread, from `pool` when given). Runs CheckPair first.
core::Result<MatchStats> MatchPair(const SgmOptions& options, const core::Raster<float>& left,
                                   const core::Raster<float>& right, int tile_size,
                                   core::Raster<float>* disparity, core::Raster<float>* confidence,
                                   const std::string& left_name = "left",
                                   const std::string& right_name = "right",
                                   SgmContexts* pool = nullptr);

// Linear stretch of a pair to about 0..255 from the joint 0.5 / 99.5 percentiles (scene-wide, so
// that P2's gradient scale means the same for 8-bit, 12-bit and 16-bit inputs).
void StretchPair(core::Raster<float>* left, core::Raster<float>* right);

// "equiangular" / "parabola"; Parse throws naming `option` for another name.
const char* SubpixelFitName(SgmOptions::SubpixelFit fit);
SgmOptions::SubpixelFit ParseSubpixelFit(const std::string& name, const std::string& option);

// Whether the AVX2 (or wider) kernels are used on this CPU under `simd`.
bool UsesAvx2(SgmOptions::Simd simd);
// Instruction set of the kernels used on this CPU under `simd`: "avx512", "avx2" or "portable".
const char* KernelIsa(SgmOptions::Simd simd);

}  // namespace sat2dsm::stages::sgm

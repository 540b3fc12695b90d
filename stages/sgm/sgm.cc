// Coarse-to-fine SGM on jagged cost volumes: each pixel stores only its own disparity range, so
// memory follows the pyramid ranges rather than W x H x D.
#include "stages/sgm/sgm.h"

#include <tbb/enumerable_thread_specific.h>

#include <algorithm>
#include <array>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "core/log.h"
#include "stages/sgm/sgm_kernels.h"
#include "tiling/parallel.h"

namespace sat2dsm::stages::sgm {

using core::Raster;
using core::Result;
using core::Status;
using core::Window;

namespace {

constexpr int kLanes = kernels::kLanes;  // disparities per SIMD step; per-pixel ranges padded to it
constexpr int kMaxAutoLevels = 4;        // automatic pyramid depth cap
constexpr int kAutoCoarseRange = 24;     // automatic depth: coarsest range at most this many pixels

// Kernels run on this CPU under `simd`.
kernels::Isa IsaOf(SgmOptions::Simd simd) {
  switch (simd) {
    case SgmOptions::Simd::kScalar:
      return kernels::BestIsa(kernels::Isa::kPortable);
    case SgmOptions::Simd::kAvx2:
      return kernels::BestIsa(kernels::Isa::kAvx2);
    case SgmOptions::Simd::kAuto:
      break;
  }
  return kernels::BestIsa(kernels::Isa::kAvx512);
}
int64_t FloorDiv(int64_t a, int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }
int64_t CeilDiv(int64_t a, int64_t b) { return -FloorDiv(-a, b); }

int CensusRadius(const SgmOptions& o) { return std::max(o.census_width, o.census_height) / 2; }

// Pixel steps of the forward half of the path set; the backward pass uses their negatives.
std::vector<std::array<int, 2>> ForwardDirections(int num_paths) {
  if (num_paths == 4) return {{1, 0}, {0, 1}};
  std::vector<std::array<int, 2>> d = {{1, 0}, {1, 1}, {0, 1}, {-1, 1}};
  if (num_paths == 16) {
    d.insert(d.end(), {{2, 1}, {1, 2}, {-1, 2}, {-2, 1}});
  }
  return d;
}

// Mean of each 2x2 block (partial blocks at the far edges average what exists). The raster's
// window is halved, which keeps tiles on the same grid as the whole image when origins are even.
Raster<float> Downsample(const Raster<float>& in) {
  const int64_t w = (in.width() + 1) / 2, h = (in.height() + 1) / 2;
  Raster<float> out(Window{in.window().x0 / 2, in.window().y0 / 2, w, h});
  for (int64_t y = 0; y < h; ++y) {
    for (int64_t x = 0; x < w; ++x) {
      float s = 0;
      int n = 0;
      for (int64_t dy = 0; dy < 2; ++dy)
        for (int64_t dx = 0; dx < 2; ++dx) {
          const int64_t xx = 2 * x + dx, yy = 2 * y + dy;
          if (xx < in.width() && yy < in.height()) {
            s += in(xx, yy);
            ++n;
          }
        }
      out(x, y) = s / static_cast<float>(n);
    }
  }
  return out;
}

// A validity mask at the next coarser level (as Downsample's pixels): valid where any of the
// 2x2 pixels is.
Raster<uint8_t> DownsampleMask(const Raster<uint8_t>& in) {
  const int64_t w = (in.width() + 1) / 2, h = (in.height() + 1) / 2;
  Raster<uint8_t> out(Window{in.window().x0 / 2, in.window().y0 / 2, w, h}, 0);
  for (int64_t y = 0; y < in.height(); ++y)
    for (int64_t x = 0; x < in.width(); ++x)
      if (in(x, y)) out(x / 2, y / 2) = 1;
  return out;
}

template <typename T>
void Reserve(std::vector<T>& v, size_t n, T fill) {
  v.assign(n, fill);
}

// Grows `v` to at least n entries and never shrinks it: a context's buffers are reused by every
// level and tile, and std::vector::resize would zero-fill them again each time a finer level
// regrows them (every entry used is written before it is read).
template <typename T>
void AtLeast(std::vector<T>& v, size_t n) {
  if (v.size() >= n) return;
  // Scratch: the old contents are not kept. Freed before the new buffer is allocated (resize
  // would copy them into a buffer of twice the size), so that the growth of a large volume does
  // not hold the old and the new buffer at once, and the capacity is what is used.
  v = std::vector<T>();
  v.resize(n);
}

// AtLeast with 64 bytes of slack, so that Aligned64(v) holds n entries: the sweeps' volumes,
// rings and rows start on a cache line (whole-line vector stores; the forward sums are streamed
// with aligned non-temporal stores).
template <typename T>
void AtLeast64(std::vector<T>& v, size_t n) {
  AtLeast(v, n + 64 / sizeof(T));
}
// v.data() rounded up to 64 bytes.
template <typename T>
T* Aligned64(std::vector<T>& v) {
  const uintptr_t a = reinterpret_cast<uintptr_t>(v.data());
  return reinterpret_cast<T*>((a + 63) & ~uintptr_t{63});
}

// Everything one pyramid level needs besides the context buffers.
struct Level {
  const Raster<float>* left = nullptr;
  const Raster<float>* right = nullptr;
  int dmin = 0, dmax = 0;                  // global range at this level (pixels of this level)
  bool last = false;                       // full resolution: sub-pixel and confidence
  bool uniform = false;                    // ranges set by UniformRanges (no need to scan them)
  const Raster<uint8_t>* valid = nullptr;  // left pixels of no data (0), null: none
};

// Sets the per-pixel ranges (lo, count) for the coarsest level: the whole range everywhere.
void UniformRanges(int w, int h, int dmin, int dmax, SgmContext* ctx) {
  const int need = dmax - dmin + 1;
  const int n = (need + kLanes - 1) / kLanes * kLanes;
  const SgmContext::UniformShape shape{w, h, dmin - (n - need) / 2, n};
  if (ctx->uniform_shape == shape) return;  // already there
  ctx->lo.assign(static_cast<size_t>(w) * h, shape.lo);
  ctx->count.assign(static_cast<size_t>(w) * h, static_cast<uint16_t>(n));
  ctx->uniform_shape = shape;
  ctx->uniform_offsets = false;
}

// The validity masks of one level (0 = no data; null = every pixel valid): the left image's at
// this level and the next coarser one, the right image's at this level, and the right-local
// column of left-local column x at disparity d, x + shift - d.
struct LevelMasks {
  const Raster<uint8_t>* left = nullptr;
  const Raster<uint8_t>* left_coarse = nullptr;
  const Raster<uint8_t>* right = nullptr;
  int shift = 0;
};

// Per-pixel ranges of a level from the disparities of the next coarser level (pixels of that
// level, NaN = invalid): the min/max of the coarse 3x3 neighbours, a hole (no coarse disparity)
// counting as the full range, doubled, widened by `radius`, padded to whole SIMD steps. Holes
// used to be filled by growing the nearest valid values into them ring by ring: a pixel's range
// then depended on valid pixels however far away, i.e. on where the tile's window ends (a per-pair
// DSM over a grid reaching past the images differed between tile sizes 256 and 1024 in 830 of
// 271816 cells without its visibility test, far from any window edge; with the full range, in
// none). Cost: on that grid (half of it past the images) matching took 1.9x as long, with the
// dsm stage's no-data noise; on the Pleiades pair (inside the images) the DSM time is unchanged.
// With validity masks, the images' margins (noise to the matcher, so most of their coarse
// disparities fail the left-right check and give their neighbours the full range):
// - a coarse left pixel of no data is neither a value nor a hole (its neighbours' ranges come
//   from the others; nine of no data count as a hole);
// - a pixel's range loses the disparities at its ends whose right pixel is of no data or outside
//   the right window (none of them can be triangulated; only the ends, so that the range
//   depends on its own right pixels and not on where the right window ends);
// - a pixel of no data, or with nothing left of its range, gets one SIMD step of disparities
//   about the middle of its range (its disparity is never triangulated).
// The kernels restart the paths after a left pixel of no data (LevelInput::left_valid).
void RangesFromCoarse(const Raster<float>& coarse, const LevelMasks& m, int w, int h, int dmin,
                      int dmax, int radius, SgmContext* ctx) {
  ctx->uniform_shape = SgmContext::UniformShape{};  // lo, count and offset are rewritten
  ctx->uniform_offsets = false;
  const int cw = static_cast<int>(coarse.width()), ch = static_cast<int>(coarse.height());
  constexpr float kFar = std::numeric_limits<float>::max();  // no data: ignored by the min / max
  cv::Mat lo_map(ch, cw, CV_32F), hi_map(ch, cw, CV_32F);
  for (int y = 0; y < ch; ++y)
    for (int x = 0; x < cw; ++x) {
      const float d = coarse(x, y);
      const bool bad = !std::isfinite(d);
      const bool none = m.left_coarse && !(*m.left_coarse)(x, y);
      lo_map.at<float>(y, x) = none ? kFar : (bad ? static_cast<float>(dmin) / 2.0f : d);
      hi_map.at<float>(y, x) = none ? -kFar : (bad ? static_cast<float>(dmax) / 2.0f : d);
    }
  const cv::Mat k3 = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(3, 3));
  cv::erode(lo_map, lo_map, k3, cv::Point(-1, -1), 1, cv::BORDER_REPLICATE);
  cv::dilate(hi_map, hi_map, k3, cv::Point(-1, -1), 1, cv::BORDER_REPLICATE);

  ctx->lo.resize(static_cast<size_t>(w) * h);
  ctx->count.resize(static_cast<size_t>(w) * h);
  // One row; kMasked: with the masks' rules (rows without a pixel of no data in either mask, in a
  // right window that holds every range, do not need them: the fast loop gives the same ranges).
  std::vector<int> before(m.right ? m.right->width() : 0), after(before.size());
  const auto fill_row = [&]<bool kMasked>(int y) {
    const float* lrow = lo_map.ptr<float>(std::min(y / 2, ch - 1));
    const float* hrow = hi_map.ptr<float>(std::min(y / 2, ch - 1));
    const uint8_t* left_row = kMasked && m.left ? m.left->row(y) : nullptr;
    const uint8_t* right_row = kMasked && m.right ? m.right->row(y) : nullptr;
    const int wr = m.right ? static_cast<int>(m.right->width()) : 0;
    // A disparity's right pixel x + shift - d is a partner where it lies in the right window
    // (the footprint's window holds every column a range can reach, so outside it is outside the
    // image) and is not of no data. Per right column, the nearest partner column at or before
    // it and at or after it (-1 / wr: none).
    if (right_row) {
      for (int xr = 0, last = -1; xr < wr; ++xr) before[xr] = last = right_row[xr] ? xr : last;
      for (int xr = wr - 1, next = wr; xr >= 0; --xr) after[xr] = next = right_row[xr] ? xr : next;
    }
    for (int x = 0; x < w; ++x) {
      const int cx = std::min(x / 2, cw - 1);
      int lo = dmin, hi = dmax;  // nine coarse pixels of no data: a hole
      if (lrow[cx] <= hrow[cx]) {
        lo = std::clamp(static_cast<int>(std::floor(2.0f * lrow[cx])) - radius, dmin, dmax);
        hi = std::clamp(static_cast<int>(std::ceil(2.0f * hrow[cx])) + radius, lo, dmax);
      }
      if constexpr (kMasked) {
        // The least d >= lo and the largest d <= hi with a partner (lower d: larger column).
        int cut_lo = lo, cut_hi = hi;
        if (m.right) {
          cut_lo = std::max(lo, x + m.shift - (wr - 1));
          cut_hi = std::min(hi, x + m.shift);
        }
        if (right_row && cut_lo <= cut_hi) {
          const int b = before[x + m.shift - cut_lo], a = after[x + m.shift - cut_hi];
          cut_lo = b < 0 ? cut_hi + 1 : x + m.shift - b;
          cut_hi = a >= wr ? cut_lo - 1 : x + m.shift - a;
        }
        if (cut_lo <= cut_hi && !(left_row && left_row[x] == 0)) {
          lo = cut_lo;
          hi = cut_hi;
        } else {
          lo = std::max(dmin, std::min(lo + (hi - lo + 1 - kLanes) / 2, dmax - kLanes + 1));
          hi = std::min(dmax, lo + kLanes - 1);
        }
      }
      const int need = hi - lo + 1;
      const int n = (need + kLanes - 1) / kLanes * kLanes;
      const size_t p = static_cast<size_t>(y) * w + x;
      ctx->lo[p] = lo - (n - need) / 2;
      ctx->count[p] = static_cast<uint16_t>(n);
    }
  };
  const auto has_nodata = [](const Raster<uint8_t>* mask, int y) {
    if (!mask) return false;
    const uint8_t* r = mask->row(y);
    return std::find(r, r + mask->width(), uint8_t{0}) != r + mask->width();
  };
  // Whether the right window can end inside some pixel's range (at an image border; the
  // footprint's window never does).
  const bool window_cuts =
      m.right &&
      (w - 1 + m.shift - (static_cast<int>(m.right->width()) - 1) > dmin || m.shift < dmax);
  for (int y = 0; y < h; ++y) {
    if (window_cuts || has_nodata(m.left, y) || has_nodata(m.right, y))
      fill_row.template operator()<true>(y);
    else
      fill_row.template operator()<false>(y);
  }
}

}  // namespace

// cv::filterSpeckles grows each blob by a flood fill; the same blobs (hence the same output) come
// from one pass of run labelling: each row's horizontal runs are union-find nodes, joined to the
// runs above them that they overlap (two pointers over the runs of both rows; an overlap is only
// scanned for a joining pixel while the two runs are in different blobs), and removed blobs are
// cleared run by run. No per-pixel label buffer and no per-call allocation.
void RemoveSpeckles(const SgmOptions& o, Raster<float>* disp, float level_scale, SgmContext* ctx) {
  if (o.speckle_window <= 0) return;
  const int w = static_cast<int>(disp->width()), h = static_cast<int>(disp->height());
  const size_t np = static_cast<size_t>(w) * h;
  const int bound = std::max(std::abs(o.dmin), std::abs(o.dmax)) + 2;
  const float fixed = bound * 16 < 32000 ? 16.0f : 1.0f;  // int16 fixed point must hold |d|
  const int area = std::max(1, static_cast<int>(o.speckle_window / (level_scale * level_scale)));
  // cv::filterSpeckles rounds its double tolerance (cvRound: half to even).
  const int diff = static_cast<int>(
      std::nearbyint(std::max(1.0, static_cast<double>(o.speckle_range * fixed / level_scale))));
  AtLeast(ctx->speckle_value, np);
  int16_t* q = ctx->speckle_value.data();
  const float* d = disp->data();
  for (size_t p = 0; p < np; ++p) {
    // std::lround without the libm call: halves away from zero; |d| * fixed < 2^15, so adding
    // 0.5 in double is exact.
    const float v = d[p] * fixed;
    const int r = static_cast<int>(std::fabs(static_cast<double>(v)) + 0.5);
    q[p] = static_cast<int16_t>(std::isfinite(v) ? (v < 0 ? -r : r) : 0);
  }
  std::vector<int32_t>& parent = ctx->run_parent;
  std::vector<int32_t>& size = ctx->run_size;       // pixels, valid at roots
  std::vector<int32_t>& bounds = ctx->speckle_run;  // per run: first and one-past-last column
  std::vector<int32_t>& row_first = ctx->run_row;   // per row: its first run (h + 1 entries)
  parent.clear();
  size.clear();
  bounds.clear();
  row_first.resize(static_cast<size_t>(h) + 1);
  auto find = [&](int32_t r) {
    while (parent[r] != r) r = parent[r] = parent[parent[r]];  // path halving
    return r;
  };
  for (int y = 0; y < h; ++y) {
    const size_t row = static_cast<size_t>(y) * w;
    const float* dr = d + row;
    const int16_t* qr = q + row;
    const int32_t first = static_cast<int32_t>(parent.size());
    row_first[y] = first;
    for (int x = 0;;) {
      while (x < w && !std::isfinite(dr[x])) ++x;
      if (x == w) break;
      const int start = x++;
      while (x < w && std::isfinite(dr[x]) && std::abs(qr[x] - qr[x - 1]) <= diff) ++x;
      parent.push_back(static_cast<int32_t>(parent.size()));
      size.push_back(x - start);
      bounds.push_back(start);
      bounds.push_back(x);
    }
    if (y == 0) continue;
    const int16_t* qa = qr - w;
    const int32_t above_end = first, below_end = static_cast<int32_t>(parent.size());
    for (int32_t i = row_first[y - 1], j = first; i < above_end && j < below_end;) {
      const int32_t ea = bounds[2 * i + 1], eb = bounds[2 * j + 1];
      const int32_t lo = std::max(bounds[2 * i], bounds[2 * j]), hi = std::min(ea, eb);
      if (lo < hi) {
        int32_t ra = find(i), rb = find(j);
        if (ra != rb) {
          int32_t x = lo;
          while (x < hi && std::abs(qr[x] - qa[x]) > diff) ++x;
          if (x < hi) {
            if (size[ra] < size[rb]) std::swap(ra, rb);
            parent[rb] = ra;
            size[ra] += size[rb];
          }
        }
      }
      const bool next_above = ea <= eb, next_below = eb <= ea;
      i += next_above;
      j += next_below;
    }
  }
  const int32_t runs = static_cast<int32_t>(parent.size());
  row_first[h] = runs;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  float* out = disp->data();
  for (int y = 0; y < h; ++y) {
    float* orow = out + static_cast<size_t>(y) * w;
    for (int32_t r = row_first[y]; r < row_first[y + 1]; ++r)
      if (size[find(r)] <= area) std::fill(orow + bounds[2 * r], orow + bounds[2 * r + 1], nan);
  }
  ctx->Track();
}

namespace {

// No NaN or infinity among v[0, n): exponent bits tested per block of 256 values without a
// branch (vectorised; std::all_of's early exit is a scalar loop).
bool AllFinite(const float* v, size_t n) {
  for (size_t i = 0; i < n; i += 256) {
    uint32_t bad = 0;
    for (size_t k = i, e = std::min(n, i + 256); k < e; ++k)
      bad |= (std::bit_cast<uint32_t>(v[k]) & 0x7f800000u) == 0x7f800000u;
    if (bad) return false;
  }
  return true;
}

// kernels::kNoPartner where the census window (cw x ch, borders replicated) of a pixel touches a
// non-finite value, else 0.
// `zeros`: leading entries of `out` known to be 0, kept up to date (an image without nodata
// leaves a map that is already all 0 untouched).
void NodataMap(const Raster<float>& img, int cw, int ch, std::vector<uint8_t>* out, size_t* zeros) {
  const int w = static_cast<int>(img.width()), h = static_cast<int>(img.height());
  const size_t np = static_cast<size_t>(w) * h;
  const bool clean = AllFinite(img.data(), np);
  if (clean && *zeros >= np) return;
  out->assign(std::max(np, out->size()), 0);
  *zeros = clean ? out->size() : 0;
  if (clean) return;
  const int rx = cw / 2, ry = ch / 2;
  // Columns within rx of a nodata pixel, per row, then rows within ry of those.
  std::vector<uint8_t> row_near(static_cast<size_t>(w) * h, 0);
  for (int y = 0; y < h; ++y) {
    const float* r = img.row(y);
    uint8_t* o = row_near.data() + static_cast<size_t>(y) * w;
    for (int x = 0; x < w; ++x)
      if (!std::isfinite(r[x]))
        std::fill(o + std::max(0, x - rx), o + std::min(w, x + rx + 1), uint8_t{1});
  }
  for (int y = 0; y < h; ++y) {
    uint8_t* o = out->data() + static_cast<size_t>(y) * w;
    for (int yy = std::max(0, y - ry); yy <= std::min(h - 1, y + ry); ++yy) {
      const uint8_t* s = row_near.data() + static_cast<size_t>(yy) * w;
      for (int x = 0; x < w; ++x) o[x] |= s[x] ? kernels::kNoPartner : 0;
    }
  }
}

// Extent of one level's jagged volumes.
struct VolumeShape {
  uint64_t total = 0;  // entries of each volume (sum of the per-pixel counts)
  size_t max_row = 0;  // largest number of entries of one image row
  int max_count = 0;   // largest per-pixel count
};

// Offsets of each pixel's range (ctx->lo, ctx->count) in the jagged volumes, w x h + 1 entries
// (uniform ranges: p * n, kept from the previous level of the same shape).
VolumeShape RangeOffsets(const Level& lv, int w, int h, SgmContext* ctx) {
  const size_t np = static_cast<size_t>(w) * h;
  AtLeast(ctx->offset, np + 1);
  VolumeShape v;
  const bool keep_offsets = lv.uniform && ctx->uniform_offsets;
  if (keep_offsets) {
    v.max_count = ctx->count[0];
    v.max_row = static_cast<size_t>(w) * v.max_count;
    v.total = static_cast<uint64_t>(np) * v.max_count;
  }
  for (int y = 0; y < (keep_offsets ? 0 : h); ++y) {
    const uint64_t row_start = v.total;
    for (int x = 0; x < w; ++x) {
      const size_t p = static_cast<size_t>(y) * w + x;
      ctx->offset[p] = static_cast<uint32_t>(v.total);
      v.total += ctx->count[p];
      v.max_count = std::max<int>(v.max_count, ctx->count[p]);
    }
    v.max_row = std::max<size_t>(v.max_row, v.total - row_start);
    if (v.total > std::numeric_limits<uint32_t>::max())
      throw core::Error("sgm: tile cost volume over 4 G entries; use smaller tiles");
  }
  ctx->offset[np] = static_cast<uint32_t>(v.total);
  if (lv.uniform) ctx->uniform_offsets = true;
  return v;
}

// Census of both images of a level and their nodata masks, into the context.
void CensusAndNodata(const SgmOptions& o, const Raster<float>& L, const Raster<float>& R,
                     SgmContext* ctx) {
  const int w = static_cast<int>(L.width()), h = static_cast<int>(L.height());
  const int wr = static_cast<int>(R.width());
  AtLeast(ctx->census_left, static_cast<size_t>(w) * h);
  AtLeast(ctx->census_right, static_cast<size_t>(wr) * h);
  kernels::Census(L.data(), w, h, o.census_width, o.census_height, ctx->census_left.data(),
                  IsaOf(o.simd), &ctx->census_padded);
  kernels::Census(R.data(), wr, h, o.census_width, o.census_height, ctx->census_right.data(),
                  IsaOf(o.simd), &ctx->census_padded);
  NodataMap(L, o.census_width, o.census_height, &ctx->invalid_left, &ctx->valid_left);
  NodataMap(R, o.census_width, o.census_height, &ctx->invalid_right, &ctx->valid_right);
}

// The forward path steps in the kernels' form, and the ring shape they need.
struct PathSteps {
  int dirs[8][2];     // (dx, dy) per forward step
  int num = 0;        // forward steps (half the paths)
  int rings = 0;      // steps with dy != 0: each keeps a ring of rows
  int ring_rows = 1;  // rows per ring: the current row and the largest dy before it
};

PathSteps Steps(int num_paths) {
  const auto dirs = ForwardDirections(num_paths);
  PathSteps s;
  s.num = static_cast<int>(dirs.size());
  for (int k = 0; k < s.num; ++k) {
    s.dirs[k][0] = dirs[k][0];
    s.dirs[k][1] = dirs[k][1];
    s.rings += dirs[k][1] != 0 ? 1 : 0;
    s.ring_rows = std::max(s.ring_rows, 1 + dirs[k][1]);
  }
  return s;
}

// P2 per intensity step |dI| (grey levels, clamped to 255).
std::array<uint16_t, 256> P2OfStep(const SgmOptions& o) {
  std::array<uint16_t, 256> p2_of_step;
  for (int g = 0; g < 256; ++g) {
    const float f = o.p2_gradient_scale > 0 ? 1.0f + g / o.p2_gradient_scale : 1.0f;
    p2_of_step[g] = static_cast<uint16_t>(std::max(o.p1 + 1, static_cast<int>(o.p2 / f)));
  }
  return p2_of_step;
}

// Grows the sweeps' scratch for a level of w (left) and wr (right) columns and points the
// kernels at it. Volumes and rings are always written before they are read: grown, never filled.
kernels::LevelScratch SweepScratch(const PathSteps& s, const VolumeShape& v, int w, int wr,
                                   SgmContext* ctx) {
  // Whole cache lines per ring row (kernels::kLineEntries entries) so that every row starts on one.
  const size_t ring_row =
      kernels::RoundUpToLine(v.max_row + (2 * static_cast<size_t>(w) + 2) * kernels::kGuard);
  const size_t frame = static_cast<size_t>(v.max_count) + 2;
  AtLeast64(ctx->cost, v.total);
  AtLeast64(ctx->sum, v.total);
  AtLeast64(ctx->path_rows, static_cast<size_t>(s.rings) * s.ring_rows * ring_row);
  AtLeast(ctx->path_min, static_cast<size_t>(s.num) * 3 * w);
  AtLeast64(ctx->path_line, static_cast<size_t>(s.num) * 2 * kernels::LineSlot(v.max_count));
  AtLeast(ctx->framed, static_cast<size_t>(s.num) * frame);
  if (ctx->zeros.size() < frame) ctx->zeros.assign(frame, 0);  // never written
  AtLeast64(ctx->row_total, v.max_row + kLanes);
  AtLeast(ctx->best_right, static_cast<size_t>(wr) + 2 * kernels::kRightPad);
  AtLeast(ctx->right_row, static_cast<size_t>(wr) + 2 * kernels::kRightPad);
  AtLeast(ctx->census_reversed, static_cast<size_t>(wr));
  AtLeast(ctx->invalid_reversed, static_cast<size_t>(wr));
  ctx->p2_rows.resize(static_cast<size_t>(s.num) * w);
  AtLeast(ctx->row_best, static_cast<size_t>(w));
  kernels::LevelScratch scratch;
  scratch.cost = Aligned64(ctx->cost);
  scratch.forward = Aligned64(ctx->sum);
  scratch.rows = Aligned64(ctx->path_rows);
  scratch.ring_row = ring_row;
  scratch.mins = ctx->path_min.data();
  scratch.line = Aligned64(ctx->path_line);
  scratch.framed = ctx->framed.data();
  scratch.zeros = ctx->zeros.data();
  scratch.row_total = Aligned64(ctx->row_total);
  scratch.best_right = ctx->best_right.data();
  scratch.right_row = ctx->right_row.data();
  scratch.census_reversed = ctx->census_reversed.data();
  scratch.p2_rows = ctx->p2_rows.data();
  scratch.row_best = ctx->row_best.data();
  scratch.invalid_reversed = ctx->invalid_reversed.data();
  return scratch;
}

// Grows the winner buffers (np left pixels, wr x h right ones) and points the kernels at them.
kernels::LevelWinners WinnerBuffers(size_t np, int wr, int h, bool want_second, SgmContext* ctx) {
  AtLeast(ctx->disp_right, static_cast<size_t>(wr) * h);
  AtLeast(ctx->disp_left, np);
  AtLeast(ctx->win_cost, np);
  AtLeast(ctx->win_below, np);
  AtLeast(ctx->win_above, np);
  ctx->win_second.resize(want_second ? np : 0);
  kernels::LevelWinners win;
  win.disparity = ctx->disp_left.data();
  win.cost = ctx->win_cost.data();
  win.below = ctx->win_below.data();
  win.above = ctx->win_above.data();
  win.second = want_second ? ctx->win_second.data() : nullptr;
  win.right = ctx->disp_right.data();
  return win;
}

// What the kernels read for a level: its images, ranges, offsets, census and penalties.
// `p2_of_step` must outlive the sweeps.
kernels::LevelInput SweepInput(const SgmOptions& o, const Level& lv, const PathSteps& s,
                               const VolumeShape& v, const uint16_t* p2_of_step, bool want_second,
                               const SgmContext& ctx) {
  const Raster<float>& L = *lv.left;
  const Raster<float>& R = *lv.right;
  const size_t np = static_cast<size_t>(L.width()) * L.height();
  kernels::LevelInput in;
  in.width = static_cast<int>(L.width());
  in.height = static_cast<int>(L.height());
  in.right_width = static_cast<int>(R.width());
  // Right-local column of left-local column x at disparity d is x + shift - d.
  in.shift = static_cast<int>(L.window().x0 - R.window().x0);
  in.dmin = lv.dmin;
  in.dmax = lv.dmax;
  in.lo = ctx.lo.data();
  in.count = ctx.count.data();
  in.offset = ctx.offset.data();
  in.max_row = v.max_row;
  in.max_count = v.max_count;
  in.census_left = ctx.census_left.data();
  in.census_right = ctx.census_right.data();
  in.left_invalid = ctx.invalid_left.data();
  in.right_invalid = ctx.invalid_right.data();
  in.bad_cost = static_cast<uint8_t>(o.census_width * o.census_height - 1);  // census bits
  in.left_valid = lv.valid ? lv.valid->data() : nullptr;
  in.image = L.data();
  in.dirs = s.dirs;
  in.num_dirs = s.num;
  in.p1 = static_cast<uint16_t>(o.p1);
  in.p2_max = static_cast<uint16_t>(o.p2);
  in.p2_of_step = p2_of_step;
  in.want_second = want_second;
  in.uniform = lv.uniform || (std::all_of(ctx.lo.begin(), ctx.lo.begin() + np,
                                          [&](int32_t x) { return x == ctx.lo[0]; }) &&
                              std::all_of(ctx.count.begin(), ctx.count.begin() + np,
                                          [&](uint16_t x) { return x == ctx.count[0]; }));
  return in;
}

// Left-right check, sub-pixel parabola, confidence of one level from the sweeps' winners into
// disp (and conf): computed for every pixel and selected without branches (which pixels fail the
// check is data-dependent and mispredicted often); the row of right winners is widened to 32
// bits and indexed in range for every pixel so that the compiler vectorises the loop (gathers on
// AVX-512; this loop was ~4% of a single-level call). One instantiation per combination of the
// loop-invariant options (the compiler does not vectorise a loop with branches in it): kRefine
// sub-pixel, kSecond confidence from the second costs, kConf confidence output without them.
template <bool kRefine, bool kSecond, bool kConf>
void CheckWinners(const Level& lv, int lr, bool equiangular, int shift, Raster<float>* disp,
                  Raster<float>* conf, SgmContext* ctx) {
  const int w = static_cast<int>(lv.left->width()), h = static_cast<int>(lv.left->height());
  const int wr = static_cast<int>(lv.right->width());
  const float nan = std::numeric_limits<float>::quiet_NaN();
  AtLeast(ctx->right_wide, static_cast<size_t>(wr));
  int32_t* right_wide = ctx->right_wide.data();
  for (int y = 0; y < h; ++y) {
    const size_t row = static_cast<size_t>(y) * w;
    const int32_t* left_d = ctx->disp_left.data() + row;
    const int16_t* right_d = ctx->disp_right.data() + static_cast<size_t>(y) * wr;
    std::copy(right_d, right_d + wr, right_wide);
    const int32_t* lo = ctx->lo.data() + row;
    const uint16_t* count = ctx->count.data() + row;
    const uint16_t* below = ctx->win_below.data() + row;
    const uint16_t* cost = ctx->win_cost.data() + row;
    const uint16_t* above = ctx->win_above.data() + row;
    const uint16_t* second = kSecond ? ctx->win_second.data() + row : nullptr;
    float* out = disp->row(y);
    float* conf_out = kSecond || kConf ? conf->row(y) : nullptr;
    for (int x = 0; x < w; ++x) {
      const bool has = left_d[x] != kernels::kNoDisparity;
      const int d = has ? left_d[x] : 0;
      // Right x = x + shift - d (in the image for every pixel with a disparity).
      const int at = x + shift - d;
      const int dr = right_wide[at < 0 ? 0 : (at > wr - 1 ? wr - 1 : at)];
      const bool consistent =
          has & ((lr < 0) | ((dr != kernels::kNoRightDisparity) & (std::abs(dr - d) <= lr)));
      float v = static_cast<float>(d);
      if constexpr (kRefine) {
        const int k = d - lo[x];
        const float a = below[x], b = cost[x], e = above[x];
        const float denom = a - 2 * b + e;
        const bool fit = (k > 0) & (k + 1 < count[x]) & (d > lv.dmin) & (d < lv.dmax) & (denom > 0);
        // std::clamp by value (it returns a reference, which the vectoriser does not take);
        // the same for every finite quotient, and only those are used (denom > 0).
        // Parabola, or V with the steeper side's slope (> 0 wherever denom > 0).
        const float slope = a > e ? a - b : e - b;
        const float q = (a - e) / (2 * (equiangular ? slope : denom));
        const float below_half = q > 0.5f ? 0.5f : q;  // comparisons unconditional
        const float t = q < -0.5f ? -0.5f : below_half;
        v += fit ? t : 0.0f;
      }
      out[x] = consistent ? v : nan;
      if constexpr (kSecond) {
        // Peak ratio against the best cost outside the winner's +-1 neighbourhood.
        const uint16_t s2 = second[x];
        const float q = static_cast<float>(s2 - cost[x]) / s2;  // finite where used (s2 > 0)
        const float below_one = q > 1.0f ? 1.0f : q;
        const float ratio = q < 0.0f ? 0.0f : below_one;
        conf_out[x] = consistent & (s2 != kernels::kInfinity) & (s2 > 0) ? ratio : 0.0f;
      } else if constexpr (kConf) {
        conf_out[x] = 0.0f;
      }
    }
  }
}

// CheckWinners for the options of this level.
void CheckLevel(const SgmOptions& o, const Level& lv, int shift, bool want_second,
                Raster<float>* disp, Raster<float>* conf, SgmContext* ctx) {
  const bool refine = lv.last && o.subpixel;
  const int lr = o.lr_max_diff;
  const bool eq = o.subpixel_fit == SgmOptions::SubpixelFit::kEquiangular;
  if (want_second)
    refine ? CheckWinners<true, true, false>(lv, lr, eq, shift, disp, conf, ctx)
           : CheckWinners<false, true, false>(lv, lr, eq, shift, disp, conf, ctx);
  else if (conf)
    refine ? CheckWinners<true, false, true>(lv, lr, eq, shift, disp, conf, ctx)
           : CheckWinners<false, false, true>(lv, lr, eq, shift, disp, conf, ctx);
  else
    refine ? CheckWinners<true, false, false>(lv, lr, eq, shift, disp, conf, ctx)
           : CheckWinners<false, false, false>(lv, lr, eq, shift, disp, conf, ctx);
}

// One level: census, then the fused kernels (costs + forward paths; backward paths + winners),
// then the left-right check and sub-pixel refinement. Ranges (ctx->lo, ctx->count) are set by
// the caller. Writes disparities of this level; returns its cost evaluations.
uint64_t MatchLevel(const SgmOptions& o, const Level& lv, Raster<float>* disp, Raster<float>* conf,
                    SgmContext* ctx) {
  const int w = static_cast<int>(lv.left->width()), h = static_cast<int>(lv.left->height());
  const int wr = static_cast<int>(lv.right->width());
  const size_t np = static_cast<size_t>(w) * h;
  const VolumeShape shape = RangeOffsets(lv, w, h, ctx);

  using Clock = std::chrono::steady_clock;
  auto ms = [](Clock::time_point a, Clock::time_point b) {
    return std::chrono::duration<double, std::milli>(b - a).count();
  };
  const auto t_start = Clock::now();
  CensusAndNodata(o, *lv.left, *lv.right, ctx);

  const auto t_census = Clock::now();
  const bool want_second = lv.last && conf;
  const PathSteps steps = Steps(o.num_paths);
  const kernels::LevelScratch scratch = SweepScratch(steps, shape, w, wr, ctx);
  const kernels::LevelWinners win = WinnerBuffers(np, wr, h, want_second, ctx);
  const std::array<uint16_t, 256> p2_of_step = P2OfStep(o);
  const kernels::LevelInput in =
      SweepInput(o, lv, steps, shape, p2_of_step.data(), want_second, *ctx);
  kernels::SweepLevel(in, scratch, win, IsaOf(o.simd));

  const auto t_sweeps = Clock::now();
  CheckLevel(o, lv, in.shift, want_second, disp, conf, ctx);
  ctx->Track();
  core::LogDebug("sgm",
                 "level {}x{}: {} evaluations ({:.1f}/px), census {:.1f} ms, sweeps (cost, paths, "
                 "winners) {:.1f} ms, checks {:.1f} ms",
                 w, h, shape.total, static_cast<double>(shape.total) / np, ms(t_start, t_census),
                 ms(t_census, t_sweeps), ms(t_sweeps, Clock::now()));
  return shape.total;
}

}  // namespace

void SgmContext::Track() {
  size_t b =
      cost.capacity() * sizeof(uint8_t) + sum.capacity() * sizeof(uint16_t) +
      offset.capacity() * sizeof(uint32_t) + lo.capacity() * sizeof(int32_t) +
      count.capacity() * sizeof(uint16_t) +
      (census_left.capacity() + census_right.capacity()) * sizeof(uint64_t) +
      census_padded.capacity() * sizeof(float) +
      (path_rows.capacity() + path_min.capacity() + framed.capacity() + zeros.capacity() +
       path_line.capacity() + row_total.capacity() + best_right.capacity() + row_best.capacity() +
       win_cost.capacity() + win_below.capacity() + win_above.capacity() + win_second.capacity() +
       p2_rows.capacity()) *
          sizeof(uint16_t) +
      (invalid_left.capacity() + invalid_right.capacity() + invalid_reversed.capacity()) *
          sizeof(uint8_t) +
      census_reversed.capacity() * sizeof(uint64_t) +
      (right_row.capacity() + disp_right.capacity() + speckle_value.capacity()) * sizeof(int16_t) +
      (disp_left.capacity() + right_wide.capacity() + speckle_run.capacity() +
       run_parent.capacity() + run_size.capacity() + run_row.capacity()) *
          sizeof(int32_t);
  peak_bytes_ = std::max(peak_bytes_, b);
}

const char* SubpixelFitName(SgmOptions::SubpixelFit fit) {
  return fit == SgmOptions::SubpixelFit::kParabola ? "parabola" : "equiangular";
}

SgmOptions::SubpixelFit ParseSubpixelFit(const std::string& name, const std::string& option) {
  if (name == "equiangular") return SgmOptions::SubpixelFit::kEquiangular;
  if (name == "parabola") return SgmOptions::SubpixelFit::kParabola;
  throw core::Error(option + ": unknown sub-pixel fit '" + name + "'; use equiangular or parabola");
}

bool UsesAvx2(SgmOptions::Simd simd) { return IsaOf(simd) != kernels::Isa::kPortable; }

const char* KernelIsa(SgmOptions::Simd simd) {
  switch (IsaOf(simd)) {
    case kernels::Isa::kAvx512:
      return "avx512";
    case kernels::Isa::kAvx2:
      return "avx2";
    case kernels::Isa::kPortable:
      break;
  }
  return "portable";
}

Status SgmOptions::Validate() const {
  auto fail = [](const std::string& m) { return Status::Failure("sgm options: " + m); };
  if (dmin > dmax)
    return fail("dmin (" + std::to_string(dmin) + ") is larger than dmax (" + std::to_string(dmax) +
                "); give a range with dmin <= dmax");
  if (std::max(std::abs(dmin), std::abs(dmax)) > 30000)
    return fail("disparities beyond +-30000 px are not supported; check dmin/dmax");
  if (census_width < 1 || census_height < 1 || census_width % 2 == 0 || census_height % 2 == 0)
    return fail("census window must have odd width and height (got " +
                std::to_string(census_width) + "x" + std::to_string(census_height) + ")");
  if (census_width * census_height - 1 > 64 || census_width * census_height < 9)
    return fail("census window " + std::to_string(census_width) + "x" +
                std::to_string(census_height) +
                " must have between 8 and 64 neighbours (e.g. 9x7, 7x7, 5x5)");
  if (num_paths != 4 && num_paths != 8 && num_paths != 16)
    return fail("num_paths must be 4, 8 or 16 (got " + std::to_string(num_paths) + ")");
  if (p1 < 0 || p2 <= p1 || p2 > 2000)
    return fail("penalties need 0 <= p1 < p2 <= 2000 (got p1=" + std::to_string(p1) +
                ", p2=" + std::to_string(p2) + ")");
  if (p2_gradient_scale < 0) return fail("p2_gradient_scale must be >= 0 grey levels");
  if (pyramid_levels < -1 || pyramid_levels > 6)
    return fail("pyramid_levels must be -1 (auto) or 0..6 (got " + std::to_string(pyramid_levels) +
                ")");
  if (refine_radius < 1 || refine_radius > 64)
    return fail("refine_radius must be 1..64 pixels (got " + std::to_string(refine_radius) + ")");
  if (aggregation_halo < 0) return fail("aggregation_halo must be >= 0 pixels");
  if (speckle_window < 0 || speckle_range < 0)
    return fail("speckle_window and speckle_range must be >= 0");
  return Status::Ok();
}

int SgmOptions::Levels() const {
  if (pyramid_levels >= 0) return pyramid_levels;
  int levels = 0;
  while (levels < kMaxAutoLevels && ((dmax - dmin) >> levels) > kAutoCoarseRange) ++levels;
  return levels;
}

int64_t HaloPixels(const SgmOptions& o) {
  const int64_t scale = int64_t{1} << o.Levels();
  return o.aggregation_halo + (CensusRadius(o) + 1) * scale;
}

size_t MatchBytesBound(const SgmOptions& o, int64_t left_width, int64_t height, int64_t right_width,
                       int64_t valid_pixels) {
  const size_t w = static_cast<size_t>(std::max<int64_t>(left_width, 0));
  const size_t h = static_cast<size_t>(std::max<int64_t>(height, 0));
  const size_t wr = static_cast<size_t>(std::max<int64_t>(right_width, 0));
  const size_t np = w * h, npr = wr * h;
  // Disparities per pixel at most (MatchLevel: count = the needed range padded to kLanes).
  const size_t n = static_cast<size_t>((o.dmax - o.dmin + 1 + kLanes - 1) / kLanes * kLanes);
  const size_t nd = ForwardDirections(o.num_paths).size();
  // Jagged volumes: cost (uint8) and forward sums (uint16).
  const size_t valid = valid_pixels < 0 ? np : std::min(np, static_cast<size_t>(valid_pixels));
  const size_t volumes = (valid * n + (np - valid) * kLanes) * 3;
  // Per left pixel: offset 4, lo 4, count 2, census 8, integer winner 4, costs around it 8,
  // nodata map 1 (+1 transient), speckle fixed point 2 and runs (at most one per pixel: 16),
  // level disparities and confidence 12 (MatchTile's rasters).
  const size_t per_left = np * 62;
  // Per right pixel: census 8, winners 2, nodata map 1; the pyramid of both images (a third of
  // the pixels, float).
  const size_t per_right = npr * 11 + (np + npr) / 3 * sizeof(float) + 64;
  // Path rings (up to 2 rows per direction with a y step) and one row of summed costs, uint16.
  const size_t rows = (2 * nd + 1) * (w * n + 2 * w * kernels::kGuard + 64) * sizeof(uint16_t) +
                      nd * 3 * w * sizeof(uint16_t);
  return volumes + per_left + per_right + rows;
}

SgmFootprint Footprint(const SgmOptions& o, const Window& output, int64_t left_width,
                       int64_t left_height, int64_t right_width, int64_t right_height) {
  const int64_t scale = int64_t{1} << o.Levels();
  const int64_t halo = HaloPixels(o);
  auto align = [&](int64_t x0, int64_t y0, int64_t x1, int64_t y1, int64_t w, int64_t h) {
    x0 = std::max<int64_t>(0, FloorDiv(x0, scale) * scale);
    y0 = std::max<int64_t>(0, FloorDiv(y0, scale) * scale);
    x1 = std::min(w, CeilDiv(x1, scale) * scale);
    y1 = std::min(h, CeilDiv(y1, scale) * scale);
    return Window{x0, y0, std::max<int64_t>(0, x1 - x0), std::max<int64_t>(0, y1 - y0)};
  };
  SgmFootprint f;
  f.left = align(output.x0 - halo, output.y0 - halo, output.x1() + halo, output.y1() + halo,
                 left_width, left_height);
  // Right columns reachable from the left window, widened by the census radius at the coarsest
  // level and the padding of per-pixel ranges to whole SIMD steps.
  const int64_t margin = (CensusRadius(o) + 1) * scale + kLanes * scale;
  f.right = align(f.left.x0 - o.dmax - margin, f.left.y0, f.left.x1() - o.dmin + margin,
                  f.left.y1(), right_width, right_height);
  // Rows are shared (rectified pair): the right window takes exactly the left rows.
  f.right.y0 = f.left.y0;
  f.right.height = std::min(f.left.y1(), right_height) - f.left.y0;
  return f;
}

Status MatchTile(const SgmOptions& o, const Raster<float>& left, const Raster<float>& right,
                 Raster<float>* disparity, Raster<float>* confidence, SgmContext* ctx,
                 const Raster<uint8_t>* left_valid, const Raster<uint8_t>* right_valid) {
  if (Status s = o.Validate(); !s.ok()) return s;
  if (!disparity || !ctx) return Status::Failure("sgm: MatchTile needs a disparity and a context");
  const Window out = disparity->window();
  if (!left.window().Contains(out))
    return Status::Failure("sgm: output window outside the left input window");
  if (right.window().y0 != left.window().y0 || right.height() != left.height())
    return Status::Failure("sgm: left and right tiles must cover the same rows");
  if (confidence && confidence->window() != out)
    return Status::Failure("sgm: confidence window differs from the disparity window");
  if (right.width() < 1) return Status::Failure("sgm: empty right tile");
  if (left_valid && left_valid->window() != left.window())
    return Status::Failure("sgm: left validity mask window differs from the left tile's");
  if (right_valid && right_valid->window() != right.window())
    return Status::Failure("sgm: right validity mask window differs from the right tile's");

  const int levels = o.Levels();
  // Level l images; level 0 is the input itself (no copy).
  std::vector<Raster<float>> down_l, down_r;
  down_l.reserve(levels);
  down_r.reserve(levels);
  std::vector<const Raster<float>*> lp{&left}, rp{&right};
  for (int l = 1; l <= levels; ++l) {
    lp.push_back(&down_l.emplace_back(Downsample(*lp.back())));
    rp.push_back(&down_r.emplace_back(Downsample(*rp.back())));
  }
  // The masks' pyramids (a level's pixel is valid where one of its four finer pixels is).
  std::vector<Raster<uint8_t>> down_ml, down_mr;
  down_ml.reserve(levels);
  down_mr.reserve(levels);
  std::vector<const Raster<uint8_t>*> ml{left_valid}, mr{right_valid};
  for (int l = 1; l <= levels; ++l) {
    ml.push_back(left_valid ? &down_ml.emplace_back(DownsampleMask(*ml.back())) : nullptr);
    mr.push_back(right_valid ? &down_mr.emplace_back(DownsampleMask(*mr.back())) : nullptr);
  }
  // An output window covering the whole left input (one tile per image) receives the last level
  // in place (MatchLevel writes every pixel); otherwise the level is matched into scratch rasters
  // and the output window copied out.
  const bool in_place = out == left.window();
  Raster<float> disp, conf;
  uint64_t evaluations = 0;
  for (int l = levels; l >= 0; --l) {
    const int64_t scale = int64_t{1} << l;
    Level lv;
    lv.left = lp[l];
    lv.right = rp[l];
    lv.dmin = static_cast<int>(FloorDiv(o.dmin, scale));
    lv.dmax = static_cast<int>(CeilDiv(o.dmax, scale));
    lv.last = l == 0;
    lv.uniform = l == levels;
    lv.valid = ml[l];
    const int w = static_cast<int>(lp[l]->width()), h = static_cast<int>(lp[l]->height());
    if (l == levels)
      UniformRanges(w, h, lv.dmin, lv.dmax, ctx);
    else
      RangesFromCoarse(disp,
                       LevelMasks{ml[l], ml[l + 1], mr[l],
                                  static_cast<int>(lp[l]->window().x0 - rp[l]->window().x0)},
                       w, h, lv.dmin, lv.dmax, o.refine_radius, ctx);
    Raster<float> level_disp;
    Raster<float>* level_out = in_place && lv.last ? disparity : &level_disp;
    if (level_out == &level_disp) level_disp = Raster<float>(lp[l]->window());
    Raster<float>* level_conf = nullptr;
    if (lv.last && confidence) {
      if (!in_place) conf = Raster<float>(lp[l]->window());
      level_conf = in_place ? confidence : &conf;
    }
    const uint64_t e = MatchLevel(o, lv, level_out, level_conf, ctx);
    evaluations += e;
    if (lv.last) ctx->last_full_res_evaluations_ = e;
    RemoveSpeckles(o, level_out, static_cast<float>(scale), ctx);
    if (level_out == &level_disp) disp = std::move(level_disp);
  }
  ctx->last_evaluations_ = evaluations;

  if (in_place) {
    if (confidence) {
      // Pixels removed as speckles have no confidence.
      const float* d = disparity->data();
      float* c = confidence->data();
      for (size_t p = 0; p < disparity->size(); ++p) c[p] = std::isfinite(d[p]) ? c[p] : 0.0f;
    }
    return Status::Ok();
  }
  const int64_t ox = out.x0 - left.window().x0, oy = out.y0 - left.window().y0;
  for (int64_t y = 0; y < out.height; ++y) {
    const float* d = disp.row(oy + y) + ox;
    std::copy(d, d + out.width, disparity->row(y));
    if (confidence) {
      const float* c = conf.row(oy + y) + ox;
      float* co = confidence->row(y);
      for (int64_t x = 0; x < out.width; ++x) co[x] = std::isfinite(d[x]) ? c[x] : 0.0f;
    }
  }
  return Status::Ok();
}

namespace {
// Least and largest finite value (mn > mx when there is none), in 16 independent lanes without
// branches so that the compiler vectorises it (the branchy loop was ~1% of a Cones match).
void FiniteRange(const std::vector<float>& v, float* lo, float* hi) {
  constexpr int kN = 16;
  const float inf = std::numeric_limits<float>::infinity();
  float mn[kN], mx[kN];
  std::fill(mn, mn + kN, inf);
  std::fill(mx, mx + kN, -inf);
  const size_t n = v.size();
  size_t i = 0;
  for (; i + kN <= n; i += kN)
    for (int k = 0; k < kN; ++k) {
      const float x = v[i + k];
      const bool finite = std::fabs(x) < inf;  // false for NaN and +-inf
      mn[k] = finite && x < mn[k] ? x : mn[k];
      mx[k] = finite && x > mx[k] ? x : mx[k];
    }
  for (; i < n; ++i) {
    const float x = v[i];
    const bool finite = std::fabs(x) < inf;
    mn[0] = finite && x < mn[0] ? x : mn[0];
    mx[0] = finite && x > mx[0] ? x : mx[0];
  }
  *lo = *std::min_element(mn, mn + kN);
  *hi = *std::max_element(mx, mx + kN);
}
}  // namespace

Status CheckPair(const SgmOptions& o, const Raster<float>& left, const Raster<float>& right,
                 const std::string& left_name, const std::string& right_name) {
  if (Status s = o.Validate(); !s.ok()) return s;
  auto size = [](const Raster<float>& r) {
    return std::to_string(r.width()) + "x" + std::to_string(r.height());
  };
  if (left.width() != right.width() || left.height() != right.height())
    return Status::Failure("left image '" + left_name + "' is " + size(left) +
                           " but right image '" + right_name + "' is " + size(right) +
                           ": a rectified pair must have the same size; resample both onto one "
                           "epipolar grid");
  if (left.empty()) return Status::Failure("left image '" + left_name + "' is empty");
  for (const auto* img : {&left, &right}) {
    // Non-finite pixels are nodata (see MatchTile).
    float mn = 0, mx = 0;
    FiniteRange(img->values(), &mn, &mx);
    const std::string which = std::string(img == &left ? "left" : "right") + " image '" +
                              (img == &left ? left_name : right_name) + "'";
    if (mn > mx)
      return Status::Failure(which + " has no valid pixel (all NaN or infinite): nothing to match");
    if (mx - mn <= 0)
      return Status::Failure(which + " is flat (every pixel is " + std::to_string(mn) +
                             "): there is no texture to match");
  }
  // Some left column x must see a right column x - d inside the image.
  const int64_t w = left.width();
  if (o.dmin > w - 1 || o.dmax < -(w - 1))
    return Status::Failure("disparity range [" + std::to_string(o.dmin) + ", " +
                           std::to_string(o.dmax) + "] leaves no overlap between '" + left_name +
                           "' and '" + right_name + "' (" + std::to_string(w) +
                           " px wide; right x = left x - d); check --dmin/--dmax");
  return Status::Ok();
}

namespace {
Raster<float> Crop(const Raster<float>& img, const Window& w) {
  Raster<float> out(w);
  for (int64_t y = 0; y < w.height; ++y) {
    const float* src = img.row(w.y0 + y) + w.x0;
    std::copy(src, src + w.width, out.row(y));
  }
  return out;
}
}  // namespace

Result<MatchStats> MatchPair(const SgmOptions& o, const Raster<float>& left,
                             const Raster<float>& right, int tile_size, Raster<float>* disparity,
                             Raster<float>* confidence, const std::string& left_name,
                             const std::string& right_name, SgmContexts* pool) {
  if (Status s = CheckPair(o, left, right, left_name, right_name); !s.ok()) return s;
  const auto t0 = std::chrono::steady_clock::now();
  const int64_t W = left.width(), H = left.height();
  const int64_t ts = tile_size > 0 ? tile_size : std::max(W, H);
  // Tiles cover the image and write every pixel: outputs of the right size are reused unfilled
  // (a caller matching pair after pair keeps its buffers, as the contexts keep theirs).
  const Window whole{0, 0, W, H};
  if (disparity->window() != whole)
    *disparity = Raster<float>(W, H, std::numeric_limits<float>::quiet_NaN());
  if (confidence && confidence->window() != whole) *confidence = Raster<float>(W, H, 0.0f);
  std::vector<Window> tiles;
  for (int64_t y = 0; y < H; y += ts)
    for (int64_t x = 0; x < W; x += ts)
      tiles.push_back(Window{x, y, std::min(ts, W - x), std::min(ts, H - y)});

  SgmContexts local_contexts;
  SgmContexts& contexts = pool ? *pool : local_contexts;
  const SgmFootprint whole_f = Footprint(o, whole, W, H, right.width(), right.height());
  if (tiles.size() == 1 && whole_f.left == left.window() && whole_f.right == right.window()) {
    // One tile: the whole images in place, the outputs written directly (no tile copies).
    SgmContext& ctx = contexts.local();
    if (Status s = MatchTile(o, left, right, disparity, confidence, &ctx); !s.ok()) return s;
    MatchStats stats;
    stats.tiles = 1;
    stats.evaluations = ctx.last_evaluations();
    for (const SgmContext& c : contexts)
      stats.peak_tile_bytes = std::max(stats.peak_tile_bytes, c.peak_bytes());
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return stats;
  }
  std::vector<Status> status(tiles.size());
  std::vector<uint64_t> evals(tiles.size(), 0);
  tiling::ParallelFor(tiles.size(), [&](size_t i) {
    try {
      const Window& t = tiles[i];
      const SgmFootprint f = Footprint(o, t, W, H, right.width(), right.height());
      // A footprint covering a whole image matches that image in place (no copy).
      const bool whole_l = f.left == left.window(), whole_r = f.right == right.window();
      const Raster<float> lt = whole_l ? Raster<float>() : Crop(left, f.left);
      const Raster<float> rt = whole_r ? Raster<float>() : Crop(right, f.right);
      Raster<float> d(t), c(confidence ? t : Window{});
      SgmContext& ctx = contexts.local();
      status[i] = MatchTile(o, whole_l ? left : lt, whole_r ? right : rt, &d,
                            confidence ? &c : nullptr, &ctx);
      if (!status[i].ok()) return;
      evals[i] = ctx.last_evaluations();
      for (int64_t y = 0; y < t.height; ++y) {
        std::copy(d.row(y), d.row(y) + t.width, disparity->row(t.y0 + y) + t.x0);
        if (confidence) std::copy(c.row(y), c.row(y) + t.width, confidence->row(t.y0 + y) + t.x0);
      }
    } catch (const std::exception& e) {
      status[i] = Status::Failure(std::string("sgm tile: ") + e.what());
    }
  });
  MatchStats stats;
  for (size_t i = 0; i < tiles.size(); ++i) {
    if (!status[i].ok()) return status[i];
    stats.evaluations += evals[i];
  }
  for (const SgmContext& c : contexts)
    stats.peak_tile_bytes = std::max(stats.peak_tile_bytes, c.peak_bytes());
  stats.tiles = static_cast<int>(tiles.size());
  stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return stats;
}

void StretchPair(Raster<float>* left, Raster<float>* right) {
  std::vector<float> v;
  v.reserve(left->size() / 16 + right->size() / 16 + 2);
  for (const auto* img : {left, right})
    for (size_t i = 0; i < img->size(); i += 16)
      if (std::isfinite(img->data()[i])) v.push_back(img->data()[i]);  // NaN: nodata
  if (v.empty()) return;
  auto pct = [&](double q) {
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1)));
    std::nth_element(v.begin(), v.begin() + static_cast<ptrdiff_t>(k), v.end());
    return v[k];
  };
  const float lo = pct(0.005), hi = pct(0.995);
  if (hi <= lo) return;
  const float g = 255.0f / (hi - lo);
  for (auto* img : {left, right})
    for (float& x : img->values()) x = (x - lo) * g;
}

}  // namespace sat2dsm::stages::sgm

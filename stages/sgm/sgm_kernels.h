// Inner loops of SGM: census transform, path aggregation fused with the cost computation (forward
// sweep) and the winner-take-all (backward sweep), in AVX-512, AVX2 and a bit-identical portable
// build.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace sat2dsm::stages::sgm::kernels {

// Largest value of a path cost; marks disparities outside a predecessor's range.
inline constexpr uint16_t kInfinity = 0xFFFF;
// kInfinity entries stored before and after each pixel's path costs: a neighbour whose range is
// shifted by less than this reads the predecessor in place instead of copying it.
inline constexpr int kGuard = 16;
// Disparities per SIMD step; every per-pixel range is a multiple of it.
inline constexpr int kLanes = 16;
// 16-bit path costs in one 64-byte cache line. The scratch buffers of LevelScratch start on a
// line; uniform levels keep each pixel's path costs on a line boundary in the rings and lines.
inline constexpr int kLineEntries = 32;
inline constexpr size_t RoundUpToLine(size_t n) {
  return (n + kLineEntries - 1) / kLineEntries * kLineEntries;
}
// Entries of one pixel's slot in the horizontal-path buffers: its costs start kLineEntries in,
// after the guards of the slot's start, and are followed by guards.
inline constexpr size_t LineSlot(int max_count) {
  return static_cast<size_t>(max_count) + 2 * kLineEntries;
}
// Cost byte of a candidate without a valid partner (outside the range or the right image, or a
// census window touching nodata): aggregated as the worst census cost, never a winner.
inline constexpr uint8_t kNoPartner = 0xFF;
// Entries of LevelScratch::best_right and right_row before and after the right row: a step of 32
// lanes with at least one valid right column reaches at most 31 columns outside the image.
inline constexpr int kRightPad = 32;
// No disparity (winner arrays).
inline constexpr int32_t kNoDisparity = INT32_MIN;
inline constexpr int16_t kNoRightDisparity = INT16_MIN;

// Census transform of a w x h float image (row-major): bit k is set when the k-th neighbour of
// the cw x ch window (row-major, centre skipped) is darker than the centre. Borders replicate.
void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out);

// Instruction sets of the kernels; all give bit-identical results.
enum class Isa { kPortable, kAvx2, kAvx512 };

// Census with the best kernels this CPU has, at most `isa` (bit-identical to the one above):
// the AVX-512 kernel, else the portable loop (which compilers vectorise well; an AVX2 kernel
// with 64-bit lane widening measured 0.7x of it).
void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out, Isa isa);
// Same, with the AVX-512 kernel's padded copy of the image in `padded` (grown, never shrunk or
// zero-filled: a per-call vector cost a zero fill and fresh pages of 2 x 0.7 MB per Cones call).
void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out, Isa isa,
            std::vector<float>* padded);
// Columns of the padded image of CensusPaddedAvx512 on each side of a row: left `rx`, right
// rx + kCensusSlack (the kernel reads whole vectors past the last pixel).
inline constexpr int kCensusSlack = 16;
// The AVX-512 census on an image whose rows (stride floats apart, `padded` pointing at pixel
// (0, 0)) are extended by replication as above; rows are clamped by the kernel.
void CensusPaddedAvx512(const float* padded, size_t stride, int w, int h, int cw, int ch,
                        uint64_t* out);

// One pixel, one path: out[k] = cost[k] + min(prev[k+1], prev[k] + p1, prev[k+2] + p1,
// min_prev + p2) - min_prev, sum[k] += out[k] (16-bit saturating). `prev` holds n + 2 values:
// the predecessor's path costs in this pixel's disparity frame, one guard on each side. n is a
// multiple of 16. Returns min_k out[k]. (Reference form of the recurrence the sweeps inline.)
uint16_t AggregateScalar(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                         uint16_t p2, int n, uint16_t* out, uint16_t* sum);
uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                       uint16_t p2, int n, uint16_t* out, uint16_t* sum);

// One pyramid level. Pixel p of the left image has count[p] (multiple of kLanes) candidate
// disparities from lo[p], stored from offset[p] in the jagged volumes.
struct LevelInput {
  int width = 0, height = 0;  // left image of the level, pixels
  int right_width = 0;        // right image (same rows), pixels
  int shift = 0;              // right column of left column x at disparity d: x + shift - d
  int dmin = 0, dmax = 0;     // searched range of the level, pixels
  const int32_t* lo = nullptr;
  const uint16_t* count = nullptr;
  const uint32_t* offset = nullptr;        // width * height + 1 entries
  size_t max_row = 0;                      // largest number of entries of one image row
  int max_count = 0;                       // largest count
  const uint64_t* census_left = nullptr;   // width x height
  const uint64_t* census_right = nullptr;  // right_width x height
  // kNoPartner where the census window touches nodata, else 0 (width x height, right_width x h).
  const uint8_t* left_invalid = nullptr;
  const uint8_t* right_invalid = nullptr;
  // 0 where the left pixel is of no data though finite (width x height; null: none): a path
  // restarts after one, as at the image border.
  const uint8_t* left_valid = nullptr;
  uint8_t bad_cost = 0;            // census bits: the cost aggregated for kNoPartner candidates
  const float* image = nullptr;    // left image of the level (grey levels) for the P2 adaptation
  const int (*dirs)[2] = nullptr;  // forward path steps (dx, dy); the backward sweep negates them
  int num_dirs = 0;  // 2, 4 or 8 (4, 8, 16 paths); dirs must be the kernels' fixed set for it
  uint16_t p1 = 0;
  uint16_t p2_max = 0;                   // P2 at path starts and on flat intensity
  const uint16_t* p2_of_step = nullptr;  // adapted P2 by |dI| (grey levels, clamped to 255)
  bool want_second = false;              // fill LevelWinners::second (confidence)
  bool uniform = false;                  // every pixel has lo[0] and count[0] (faster sweeps)
};

// Scratch of one level (sizes in entries). cost, forward, rows, line and row_total start on a
// 64-byte boundary (the sweeps stream the forward sums of uniform levels with aligned stores).
struct LevelScratch {
  uint8_t* cost = nullptr;          // offset[np]: census costs, written by the forward sweep
  uint16_t* forward = nullptr;      // offset[np]: sum of the forward paths
  uint16_t* rows = nullptr;         // (non-horizontal dirs) x (1 + max dy) x ring_row: path rings
  size_t ring_row = 0;              // RoundUpToLine(max_row + (2 * width + 2) * kGuard)
  uint16_t* mins = nullptr;         // num_dirs x 3 x width: per-pixel minimum path cost
  uint16_t* line = nullptr;         // num_dirs x 2 x LineSlot(max_count): horizontal paths
  uint16_t* framed = nullptr;       // num_dirs x (max_count + 2)
  const uint16_t* zeros = nullptr;  // >= max_count + 2 zeros
  uint16_t* row_total = nullptr;    // max_row + kLanes: aggregated costs of one row
  uint16_t* best_right = nullptr;   // right_width + 2 kRightPad
  int16_t* right_row = nullptr;     // right_width + 2 kRightPad
  uint16_t* p2_rows = nullptr;      // num_dirs x width: adapted P2 of the current row
  uint16_t* row_best = nullptr;     // width: least aggregated cost per pixel of the current row
  uint64_t* census_reversed = nullptr;  // right_width: one right census row, reversed
  uint8_t* invalid_reversed = nullptr;  // right_width: one row of right_invalid, reversed
};

// Winners of one level, per left pixel (width x height) unless noted.
struct LevelWinners {
  int32_t* disparity = nullptr;  // integer winner, or kNoDisparity
  uint16_t* cost = nullptr;      // aggregated cost of the winner
  uint16_t* below = nullptr;     // aggregated cost at winner - 1 (0 outside the pixel's range)
  uint16_t* above = nullptr;     // aggregated cost at winner + 1 (0 outside the pixel's range)
  uint16_t* second = nullptr;    // best cost outside winner +-1 (want_second), kInfinity if none
  int16_t* right = nullptr;      // right_width x height: right-image winner, kNoRightDisparity
};

// Both sweeps: forward (rows down, columns right) computes the costs and the forward paths,
// backward adds the opposite paths and takes the left and right winners row by row. Runs the
// best kernels this CPU has, at most `isa`.
void SweepLevel(const LevelInput& in, const LevelScratch& scratch, const LevelWinners& winners,
                Isa isa);
// Same, with `avx2` = at most AVX2, else portable.
void SweepLevel(const LevelInput& in, const LevelScratch& scratch, const LevelWinners& winners,
                bool avx2);
void SweepLevelAvx2(const LevelInput& in, const LevelScratch& scratch, const LevelWinners& winners);
// 32 disparities per step (AVX-512 F, BW, VL and VPOPCNTDQ).
void SweepLevelAvx512(const LevelInput& in, const LevelScratch& scratch,
                      const LevelWinners& winners);

// Whether this CPU runs AVX2 / the AVX-512 kernels (checked once at run time).
bool CpuHasAvx2();
bool CpuHasAvx512();
// The kernels SweepLevel(..., isa) runs on this CPU.
Isa BestIsa(Isa isa);

}  // namespace sat2dsm::stages::sgm::kernels

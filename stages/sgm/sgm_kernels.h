// Inner loops of SGM: census transform, jagged cost rows, path aggregation (AVX2 + portable).
#pragma once

#include <cstddef>
#include <cstdint>

namespace sat2dsm::stages::sgm::kernels {

// Largest value of a path cost; marks disparities outside a predecessor's range.
inline constexpr uint16_t kInfinity = 0xFFFF;
// kInfinity entries stored before and after each pixel's path costs: a neighbour whose range is
// shifted by less than this reads the predecessor in place instead of copying it.
inline constexpr int kGuard = 16;

// Census transform of a w x h float image (row-major): bit k is set when the k-th neighbour of
// the cw x ch window (row-major, centre skipped) is darker than the centre. Borders replicate.
void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out);

// One pixel, one path: out[k] = cost[k] + min(prev[k+1], prev[k] + p1, prev[k+2] + p1,
// min_prev + p2) - min_prev, sum[k] += out[k] (16-bit saturating). `prev` holds n + 2 values:
// the predecessor's path costs in this pixel's disparity frame, one guard on each side. n is a
// multiple of 16. Returns min_k out[k].
uint16_t AggregateScalar(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                         uint16_t p2, int n, uint16_t* out, uint16_t* sum);
uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                       uint16_t p2, int n, uint16_t* out, uint16_t* sum);

// One pyramid level's jagged volumes: pixel p has count[p] disparities from lo[p], stored from
// offset[p] in `cost` (census-bit units) and `sum` (aggregated over paths).
struct Volume {
  int width = 0, height = 0;
  const int32_t* lo = nullptr;
  const uint16_t* count = nullptr;
  const uint32_t* offset = nullptr;
  const uint8_t* cost = nullptr;
  uint16_t* sum = nullptr;
};

// Scratch of the sweeps: per direction a ring of 3 rows of path costs (ring_row entries each,
// kGuard entries on each side of every pixel's range) and of per-pixel minima (width entries each).
struct PathBuffers {
  uint16_t* rows = nullptr;
  size_t ring_row = 0;
  uint16_t* mins = nullptr;
  uint16_t* framed = nullptr;       // >= max count + 2 entries
  const uint16_t* zeros = nullptr;  // >= max count + 2 zeros
};

// Forward sweep (rows down, columns right) over directions dirs[0..nd) and backward sweep over
// their negatives, adding every path cost to v.sum. p2_of_step[|dI|] (|dI| clamped to 255 grey
// levels of `image`, the level's left image) is the adapted P2; p2_max is used at path starts.
void Sweep(const Volume& v, const float* image, const int (*dirs)[2], int nd, uint16_t p1,
           const uint16_t* p2_of_step, uint16_t p2_max, const PathBuffers& buffers, bool avx2);
void SweepAvx2(const Volume& v, const float* image, const int (*dirs)[2], int nd, uint16_t p1,
               const uint16_t* p2_of_step, uint16_t p2_max, const PathBuffers& buffers);

// Whether this CPU runs AVX2 (checked once at run time).
bool CpuHasAvx2();

}  // namespace sat2dsm::stages::sgm::kernels

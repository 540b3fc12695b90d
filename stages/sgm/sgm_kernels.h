// Inner loops of SGM: census transform, jagged cost rows, path aggregation (AVX2 + portable).
#pragma once

#include <cstdint>

namespace sat2dsm::stages::sgm::kernels {

// Largest value of a path cost; marks disparities outside a predecessor's range.
inline constexpr uint16_t kInfinity = 0xFFFF;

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

// Whether this CPU runs AVX2 (checked once at run time).
bool CpuHasAvx2();

}  // namespace sat2dsm::stages::sgm::kernels

// SGM inner loops, portable build, and the run-time dispatch to the AVX2 translation unit.
#include "stages/sgm/sgm_kernels.h"

#include <algorithm>
#include <vector>

namespace sat2dsm::stages::sgm::kernels {

void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out) {
  // One pass per window offset over a whole row (vectorises across x); the row of neighbours is
  // padded by replication so the inner loop has no bounds checks.
  const int rx = cw / 2, ry = ch / 2;
  std::vector<float> padded(static_cast<size_t>(w) + 2 * rx);
  for (int y = 0; y < h; ++y) {
    uint64_t* o = out + static_cast<size_t>(y) * w;
    const float* centre = image + static_cast<size_t>(y) * w;
    std::fill(o, o + w, uint64_t{0});
    for (int dy = -ry; dy <= ry; ++dy) {
      const float* src = image + static_cast<size_t>(std::clamp(y + dy, 0, h - 1)) * w;
      std::fill(padded.begin(), padded.begin() + rx, src[0]);
      std::copy(src, src + w, padded.begin() + rx);
      std::fill(padded.begin() + rx + w, padded.end(), src[w - 1]);
      for (int dx = -rx; dx <= rx; ++dx) {
        if (dx == 0 && dy == 0) continue;
        const float* nb = padded.data() + rx + dx;
        for (int x = 0; x < w; ++x) o[x] = (o[x] << 1) | (nb[x] < centre[x] ? 1u : 0u);
      }
    }
  }
}

namespace {
inline uint16_t AddSat(uint32_t a, uint32_t b) {
  return static_cast<uint16_t>(std::min<uint32_t>(a + b, 0xFFFF));
}
}  // namespace

uint16_t AggregateScalar(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                         uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  const uint16_t jump = AddSat(min_prev, p2);
  uint16_t best = kInfinity;
  for (int k = 0; k < n; ++k) {
    uint16_t m = prev[k + 1];
    m = std::min(m, AddSat(prev[k], p1));
    m = std::min(m, AddSat(prev[k + 2], p1));
    m = std::min(m, jump);
    const uint16_t l = AddSat(cost[k], static_cast<uint16_t>(m - min_prev));
    out[k] = l;
    sum[k] = AddSat(sum[k], l);
    best = std::min(best, l);
  }
  return best;
}

namespace portable {
inline uint16_t AggregatePixel(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev,
                               uint16_t p1, uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  return AggregateScalar(cost, prev, min_prev, p1, p2, n, out, sum);
}
#include "stages/sgm/sgm_sweep.inc"
}  // namespace portable

void Sweep(const Volume& v, const float* image, const int (*dirs)[2], int nd, uint16_t p1,
           const uint16_t* p2_of_step, uint16_t p2_max, const PathBuffers& buffers, bool avx2) {
  if (avx2 && CpuHasAvx2()) {
    SweepAvx2(v, image, dirs, nd, p1, p2_of_step, p2_max, buffers);
  } else {
    portable::SweepImpl(v, image, dirs, nd, p1, p2_of_step, p2_max, buffers);
  }
}

}  // namespace sat2dsm::stages::sgm::kernels

// SGM inner loops, portable build (16-lane vectors as plain arrays, which the compiler may
// vectorise), and the run-time dispatch to the AVX2 and AVX-512 translation units.
#include "stages/sgm/sgm_kernels.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <type_traits>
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

void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out, Isa isa) {
  std::vector<float> padded;
  Census(image, w, h, cw, ch, out, isa, &padded);
}

void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out, Isa isa,
            std::vector<float>* padded) {
  if (BestIsa(isa) != Isa::kAvx512) {
    Census(image, w, h, cw, ch, out);
    return;
  }
  // Rows extended by replication once, so the kernels' vector loads need no bounds checks.
  const int rx = cw / 2;
  const size_t stride = static_cast<size_t>(w) + 2 * rx + kCensusSlack;
  if (padded->size() < stride * h) padded->resize(stride * h);
  for (int y = 0; y < h; ++y) {
    const float* src = image + static_cast<size_t>(y) * w;
    float* dst = padded->data() + stride * y;
    std::fill(dst, dst + rx, src[0]);
    std::copy(src, src + w, dst + rx);
    std::fill(dst + rx + w, dst + stride, src[w - 1]);
  }
  CensusPaddedAvx512(padded->data() + rx, stride, w, h, cw, ch, out);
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
// 16 lanes of uint16_t with the semantics of the AVX2 instructions the other build uses.
struct Ops {
  struct V {
    uint16_t v[kLanes];
  };
  static constexpr int kWidth = kLanes;
  static constexpr uint32_t kAllLanes = 0xFFFF;
  static constexpr bool kPlainArrays = true;  // see PeelsFirstStep in sgm_sweep.inc
  using Half = Ops;
  static V Low(const V& a) { return a; }
  static V MinLow(const V& a, const V& b) { return Min(a, b); }
  static V Set1(uint16_t a) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = a;
    return r;
  }
  static V Iota() {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = static_cast<uint16_t>(i);
    return r;
  }
  static V Load(const uint16_t* p) {
    V r;
    std::memcpy(r.v, p, sizeof(r.v));
    return r;
  }
  static void Store(uint16_t* p, const V& a) { std::memcpy(p, a.v, sizeof(a.v)); }
  static V LoadCost(const uint8_t* p) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = p[i];
    return r;
  }
  static V Adds(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) {
      const uint32_t s = uint32_t{a.v[i]} + b.v[i];
      r.v[i] = static_cast<uint16_t>(s > 0xFFFF ? 0xFFFF : s);
    }
    return r;
  }
  static V Subs(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i)
      r.v[i] = static_cast<uint16_t>(a.v[i] > b.v[i] ? a.v[i] - b.v[i] : 0);
    return r;
  }
  static V Add(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = static_cast<uint16_t>(a.v[i] + b.v[i]);
    return r;
  }
  static V Sub(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = static_cast<uint16_t>(a.v[i] - b.v[i]);
    return r;
  }
  static V Min(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = a.v[i] < b.v[i] ? a.v[i] : b.v[i];
    return r;
  }
  static V Or(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = a.v[i] | b.v[i];
    return r;
  }
  static V AndNot(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = static_cast<uint16_t>(~a.v[i] & b.v[i]);
    return r;
  }
  static V CmpEq(const V& a, const V& b) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = a.v[i] == b.v[i] ? 0xFFFF : 0;
    return r;
  }
  static V Blend(const V& a, const V& b, const V& m) {
    V r;
    for (int i = 0; i < kLanes; ++i)
      r.v[i] = static_cast<uint16_t>((a.v[i] & ~m.v[i]) | (b.v[i] & m.v[i]));
    return r;
  }
  static V Reverse(const V& a) {
    V r;
    for (int i = 0; i < kLanes; ++i) r.v[i] = a.v[kLanes - 1 - i];
    return r;
  }
  static uint16_t HMin(const V& a) {
    uint16_t m = a.v[0];
    for (int i = 1; i < kLanes; ++i) m = a.v[i] < m ? a.v[i] : m;
    return m;
  }
  static uint32_t Mask(const V& a) {
    uint32_t m = 0;
    for (int i = 0; i < kLanes; ++i) m |= static_cast<uint32_t>(a.v[i] >> 15) << i;
    return m;
  }
  static void Prefetch(const void* p) { __builtin_prefetch(p); }
  static void CostRun(uint64_t cl, const uint64_t* census, const uint8_t* invalid, int count,
                      uint8_t* out) {
    for (int t = 0; t < count; ++t)
      out[t] = static_cast<uint8_t>(__builtin_popcountll(cl ^ census[t])) | invalid[t];
  }
};
// Unrolling the path loops makes GCC keep these 32-byte structs in memory and stop vectorising
// them (2.7x slower, measured); the SIMD builds unroll.
#define SAT2DSM_UNROLL_PATHS
#include "stages/sgm/sgm_sweep.inc"
#undef SAT2DSM_UNROLL_PATHS
}  // namespace portable

Isa BestIsa(Isa isa) {
  if (isa == Isa::kAvx512 && CpuHasAvx512()) return Isa::kAvx512;
  if (isa != Isa::kPortable && CpuHasAvx2()) return Isa::kAvx2;
  return Isa::kPortable;
}

void SweepLevel(const LevelInput& in, const LevelScratch& scratch, const LevelWinners& winners,
                Isa isa) {
  switch (BestIsa(isa)) {
    case Isa::kAvx512:
      SweepLevelAvx512(in, scratch, winners);
      return;
    case Isa::kAvx2:
      SweepLevelAvx2(in, scratch, winners);
      return;
    case Isa::kPortable:
      portable::SweepLevelImpl(in, scratch, winners);
      return;
  }
}

void SweepLevel(const LevelInput& in, const LevelScratch& scratch, const LevelWinners& winners,
                bool avx2) {
  SweepLevel(in, scratch, winners, avx2 ? Isa::kAvx2 : Isa::kPortable);
}

}  // namespace sat2dsm::stages::sgm::kernels

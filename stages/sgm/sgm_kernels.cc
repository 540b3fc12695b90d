// SGM inner loops. The AVX2 path is compiled with a function-level target so the library also
// builds and runs (portable path) on CPUs or compilers without AVX2; dispatch is at run time.
#include "stages/sgm/sgm_kernels.h"

#include <algorithm>

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define SAT2DSM_SGM_X86 1
#endif

namespace sat2dsm::stages::sgm::kernels {

void Census(const float* image, int w, int h, int cw, int ch, uint64_t* out) {
  const int rx = cw / 2, ry = ch / 2;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const float c = image[static_cast<size_t>(y) * w + x];
      uint64_t bits = 0;
      for (int dy = -ry; dy <= ry; ++dy) {
        const float* row = image + static_cast<size_t>(std::clamp(y + dy, 0, h - 1)) * w;
        for (int dx = -rx; dx <= rx; ++dx) {
          if (dx == 0 && dy == 0) continue;
          bits = (bits << 1) | (row[std::clamp(x + dx, 0, w - 1)] < c ? 1u : 0u);
        }
      }
      out[static_cast<size_t>(y) * w + x] = bits;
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

#ifdef SAT2DSM_SGM_X86
__attribute__((target("avx2"))) uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev,
                                                       uint16_t min_prev, uint16_t p1, uint16_t p2,
                                                       int n, uint16_t* out, uint16_t* sum) {
  const __m256i vp1 = _mm256_set1_epi16(static_cast<short>(p1));
  const __m256i vmin_prev = _mm256_set1_epi16(static_cast<short>(min_prev));
  const __m256i vjump = _mm256_set1_epi16(static_cast<short>(AddSat(min_prev, p2)));
  __m256i vbest = _mm256_set1_epi16(-1);
  for (int k = 0; k < n; k += 16) {
    const __m256i c =
        _mm256_cvtepu8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(cost + k)));
    const __m256i same = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(prev + k + 1));
    const __m256i below =
        _mm256_adds_epu16(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(prev + k)), vp1);
    const __m256i above =
        _mm256_adds_epu16(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(prev + k + 2)), vp1);
    const __m256i m =
        _mm256_min_epu16(_mm256_min_epu16(same, below), _mm256_min_epu16(above, vjump));
    const __m256i l = _mm256_adds_epu16(c, _mm256_subs_epu16(m, vmin_prev));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + k), l);
    __m256i* s = reinterpret_cast<__m256i*>(sum + k);
    _mm256_storeu_si256(s, _mm256_adds_epu16(_mm256_loadu_si256(s), l));
    vbest = _mm256_min_epu16(vbest, l);
  }
  const __m128i m =
      _mm_min_epu16(_mm256_castsi256_si128(vbest), _mm256_extracti128_si256(vbest, 1));
  return static_cast<uint16_t>(_mm_extract_epi16(_mm_minpos_epu16(m), 0));
}

bool CpuHasAvx2() {
  static const bool has = __builtin_cpu_supports("avx2");
  return has;
}
#else
uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                       uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  return AggregateScalar(cost, prev, min_prev, p1, p2, n, out, sum);
}
bool CpuHasAvx2() { return false; }
#endif

}  // namespace sat2dsm::stages::sgm::kernels

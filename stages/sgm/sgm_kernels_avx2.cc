// SGM inner loops with AVX2 intrinsics (16 disparities of 16-bit saturating costs per step).
// This file alone is compiled with -mavx2 on x86; callers dispatch on CpuHasAvx2() at run time.
#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <type_traits>

#include "stages/sgm/sgm_kernels.h"

#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace sat2dsm::stages::sgm::kernels {

#if defined(__AVX2__)
namespace avx2 {
inline uint16_t AggregatePixel(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev,
                               uint16_t p1, uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  const uint16_t jump = static_cast<uint16_t>(std::min<uint32_t>(uint32_t{min_prev} + p2, 0xFFFF));
  const __m256i vp1 = _mm256_set1_epi16(static_cast<short>(p1));
  const __m256i vmin_prev = _mm256_set1_epi16(static_cast<short>(min_prev));
  const __m256i vjump = _mm256_set1_epi16(static_cast<short>(jump));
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

#include "stages/sgm/sgm_kernels_avx2_ops.inc"
#include "stages/sgm/sgm_sweep.inc"
}  // namespace avx2

uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                       uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  return avx2::AggregatePixel(cost, prev, min_prev, p1, p2, n, out, sum);
}
void SweepLevelAvx2(const LevelInput& in, const LevelScratch& scratch,
                    const LevelWinners& winners) {
  avx2::SweepLevelImpl(in, scratch, winners);
}
bool CpuHasAvx2() {
  static const bool has = __builtin_cpu_supports("avx2");
  return has;
}
#else
// No AVX2 compiler support: the portable kernels serve both names.
uint16_t AggregateAvx2(const uint8_t* cost, const uint16_t* prev, uint16_t min_prev, uint16_t p1,
                       uint16_t p2, int n, uint16_t* out, uint16_t* sum) {
  return AggregateScalar(cost, prev, min_prev, p1, p2, n, out, sum);
}
void SweepLevelAvx2(const LevelInput& in, const LevelScratch& scratch,
                    const LevelWinners& winners) {
  SweepLevel(in, scratch, winners, false);
}
bool CpuHasAvx2() { return false; }
#endif

}  // namespace sat2dsm::stages::sgm::kernels

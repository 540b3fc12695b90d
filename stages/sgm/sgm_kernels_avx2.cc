// SGM inner loops with AVX2 intrinsics (16 disparities of 16-bit saturating costs per step).
// This file alone is compiled with -mavx2 on x86; callers dispatch on CpuHasAvx2() at run time.
#include <algorithm>
#include <stdexcept>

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

struct Ops {
  using V = __m256i;
  static V Set1(uint16_t a) { return _mm256_set1_epi16(static_cast<short>(a)); }
  static V Iota() {
    return _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  }
  static V Load(const uint16_t* p) { return _mm256_loadu_si256(reinterpret_cast<const V*>(p)); }
  static void Store(uint16_t* p, V a) { _mm256_storeu_si256(reinterpret_cast<V*>(p), a); }
  static V LoadCost(const uint8_t* p) {
    return _mm256_cvtepu8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p)));
  }
  static V Adds(V a, V b) { return _mm256_adds_epu16(a, b); }
  static V Subs(V a, V b) { return _mm256_subs_epu16(a, b); }
  static V Add(V a, V b) { return _mm256_add_epi16(a, b); }
  static V Sub(V a, V b) { return _mm256_sub_epi16(a, b); }
  static V Min(V a, V b) { return _mm256_min_epu16(a, b); }
  static V Or(V a, V b) { return _mm256_or_si256(a, b); }
  static V AndNot(V a, V b) { return _mm256_andnot_si256(a, b); }
  static V CmpEq(V a, V b) { return _mm256_cmpeq_epi16(a, b); }
  static V Blend(V a, V b, V m) { return _mm256_blendv_epi8(a, b, m); }
  static V Reverse(V a) {
    const V r = _mm256_setr_epi8(14, 15, 12, 13, 10, 11, 8, 9, 6, 7, 4, 5, 2, 3, 0, 1, 14, 15, 12,
                                 13, 10, 11, 8, 9, 6, 7, 4, 5, 2, 3, 0, 1);
    return _mm256_permute4x64_epi64(_mm256_shuffle_epi8(a, r), 0x4E);
  }
  static uint16_t HMin(V a) {
    const __m128i m = _mm_min_epu16(_mm256_castsi256_si128(a), _mm256_extracti128_si256(a, 1));
    return static_cast<uint16_t>(_mm_cvtsi128_si32(_mm_minpos_epu16(m)));
  }
  static void Prefetch(const void* p) { _mm_prefetch(static_cast<const char*>(p), _MM_HINT_T0); }
  // out[t] = popcount(cl ^ census[t]) | invalid[t]: nibble-table popcounts of 4 x 64 bits, the
  // 16 byte sums gathered into 16 consecutive bytes (t = 4 i + j sits at byte 8 j + i after the
  // shifts, dword j after the permute, byte 4 j + i before the final transpose).
  static void CostRun(uint64_t cl, const uint64_t* census, const uint8_t* invalid, int count,
                      uint8_t* out) {
    const V vcl = _mm256_set1_epi64x(static_cast<long long>(cl));
    const V nibble = _mm256_set1_epi8(0x0F);
    const V lut = _mm256_setr_epi8(0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2,
                                   2, 3, 1, 2, 2, 3, 2, 3, 3, 4);
    const V zero = _mm256_setzero_si256();
    const V gather = _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6);
    const __m128i transpose = _mm_setr_epi8(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
    auto popcount4 = [&](const uint64_t* c) {
      const V v = _mm256_xor_si256(_mm256_loadu_si256(reinterpret_cast<const V*>(c)), vcl);
      const V lo = _mm256_and_si256(v, nibble);
      const V hi = _mm256_and_si256(_mm256_srli_epi16(v, 4), nibble);
      const V bytes = _mm256_add_epi8(_mm256_shuffle_epi8(lut, lo), _mm256_shuffle_epi8(lut, hi));
      return _mm256_sad_epu8(bytes, zero);
    };
    int t = 0;
    for (; t + kLanes <= count; t += kLanes) {
      const V q = _mm256_or_si256(
          _mm256_or_si256(popcount4(census + t), _mm256_slli_epi64(popcount4(census + t + 4), 8)),
          _mm256_or_si256(_mm256_slli_epi64(popcount4(census + t + 8), 16),
                          _mm256_slli_epi64(popcount4(census + t + 12), 24)));
      const __m128i packed = _mm_shuffle_epi8(
          _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(q, gather)), transpose);
      const __m128i inv = _mm_loadu_si128(reinterpret_cast<const __m128i*>(invalid + t));
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + t), _mm_or_si128(packed, inv));
    }
    for (; t < count; ++t)
      out[t] = static_cast<uint8_t>(_mm_popcnt_u64(cl ^ census[t])) | invalid[t];
  }
  // Lanes are all-ones or zero (comparison results).
  static uint32_t Mask(V a) {
    const __m128i b = _mm_packs_epi16(_mm256_castsi256_si128(a), _mm256_extracti128_si256(a, 1));
    return static_cast<uint32_t>(_mm_movemask_epi8(b));
  }
};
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

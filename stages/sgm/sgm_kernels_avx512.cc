// SGM inner loops with AVX-512 (32 disparities of 16-bit saturating costs per step, VPOPCNTQ
// census costs). This file alone is compiled with the AVX-512 flags on x86; callers dispatch on
// CpuHasAvx512() at run time. Results are bit-identical to the AVX2 and portable kernels.
#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <type_traits>

#include "stages/sgm/sgm_kernels.h"

#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__) && \
    defined(__AVX512VPOPCNTDQ__)
#define SAT2DSM_SGM_AVX512 1
#include <immintrin.h>
#endif

namespace sat2dsm::stages::sgm::kernels {

#if defined(SAT2DSM_SGM_AVX512)
namespace avx512 {
namespace half {
#include "stages/sgm/sgm_kernels_avx2_ops.inc"
}  // namespace half

struct Ops {
  using V = __m512i;
  static constexpr int kWidth = 32;
  static constexpr uint32_t kAllLanes = 0xFFFFFFFFu;
  using Half = half::Ops;
  static Half::V Low(V a) { return _mm512_castsi512_si256(a); }
  static V MinLow(V a, Half::V h) {
    return _mm512_inserti64x4(a, _mm256_min_epu16(_mm512_castsi512_si256(a), h), 0);
  }
  static V Set1(uint16_t a) { return _mm512_set1_epi16(static_cast<short>(a)); }
  static V Iota() {
    alignas(64) static constexpr uint16_t k[32] = {0,  1,  2,  3,  4,  5,  6,  7,  8,  9,  10,
                                                   11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
                                                   22, 23, 24, 25, 26, 27, 28, 29, 30, 31};
    return _mm512_load_si512(k);
  }
  static V Load(const uint16_t* p) { return _mm512_loadu_si512(p); }
  static void Store(uint16_t* p, V a) { _mm512_storeu_si512(p, a); }
  // Non-temporal store of a whole line (p 64-byte aligned); Fence after the last one.
  static void StreamStore(uint16_t* p, V a) { _mm512_stream_si512(reinterpret_cast<V*>(p), a); }
  static void Fence() { _mm_sfence(); }
  static V LoadCost(const uint8_t* p) {
    return _mm512_cvtepu8_epi16(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
  }
  static V Adds(V a, V b) { return _mm512_adds_epu16(a, b); }
  static V Subs(V a, V b) { return _mm512_subs_epu16(a, b); }
  static V Add(V a, V b) { return _mm512_add_epi16(a, b); }
  static V Sub(V a, V b) { return _mm512_sub_epi16(a, b); }
  static V Min(V a, V b) { return _mm512_min_epu16(a, b); }
  static V Or(V a, V b) { return _mm512_or_si512(a, b); }
  static V AndNot(V a, V b) { return _mm512_andnot_si512(a, b); }
  static V CmpEq(V a, V b) { return _mm512_movm_epi16(_mm512_cmpeq_epi16_mask(a, b)); }
  static V Blend(V a, V b, V m) { return _mm512_mask_blend_epi16(_mm512_movepi16_mask(m), a, b); }
  static V Reverse(V a) {
    alignas(64) static constexpr uint16_t k[32] = {31, 30, 29, 28, 27, 26, 25, 24, 23, 22, 21,
                                                   20, 19, 18, 17, 16, 15, 14, 13, 12, 11, 10,
                                                   9,  8,  7,  6,  5,  4,  3,  2,  1,  0};
    return _mm512_permutexvar_epi16(_mm512_load_si512(k), a);
  }
  static uint16_t HMin(V a) {
    return Half::HMin(_mm256_min_epu16(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64(a, 1)));
  }
  static uint32_t Mask(V a) { return _mm512_movepi16_mask(a); }
  // P2Row of sgm_sweep.inc, 32 pixels at a time: |a - c| (NaN -> 255, as the scalar `step <
  // 255.0f` test; MINPS returns its second operand on NaN) truncated to 0..255, then the 256-entry
  // table read with 4 two-register word permutes selected by index bits 6 and 7.
  static constexpr bool kVectorP2 = true;
  static void P2Row(const uint16_t* table, const float* a, const float* c, int x0, int x1,
                    uint16_t* out) {
    V t[8];
    for (int i = 0; i < 8; ++i) t[i] = _mm512_loadu_si512(table + 32 * i);
    const __m512 cap = _mm512_set1_ps(255.0f);
    const __m512 magnitude = _mm512_castsi512_ps(_mm512_set1_epi32(0x7FFFFFFF));
    auto steps = [&](int x) {
      const __m512 d = _mm512_sub_ps(_mm512_loadu_ps(a + x), _mm512_loadu_ps(c + x));
      return _mm512_cvtepi32_epi16(
          _mm512_cvttps_epi32(_mm512_min_ps(_mm512_and_ps(d, magnitude), cap)));
    };
    const V bit6 = _mm512_set1_epi16(64), bit7 = _mm512_set1_epi16(128);
    int x = x0;
    for (; x + 32 <= x1; x += 32) {
      const V idx = _mm512_inserti64x4(_mm512_castsi256_si512(steps(x)), steps(x + 16), 1);
      const __mmask32 m6 = _mm512_test_epi16_mask(idx, bit6);
      const V lo = _mm512_mask_blend_epi16(m6, _mm512_permutex2var_epi16(t[0], idx, t[1]),
                                           _mm512_permutex2var_epi16(t[2], idx, t[3]));
      const V hi = _mm512_mask_blend_epi16(m6, _mm512_permutex2var_epi16(t[4], idx, t[5]),
                                           _mm512_permutex2var_epi16(t[6], idx, t[7]));
      _mm512_storeu_si512(out + x,
                          _mm512_mask_blend_epi16(_mm512_test_epi16_mask(idx, bit7), lo, hi));
    }
    for (; x < x1; ++x) {
      const float step = a[x] > c[x] ? a[x] - c[x] : c[x] - a[x];
      out[x] = table[step < 255.0f ? static_cast<int>(step) : 255];
    }
  }
  static void Prefetch(const void* p) { _mm_prefetch(static_cast<const char*>(p), _MM_HINT_T0); }
  // out[t] = popcount(cl ^ census[t]) | invalid[t]: VPOPCNTQ on 8 census words at a time, narrowed
  // to bytes with VPMOVQB; the last 1..8 words through masked loads and stores.
  static void CostRun(uint64_t cl, const uint64_t* census, const uint8_t* invalid, int count,
                      uint8_t* out) {
    const V vcl = _mm512_set1_epi64(static_cast<long long>(cl));
    int t = 0;
    for (; t + 16 <= count; t += 16) {
      const __m128i a = _mm512_cvtepi64_epi8(
          _mm512_popcnt_epi64(_mm512_xor_si512(_mm512_loadu_si512(census + t), vcl)));
      const __m128i b = _mm512_cvtepi64_epi8(
          _mm512_popcnt_epi64(_mm512_xor_si512(_mm512_loadu_si512(census + t + 8), vcl)));
      const __m128i inv = _mm_loadu_si128(reinterpret_cast<const __m128i*>(invalid + t));
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out + t),
                       _mm_or_si128(_mm_unpacklo_epi64(a, b), inv));
    }
    for (; t < count; t += 8) {
      const __mmask8 m = static_cast<__mmask8>(count - t >= 8 ? 0xFF : (1u << (count - t)) - 1);
      const __m128i a = _mm512_cvtepi64_epi8(
          _mm512_popcnt_epi64(_mm512_xor_si512(_mm512_maskz_loadu_epi64(m, census + t), vcl)));
      const __m128i inv = _mm_maskz_loadu_epi8(m, invalid + t);
      _mm_mask_storeu_epi8(out + t, m, _mm_or_si128(a, inv));
    }
  }
};
#include "stages/sgm/sgm_sweep.inc"
}  // namespace avx512

void SweepLevelAvx512(const LevelInput& in, const LevelScratch& scratch,
                      const LevelWinners& winners) {
  avx512::SweepLevelImpl(in, scratch, winners);
}
// 16 pixels per step: each neighbour's comparisons are a 16-bit mask whose halves OR that
// neighbour's bit into two 8-pixel codes (masked OR with a broadcast constant: the k-th neighbour,
// row-major with the centre skipped, is bit nb - 1 - k). Each window row ORs into its own partial
// codes (independent dependency chains), merged at the end of the row. Setting bits directly
// takes 5 operations per neighbour where shifting the codes took 7.
void CensusPaddedAvx512(const float* padded, size_t stride, int w, int h, int cw, int ch,
                        uint64_t* out) {
  const int rx = cw / 2, ry = ch / 2;
  const int nb = cw * ch - 1;
  uint64_t bit_of[64];
  for (int k = 0; k < nb; ++k) bit_of[k] = uint64_t{1} << (nb - 1 - k);
  for (int y = 0; y < h; ++y) {
    const float* centre = padded + stride * y;
    uint64_t* o = out + static_cast<size_t>(y) * w;
    for (int x = 0; x < w; x += 16) {
      const __m512 c = _mm512_loadu_ps(centre + x);
      __m512i lo = _mm512_setzero_si512(), hi = lo;
      int k = 0;
      for (int dy = -ry; dy <= ry; ++dy) {
        const float* row = padded + stride * std::clamp(y + dy, 0, h - 1) + x;
        __m512i row_lo = _mm512_setzero_si512(), row_hi = row_lo;
        for (int dx = -rx; dx <= rx; ++dx) {
          if (dx == 0 && dy == 0) continue;
          const __mmask16 m = _mm512_cmp_ps_mask(_mm512_loadu_ps(row + dx), c, _CMP_LT_OQ);
          const __m512i bit = _mm512_set1_epi64(static_cast<long long>(bit_of[k++]));
          row_lo = _mm512_mask_or_epi64(row_lo, static_cast<__mmask8>(m), row_lo, bit);
          row_hi = _mm512_mask_or_epi64(row_hi, static_cast<__mmask8>(m >> 8), row_hi, bit);
        }
        lo = _mm512_or_si512(lo, row_lo);
        hi = _mm512_or_si512(hi, row_hi);
      }
      const int left = w - x;
      _mm512_mask_storeu_epi64(o + x, left >= 8 ? 0xFF : static_cast<__mmask8>((1u << left) - 1),
                               lo);
      if (left > 8)
        _mm512_mask_storeu_epi64(
            o + x + 8, left >= 16 ? 0xFF : static_cast<__mmask8>((1u << (left - 8)) - 1), hi);
    }
  }
}
bool CpuHasAvx512() {
  static const bool has = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                          __builtin_cpu_supports("avx512vl") &&
                          __builtin_cpu_supports("avx512vpopcntdq");
  return has;
}
#else
// No AVX-512 compiler support: the AVX2 kernels serve this name (never dispatched to).
void SweepLevelAvx512(const LevelInput& in, const LevelScratch& scratch,
                      const LevelWinners& winners) {
  SweepLevel(in, scratch, winners, Isa::kAvx2);
}
void CensusPaddedAvx512(const float*, size_t, int, int, int, int, uint64_t*) {
  throw std::logic_error("sgm: AVX-512 census called in a build without AVX-512");
}
bool CpuHasAvx512() { return false; }
#endif

}  // namespace sat2dsm::stages::sgm::kernels

// The 16-lane vector operations of sgm_sweep.inc with AVX2 intrinsics, included by the AVX2
// kernels and, as their 16-lane half, by the AVX-512 kernels (each inside its own namespace).
struct Ops {
  using V = __m256i;
  static constexpr int kWidth = 16;
  static constexpr uint32_t kAllLanes = 0xFFFF;
  using Half = Ops;
  static V Low(V a) { return a; }
  static V MinLow(V a, V b) { return _mm256_min_epu16(a, b); }
  static V Set1(uint16_t a) { return _mm256_set1_epi16(static_cast<short>(a)); }
  static V Iota() {
    return _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  }
  static V Load(const uint16_t* p) { return _mm256_loadu_si256(reinterpret_cast<const V*>(p)); }
  static void Store(uint16_t* p, V a) { _mm256_storeu_si256(reinterpret_cast<V*>(p), a); }
  // Non-temporal store (p 32-byte aligned); Fence after the last one.
  static void StreamStore(uint16_t* p, V a) { _mm256_stream_si256(reinterpret_cast<V*>(p), a); }
  static void Fence() { _mm_sfence(); }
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

// Body of the fused SGM sweeps, included by sgm_kernels.cc (portable 16-lane vectors),
// sgm_kernels_avx2.cc (AVX2, 16 lanes) and sgm_kernels_avx512.cc (AVX-512BW, 32 lanes) so that
// each build inlines its own vector operations; all compute exactly the same integers. Expects in
// scope `Ops` with: V, kWidth (lanes of V: 16 or 32), kAllLanes (Mask of all lanes), Half (the
// 16-lane ops of the build; Ops itself when kWidth = 16), Low (the first 16 lanes as Half::V),
// MinLow(a, h) (a with its first 16 lanes min'ed with h, the others unchanged; only HMin of the
// result is used), Set1, Load, Store, LoadCost (kWidth bytes zero-extended to 16 bits), Adds/Subs
// (unsigned saturating), Min, Or, AndNot(a, b) = ~a & b, CmpEq (all-ones lanes), Add/Sub
// (wrapping), Blend(a, b, mask) = mask ? b : a, Reverse (lane t <-> kWidth - 1 - t), HMin, Mask
// (bit t = lane t), Iota (lane t = t), Prefetch (a hint), CostRun (see CostRow); optionally
// StreamStore (non-temporal, kWidth * 2-byte aligned) with Fence, and P2Row (kVectorP2).
//
// The volume is read twice in total: the forward sweep computes each row's census costs, runs the
// forward paths (L->R, TL, T, TR for 8 paths) in one pass and stores their sum; the backward sweep
// runs the opposite paths, adds the forward sum and takes the left and right winners per row.

// Loops over the paths of a pixel are unrolled so that their per-path state (predecessor
// pointers, broadcast minima, running minima) stays in registers instead of indexed stack arrays.
#ifndef SAT2DSM_UNROLL_PATHS
#if defined(__GNUC__) && !defined(__clang__)
#define SAT2DSM_UNROLL_PATHS _Pragma("GCC unroll 8")
#elif defined(__clang__)
#define SAT2DSM_UNROLL_PATHS _Pragma("unroll")
#else
#define SAT2DSM_UNROLL_PATHS
#endif
#endif

#ifndef SAT2DSM_ALWAYS_INLINE
#if defined(__GNUC__)
#define SAT2DSM_ALWAYS_INLINE __attribute__((always_inline))
#else
#define SAT2DSM_ALWAYS_INLINE
#endif
#endif

// Census costs of row y: kNoPartner outside the searched range or the right image, or where either
// census window touches nodata. The right row is reversed first so that each pixel's candidates
// read consecutive entries (Ops::CostRun, out[t] = popcount(cl ^ census[t]) | invalid[t]).
inline void CostRow(const LevelInput& in, const LevelScratch& b, int y) {
  const int w = in.width, wr = in.right_width;
  const size_t row = static_cast<size_t>(y) * w;
  std::reverse_copy(in.census_right + static_cast<size_t>(y) * wr,
                    in.census_right + static_cast<size_t>(y + 1) * wr, b.census_reversed);
  std::reverse_copy(in.right_invalid + static_cast<size_t>(y) * wr,
                    in.right_invalid + static_cast<size_t>(y + 1) * wr, b.invalid_reversed);
  for (int x = 0; x < w; ++x) {
    const size_t p = row + x;
    const int lo = in.lo[p], n = in.count[p];
    uint8_t* c = b.cost + in.offset[p];
    // Valid lanes: d in [dmin, dmax] and 0 <= x + shift - d < wr.
    const int k0 = std::clamp(std::max(in.dmin, x + in.shift - wr + 1) - lo, 0, n);
    const int k1 =
        in.left_invalid[p] ? k0 : std::clamp(std::min(in.dmax, x + in.shift) - lo + 1, k0, n);
    if (k0 > 0 || k1 < n) std::fill(c, c + n, kNoPartner);  // the run overwrites valid lanes
    // Lane k's right column x + shift - lo - k is reversed entry wr - 1 - x - shift + lo + k.
    const int r0 = wr - 1 - x - in.shift + lo + k0;
    Ops::CostRun(in.census_left[p], b.census_reversed + r0, b.invalid_reversed + r0, k1 - k0,
                 c + k0);
  }
}

// Adapted P2 of pixels x0..x1-1 of a row: p2_of_step[|a[x] - c[x]|] (whole grey levels, clamped to
// 255). Scalar on purpose: a vectorised version needs gathers, slower than this loop on AVX2 CPUs.
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((optimize("no-tree-vectorize")))
#endif
inline void
P2Row(const uint16_t* p2_of_step, const float* a, const float* c, int x0, int x1, uint16_t* out) {
  for (int x = x0; x < x1; ++x) {
    const float step = a[x] > c[x] ? a[x] - c[x] : c[x] - a[x];
    out[x] = p2_of_step[step < 255.0f ? static_cast<int>(step) : 255];
  }
}

// P2Row through Ops::P2Row where the build has one (kVectorP2: AVX-512 table lookups, same values).
template <class O>
inline void RowP2(const uint16_t* p2_of_step, const float* a, const float* c, int x0, int x1,
                  uint16_t* out) {
  if constexpr (requires { O::kVectorP2; })
    O::P2Row(p2_of_step, a, c, x0, x1, out);
  else
    P2Row(p2_of_step, a, c, x0, x1, out);
}

// Non-temporal stores where the build has them (Ops::StreamStore to a kWidth * 2-byte aligned
// address, Ops::Fence after the last one), else ordinary stores.
template <class O>
inline void StoreStreamed(uint16_t* p, typename O::V a) {
  if constexpr (requires { O::StreamStore(p, a); })
    O::StreamStore(p, a);
  else
    O::Store(p, a);
}
// Whether the first step of a pixel and its first path skip the min with kInfinity and the add
// of 0. Not in builds whose lanes are plain arrays (Ops::kPlainArrays, the portable build): GCC
// stops vectorising their loops when the step has two forms (5x slower, measured).
template <class O>
constexpr bool PeelsFirstStep() {
  return !requires { O::kPlainArrays; };
}
template <class O>
inline void FenceStreams() {
  if constexpr (requires { O::Fence(); }) O::Fence();
}

// Forward path steps (dx, dy) for 2, 4 and 8 forward directions (4, 8, 16 paths); compile-time so
// that each direction's addressing folds into the unrolled loops. sgm.cc passes the same set.
template <int ND>
struct PathSet;
template <>
struct PathSet<2> {
  static constexpr int dx[2] = {1, 0}, dy[2] = {0, 1};
};
template <>
struct PathSet<4> {
  static constexpr int dx[4] = {1, 1, 0, -1}, dy[4] = {0, 1, 1, 1};
};
template <>
struct PathSet<8> {
  static constexpr int dx[8] = {1, 1, 0, -1, 2, 1, -1, -2}, dy[8] = {0, 1, 1, 1, 1, 2, 2, 1};
};

// Vectors the path steps of one width use (set once per level: the portable build does not hoist
// its Set1 loops out of the pixel loop by itself).
template <class O>
struct StepConstants {
  explicit StepConstants(const LevelInput& in)
      : p1(O::Set1(in.p1)),
        none(O::Set1(kNoPartner)),
        bad(O::Set1(in.bad_cost)),
        zero(O::Set1(0)),
        iota(O::Iota()) {}
  typename O::V p1, none, bad, zero, iota;
};

// kUniform: every pixel has the same range (single level, or a coarsest level), so pixels sit at a
// fixed stride in the rings with one shared guard between neighbours, guards are written once and
// predecessors are always read in place.
template <int ND, bool kUniform>
void SweepLevelT(const LevelInput& in, const LevelScratch& b, const LevelWinners& win) {
  using V = typename Ops::V;
  using H = typename Ops::Half;  // 16 lanes (Ops itself in the 16-lane builds)
  using HV = typename H::V;
  const int w = in.width, h = in.height, wr = in.right_width;
  const size_t slot = LineSlot(in.max_count);  // horizontal path buffer of one pixel
  const size_t frame = static_cast<size_t>(in.max_count) + 2;
  const V vinf = Ops::Set1(kInfinity);
  const StepConstants<Ops> wide(in);
  const StepConstants<H> narrow(in);
  const HV hnone = H::Set1(kNoPartner);
  const HV htwo = H::Set1(2);
  const HV hiota = H::Iota();
  // Horizontal paths keep two pixels (ping-pong by column parity), the others rings of kRing
  // rows: the current one and the largest dy before it (2 rows for 4 and 8 paths, 3 for 16;
  // sgm.cc allocates as many).
  using P = PathSet<ND>;
  auto horizontal = [](int k) constexpr { return P::dy[k] == 0; };
  constexpr int kRing = 1 + *std::max_element(P::dy, P::dy + ND);
  uint16_t* ring_of[ND];
  uint16_t* line_of[ND];
  SAT2DSM_UNROLL_PATHS
  for (int k = 0, r = 0; k < ND; ++k) {
    ring_of[k] = horizontal(k) ? nullptr : b.rows + static_cast<size_t>(r++) * kRing * b.ring_row;
    line_of[k] = b.line + static_cast<size_t>(k) * 2 * slot + kLineEntries;
  }
  const int un = in.count[0];  // kUniform: the common count
  // kUniform: pixel pitch in the rings, whole lines with at least one guard entry between pixels,
  // so that every step's store and its predecessor vector start on a line (80 -> 96 entries at
  // D = 64). Pitch <= un + kLineEntries and the lead of kLineEntries fit in sgm.cc's ring_row
  // (max_row + (2 w + 2) kGuard).
  const size_t stride = RoundUpToLine(static_cast<size_t>(un) + 1);
  static_assert(kLineEntries <= 2 * kGuard, "uniform rings fit in ring_row");
  if constexpr (kUniform) {
    // Only the guards are ever read without being written first: pixel x's costs sit at
    // kLineEntries + x * stride, so the guards are the stride - un entries before that, x = 0..w
    // (filling the whole rings wrote 6x as many entries at D = 64, 0.8 MB per call on Cones).
    int r = 0;
    SAT2DSM_UNROLL_PATHS
    for (int k = 0; k < ND; ++k) r += horizontal(k) ? 0 : 1;
    for (int i = 0; i < kRing * r; ++i) {
      uint16_t* ring = b.rows + static_cast<size_t>(i) * b.ring_row;
      for (int x = 0; x <= w; ++x)
        std::fill(ring + kLineEntries + x * stride - (stride - un),
                  ring + kLineEntries + x * stride, kInfinity);
    }
    std::fill(b.line, b.line + static_cast<size_t>(ND) * 2 * slot, kInfinity);
  }
  // Uniform levels with whole steps stream the forward sums to the volume with non-temporal
  // stores: whole aligned lines that the backward sweep reads a long time later, so no read for
  // ownership of lines from memory and no eviction of the rings from the caches.
  const bool stream = kUniform && un % Ops::kWidth == 0 &&
                      reinterpret_cast<uintptr_t>(b.forward) % (2 * Ops::kWidth) == 0;
  uint16_t* cur_ring[ND];
  uint16_t* cur_min[ND];
  const uint16_t* q_ring[ND] = {};
  const uint16_t* q_min[ND] = {};
  int64_t q_row[ND] = {};
  uint32_t q_row_off[ND] = {};
  int step_x[ND] = {};
  bool has_q_row[ND] = {};
  auto pass = [&](auto direction) {
    constexpr bool forward = decltype(direction)::value;
    constexpr int sign = forward ? 1 : -1;
    for (int iy = 0; iy < h; ++iy) {
      const int y = forward ? iy : h - 1 - iy;
      const int64_t row = static_cast<int64_t>(y) * w;
      const uint32_t row_off = in.offset[row];
      if constexpr (forward) {
        CostRow(in, b, y);
      } else {
        std::fill(b.best_right, b.best_right + wr + 2 * kRightPad, kInfinity);
        std::fill(b.right_row, b.right_row + wr + 2 * kRightPad, kNoRightDisparity);
      }
      SAT2DSM_UNROLL_PATHS
      for (int k = 0; k < ND; ++k) {
        uint16_t* mins = b.mins + static_cast<size_t>(k) * 3 * w;
        cur_min[k] = mins + static_cast<size_t>(y % kRing) * w;
        cur_ring[k] =
            horizontal(k) ? nullptr : ring_of[k] + static_cast<size_t>(y % kRing) * b.ring_row;
        const int qy = y - sign * P::dy[k];
        step_x[k] = sign * P::dx[k];
        has_q_row[k] = qy >= 0 && qy < h;
        if (has_q_row[k]) {
          q_ring[k] =
              horizontal(k) ? nullptr : ring_of[k] + static_cast<size_t>(qy % kRing) * b.ring_row;
          q_min[k] = mins + static_cast<size_t>(qy % kRing) * w;
          q_row[k] = static_cast<int64_t>(qy) * w;
          q_row_off[k] = in.offset[q_row[k]];
          // Adapted P2 of the whole row for this direction (independent iterations, no chain).
          uint16_t* p2r = b.p2_rows + static_cast<size_t>(k) * w;
          const float* iy_row = in.image + row;
          const float* iq_row = in.image + q_row[k] - step_x[k];
          const int x0 = std::max(0, step_x[k]), x1 = std::min(w, w + step_x[k]);
          RowP2<Ops>(in.p2_of_step, iy_row, iq_row, x0, x1, p2r);
        }
      }
      for (int ix = 0; ix < w; ++ix) {
        const int x = forward ? ix : w - 1 - ix;
        const int64_t p = row + x;
        const int lo = kUniform ? in.lo[0] : in.lo[p];
        const int n = kUniform ? un : in.count[p];
        const uint8_t* c = b.cost + in.offset[p];
        uint16_t* fw = b.forward + in.offset[p];
        const size_t pos = kUniform
                               ? kLineEntries + static_cast<size_t>(x) * stride
                               : in.offset[p] - row_off + (2 * static_cast<size_t>(x) + 1) * kGuard;
        const uint16_t* prev[ND];
        uint16_t* out[ND];
        V vmin_prev[ND], vjump[ND], vbest[ND];
        SAT2DSM_UNROLL_PATHS
        for (int k = 0; k < ND; ++k) {
          const int qx = x - step_x[k];
          out[k] =
              horizontal(k) ? line_of[k] + static_cast<size_t>(x & 1) * slot : cur_ring[k] + pos;
          // Path start: L = C (zero predecessor, minimum 0, P2 = p2_max). The minimum and P2 are
          // broadcast straight from memory and added in vector registers (fewer uops than
          // scalar loads, a scalar saturating add and two register broadcasts).
          prev[k] = b.zeros;
          const uint16_t* min_prev = b.zeros;
          const uint16_t* p2 = &in.p2_max;
          // A predecessor of no data restarts the path as the image border does.
          const bool has_q = has_q_row[k] && qx >= 0 && qx < w &&
                             (!in.left_valid || in.left_valid[q_row[k] + qx] != 0);
          if (kUniform && has_q) {
            prev[k] =
                (horizontal(k) ? line_of[k] + static_cast<size_t>(qx & 1) * slot
                               : q_ring[k] + kLineEntries + static_cast<size_t>(qx) * stride) -
                1;
            min_prev = q_min[k] + qx;
            p2 = b.p2_rows + static_cast<size_t>(k) * w + x;
          } else if (!kUniform && has_q) {
            const int64_t q = q_row[k] + qx;
            const int qlo = in.lo[q], qn = in.count[q];
            const uint16_t* lq = horizontal(k)
                                     ? line_of[k] + static_cast<size_t>(qx & 1) * slot
                                     : q_ring[k] + (in.offset[q] - q_row_off[k] +
                                                    (2 * static_cast<size_t>(qx) + 1) * kGuard);
            min_prev = q_min[k] + qx;
            p2 = b.p2_rows + static_cast<size_t>(k) * w + x;
            if (lo >= qlo - kGuard + 1 && lo + n <= qlo + qn + kGuard - 1) {
              // This pixel's frame lies within q's range plus its kInfinity guards: read in place.
              prev[k] = lq + (lo - qlo) - 1;
            } else {
              // Predecessor costs in this pixel's frame: f[i] is disparity lo - 1 + i.
              uint16_t* f = b.framed + static_cast<size_t>(k) * frame;
              const int d0 = std::max(lo - 1, qlo), d1 = std::min(lo + n, qlo + qn - 1);
              if (d1 < d0) {
                std::fill(f, f + n + 2, kInfinity);
              } else {
                std::fill(f, f + (d0 - lo + 1), kInfinity);
                std::copy(lq + (d0 - qlo), lq + (d1 - qlo) + 1, f + (d0 - lo + 1));
                std::fill(f + (d1 - lo + 2), f + n + 2, kInfinity);
              }
              prev[k] = f;
            }
          }
          vmin_prev[k] = Ops::Set1(*min_prev);
          vjump[k] = Ops::Adds(vmin_prev[k], Ops::Set1(*p2));  // min(mp + p2, 0xFFFF)
          vbest[k] = vinf;
          static_assert(kGuard == kLanes, "one vector of guards on each side");
          if constexpr (!kUniform) {
            H::Store(out[k] - kGuard, H::Set1(kInfinity));
            H::Store(out[k] + n, H::Set1(kInfinity));
          }
        }
        V vtot_best = vinf;
        uint16_t* tot = b.row_total + (in.offset[p] - row_off);
        // The backward sweep walks the volumes downwards: fetch a few pixels ahead.
        if (!forward && p >= 4) {
          const uint32_t ahead = in.offset[p - 4];
          for (int j = 0; j < n; j += 32) Ops::Prefetch(b.forward + ahead + j);
          for (int j = 0; j < n; j += 64) Ops::Prefetch(b.cost + ahead + j);
        }
        // One step of O::kWidth disparities from candidate j (O = Ops, or its 16-lane Half for the
        // last 16 candidates of a wide build when n is an odd multiple of 16). kFirst: the first
        // step of the pixel, which sets the running minima instead of min'ing into them.
        auto step = [&]<class O, bool kFirst>(int j, const typename O::V* min_prev,
                                              const typename O::V* jump, typename O::V* best,
                                              typename O::V& tot_best) SAT2DSM_ALWAYS_INLINE {
          using W = typename O::V;
          const StepConstants<O>& kc = [&]() -> const StepConstants<O>& {
            if constexpr (std::is_same_v<O, Ops>)
              return wide;
            else
              return narrow;
          }();
          const W p1v = kc.p1;
          const W c16 = O::LoadCost(c + j);
          const W invalid = O::CmpEq(c16, kc.none);
          const W cv = O::Min(c16, kc.bad);
          W acc = kc.zero;
          SAT2DSM_UNROLL_PATHS
          for (int k = 0; k < ND; ++k) {
            const uint16_t* pk = prev[k] + j;
            // min(a + p1, b + p1) == min(a, b) + p1 under saturation (one add instead of two).
            const W m = O::Min(O::Min(O::Load(pk + 1), jump[k]),
                               O::Adds(O::Min(O::Load(pk), O::Load(pk + 2)), p1v));
            const W l = O::Adds(cv, O::Subs(m, min_prev[k]));
            O::Store(out[k] + j, l);
            // min(kInfinity, l) = l and 0 + l = l: no operation for a first step or path.
            best[k] = kFirst ? l : O::Min(best[k], l);
            acc = PeelsFirstStep<Ops>() && k == 0 ? l : O::Adds(acc, l);
          }
          if constexpr (forward) {
            if (stream)
              StoreStreamed<O>(fw + j, acc);
            else
              O::Store(fw + j, acc);
          } else {
            const W total = O::Adds(O::Load(fw + j), acc);
            O::Store(tot + j, total);
            const W masked = O::Or(total, invalid);  // kInfinity: never a winner
            tot_best = kFirst ? masked : O::Min(tot_best, masked);
            if (O::Mask(invalid) == O::kAllLanes) return;  // no right partner in this step
            // Right winner. best_right and right_row hold the row's right columns in reverse
            // order (entry i is column wr - 1 - i), so lane t of this step (column x + shift - lo
            // - j - t) is entry r0 + t: consecutive lanes, no permutes. Ties go to the smallest
            // left column, i.e. the last one in this right-to-left sweep: `<=`.
            const int r0 = wr - 1 - x - in.shift + lo + j;
            uint16_t* br = b.best_right + kRightPad + r0;
            uint16_t* dr = reinterpret_cast<uint16_t*>(b.right_row + kRightPad + r0);
            const W nb = O::Min(masked, O::Load(br));
            const W take = O::AndNot(invalid, O::CmpEq(nb, masked));
            O::Store(br, nb);
            const W dv = O::Add(O::Set1(static_cast<uint16_t>(lo + j)), kc.iota);
            O::Store(dr, O::Blend(O::Load(dr), dv, take));
          }
        };
        int j = 0;
        if (PeelsFirstStep<Ops>() && n >= Ops::kWidth) {
          step.template operator()<Ops, true>(0, vmin_prev, vjump, vbest, vtot_best);
          j = Ops::kWidth;
        }
        for (; j + Ops::kWidth <= n; j += Ops::kWidth)
          step.template operator()<Ops, false>(j, vmin_prev, vjump, vbest, vtot_best);
        uint16_t best = kInfinity;  // least aggregated cost (backward sweep)
        bool reduced = false;       // minima already taken from the 16-lane registers
        if constexpr (Ops::kWidth > kLanes) {
          if (j < n) {
            HV hmin_prev[ND], hjump[ND], hbest[ND];
            SAT2DSM_UNROLL_PATHS
            for (int k = 0; k < ND; ++k) {
              hmin_prev[k] = Ops::Low(vmin_prev[k]);
              hjump[k] = Ops::Low(vjump[k]);
              hbest[k] = H::Set1(kInfinity);
            }
            HV htot_best = H::Set1(kInfinity);
            if (j == 0)
              step.template operator()<H, true>(j, hmin_prev, hjump, hbest, htot_best);
            else
              step.template operator()<H, false>(j, hmin_prev, hjump, hbest, htot_best);
            if (j == 0) {
              // n = 16: the wide registers were never used; reduce the 16-lane ones directly.
              SAT2DSM_UNROLL_PATHS
              for (int k = 0; k < ND; ++k) cur_min[k][x] = H::HMin(hbest[k]);
              if constexpr (!forward) best = H::HMin(htot_best);
              reduced = true;
            } else {
              SAT2DSM_UNROLL_PATHS
              for (int k = 0; k < ND; ++k) vbest[k] = Ops::MinLow(vbest[k], hbest[k]);
              vtot_best = Ops::MinLow(vtot_best, htot_best);
            }
          }
        }
        if (!reduced) {
          SAT2DSM_UNROLL_PATHS
          for (int k = 0; k < ND; ++k) cur_min[k][x] = Ops::HMin(vbest[k]);
          if constexpr (!forward) best = Ops::HMin(vtot_best);
        }
        if constexpr (!forward) b.row_best[x] = best;
      }
      // Left winners of the row, after the row: the aggregated costs they read back were stored
      // by the steps just before, and reading them back per pixel had to wait for those stores
      // (a whole-vector store read in halves and single entries); a row later they are in cache.
      if constexpr (!forward) {
        for (int x = 0; x < w; ++x) {
          const int64_t p = row + x;
          const uint16_t best = b.row_best[x];
          // Left winner: the first (smallest) disparity with the least aggregated cost.
          if (best == kInfinity) {
            win.disparity[p] = kNoDisparity;
            continue;
          }
          const int lo = kUniform ? in.lo[0] : in.lo[p];
          const int n = kUniform ? un : in.count[p];
          const uint8_t* c = b.cost + in.offset[p];
          const uint16_t* tot = b.row_total + (in.offset[p] - row_off);
          const HV vb = H::Set1(best);
          int kb = 0;
          for (int j = 0; j < n; j += kLanes) {
            const HV masked = H::Or(H::Load(tot + j), H::CmpEq(H::LoadCost(c + j), hnone));
            const uint32_t m = H::Mask(H::CmpEq(masked, vb));
            if (m) {
              kb = j + __builtin_ctz(m);
              break;
            }
          }
          win.disparity[p] = lo + kb;
          win.cost[p] = best;
          win.below[p] = kb > 0 ? tot[kb - 1] : 0;
          win.above[p] = kb + 1 < n ? tot[kb + 1] : 0;
          if (in.want_second) {
            // Best cost outside the winner's +-1 neighbourhood (lane index - (kb - 1) <= 2
            // excluded).
            HV vs = H::Set1(kInfinity);
            for (int j = 0; j < n; j += kLanes) {
              const HV masked = H::Or(H::Load(tot + j), H::CmpEq(H::LoadCost(c + j), hnone));
              const HV t = H::Add(H::Set1(static_cast<uint16_t>(j - kb + 1)), hiota);
              vs = H::Min(vs, H::Or(masked, H::CmpEq(H::Min(t, htwo), t)));
            }
            win.second[p] = H::HMin(vs);
          }
        }
      }
      if (!forward)
        std::reverse_copy(b.right_row + kRightPad, b.right_row + kRightPad + wr,
                          win.right + static_cast<size_t>(y) * wr);
    }
  };
  pass(std::true_type{});
  if (stream) FenceStreams<Ops>();
  pass(std::false_type{});
}

template <bool kUniform>
void SweepLevelU(const LevelInput& in, const LevelScratch& b, const LevelWinners& win) {
  switch (in.num_dirs) {
    case 2:
      SweepLevelT<2, kUniform>(in, b, win);
      return;
    case 4:
      SweepLevelT<4, kUniform>(in, b, win);
      return;
    case 8:
      SweepLevelT<8, kUniform>(in, b, win);
      return;
    default:
      throw std::invalid_argument("sgm kernels: 2, 4 or 8 forward directions");
  }
}

template <int ND>
bool IsPathSet(const LevelInput& in) {
  for (int k = 0; k < ND; ++k)
    if (in.dirs[k][0] != PathSet<ND>::dx[k] || in.dirs[k][1] != PathSet<ND>::dy[k]) return false;
  return true;
}

inline void SweepLevelImpl(const LevelInput& in, const LevelScratch& b, const LevelWinners& win) {
  const bool known = in.num_dirs == 2   ? IsPathSet<2>(in)
                     : in.num_dirs == 4 ? IsPathSet<4>(in)
                     : in.num_dirs == 8 ? IsPathSet<8>(in)
                                        : false;
  if (!known) throw std::invalid_argument("sgm kernels: unknown path set");
  if (in.uniform)
    SweepLevelU<true>(in, b, win);
  else
    SweepLevelU<false>(in, b, win);
}

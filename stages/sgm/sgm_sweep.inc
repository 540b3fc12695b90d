// Body of the fused SGM sweeps, included by sgm_kernels.cc (portable 16-lane vectors) and
// sgm_kernels_avx2.cc (AVX2) so that each build inlines its own vector operations; both compute
// exactly the same integers. Expects in scope `Ops` with: V, Set1, Load, Store, LoadCost (16
// bytes zero-extended to 16 bits), Adds/Subs (unsigned saturating), Min, Or, AndNot(a, b) = ~a & b,
// CmpEq (all-ones lanes), Add/Sub (wrapping), Blend(a, b, mask) = mask ? b : a, Reverse (lane t
// <-> 15 - t), HMin, Mask (bit t = lane t), Iota (lane t = t), Prefetch (a hint), CostRun (see
// CostRow).
//
// The volume is read twice in total: the forward sweep computes each row's census costs, runs the
// forward paths (L->R, TL, T, TR for 8 paths) in one pass and stores their sum; the backward sweep
// runs the opposite paths, adds the forward sum and takes the left and right winners per row.

inline uint16_t AddSat16(uint32_t a, uint32_t b) {
  return static_cast<uint16_t>(std::min<uint32_t>(a + b, 0xFFFF));
}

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
    std::fill(c, c + k0, kNoPartner);
    // Lane k's right column x + shift - lo - k is reversed entry wr - 1 - x - shift + lo + k.
    const int r0 = wr - 1 - x - in.shift + lo + k0;
    Ops::CostRun(in.census_left[p], b.census_reversed + r0, b.invalid_reversed + r0, k1 - k0,
                 c + k0);
    std::fill(c + k1, c + n, kNoPartner);
  }
}

// Adapted P2 of pixels x0..x1-1 of a row: p2_of_step[|a[x] - c[x]|] (whole grey levels, clamped to
// 255). Scalar on purpose: a vectorised version needs gathers, slower than this loop on AVX2 CPUs.
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((optimize("no-tree-vectorize")))
#endif
inline void P2Row(const uint16_t* p2_of_step, const float* a, const float* c, int x0, int x1,
                  uint16_t* out) {
  for (int x = x0; x < x1; ++x) {
    const float step = a[x] > c[x] ? a[x] - c[x] : c[x] - a[x];
    out[x] = p2_of_step[step < 255.0f ? static_cast<int>(step) : 255];
  }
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

// kUniform: every pixel has the same range (single level, or a coarsest level), so pixels sit at a
// fixed stride in the rings with one shared guard between neighbours, guards are written once and
// predecessors are always read in place.
template <int ND, bool kUniform>
void SweepLevelT(const LevelInput& in, const LevelScratch& b, const LevelWinners& win) {
  using V = typename Ops::V;
  const int w = in.width, h = in.height, wr = in.right_width;
  const size_t slot = static_cast<size_t>(in.max_count) + 2 * kGuard;  // horizontal path buffer
  const size_t frame = static_cast<size_t>(in.max_count) + 2;
  const V vp1 = Ops::Set1(in.p1);
  const V vinf = Ops::Set1(kInfinity);
  const V vbad = Ops::Set1(in.bad_cost);
  const V vnone = Ops::Set1(kNoPartner);
  const V vzero = Ops::Set1(0);
  const V vtwo = Ops::Set1(2);
  const V iota = Ops::Iota();
  // Horizontal paths keep two pixels (ping-pong by column parity), the others rings of 3 rows.
  using P = PathSet<ND>;
  auto horizontal = [](int k) constexpr { return P::dy[k] == 0; };
  uint16_t* ring_of[ND];
  uint16_t* line_of[ND];
  for (int k = 0, r = 0; k < ND; ++k) {
    ring_of[k] = horizontal(k) ? nullptr : b.rows + static_cast<size_t>(r++) * 3 * b.ring_row;
    line_of[k] = b.line + static_cast<size_t>(k) * 2 * slot + kGuard;
  }
  const int un = in.count[0];                       // kUniform: the common count
  const size_t stride = static_cast<size_t>(un) + kGuard;  // kUniform: pixel pitch in the rings
  if constexpr (kUniform) {
    int r = 0;
    for (int k = 0; k < ND; ++k) r += horizontal(k) ? 0 : 1;
    std::fill(b.rows, b.rows + static_cast<size_t>(r) * 3 * b.ring_row, kInfinity);
    std::fill(b.line, b.line + static_cast<size_t>(ND) * 2 * slot, kInfinity);
  }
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
        std::fill(b.best_right, b.best_right + wr + 2 * kLanes, kInfinity);
        std::fill(b.right_row, b.right_row + wr + 2 * kLanes, kNoRightDisparity);
      }
      for (int k = 0; k < ND; ++k) {
        uint16_t* mins = b.mins + static_cast<size_t>(k) * 3 * w;
        cur_min[k] = mins + static_cast<size_t>(y % 3) * w;
        cur_ring[k] = horizontal(k) ? nullptr : ring_of[k] + static_cast<size_t>(y % 3) * b.ring_row;
        const int qy = y - sign * P::dy[k];
        step_x[k] = sign * P::dx[k];
        has_q_row[k] = qy >= 0 && qy < h;
        if (has_q_row[k]) {
          q_ring[k] =
              horizontal(k) ? nullptr : ring_of[k] + static_cast<size_t>(qy % 3) * b.ring_row;
          q_min[k] = mins + static_cast<size_t>(qy % 3) * w;
          q_row[k] = static_cast<int64_t>(qy) * w;
          q_row_off[k] = in.offset[q_row[k]];
          // Adapted P2 of the whole row for this direction (independent iterations, no chain).
          uint16_t* p2r = b.p2_rows + static_cast<size_t>(k) * w;
          const float* iy_row = in.image + row;
          const float* iq_row = in.image + q_row[k] - step_x[k];
          const int x0 = std::max(0, step_x[k]), x1 = std::min(w, w + step_x[k]);
          P2Row(in.p2_of_step, iy_row, iq_row, x0, x1, p2r);
        }
      }
      for (int ix = 0; ix < w; ++ix) {
        const int x = forward ? ix : w - 1 - ix;
        const int64_t p = row + x;
        const int lo = kUniform ? in.lo[0] : in.lo[p];
        const int n = kUniform ? un : in.count[p];
        const uint8_t* c = b.cost + in.offset[p];
        uint16_t* fw = b.forward + in.offset[p];
        const size_t pos = kUniform ? kGuard + static_cast<size_t>(x) * stride
                                    : in.offset[p] - row_off + (2 * static_cast<size_t>(x) + 1) * kGuard;
        const uint16_t* prev[ND];
        uint16_t* out[ND];
        V vmin_prev[ND], vjump[ND], vbest[ND];
        for (int k = 0; k < ND; ++k) {
          const int qx = x - step_x[k];
          out[k] = horizontal(k) ? line_of[k] + static_cast<size_t>(x & 1) * slot : cur_ring[k] + pos;
          prev[k] = b.zeros;  // path start: L = C
          uint16_t min_prev = 0, p2 = in.p2_max;
          if (kUniform && has_q_row[k] && qx >= 0 && qx < w) {
            prev[k] = (horizontal(k) ? line_of[k] + static_cast<size_t>(qx & 1) * slot
                                     : q_ring[k] + kGuard + static_cast<size_t>(qx) * stride) -
                      1;
            min_prev = q_min[k][qx];
            p2 = b.p2_rows[static_cast<size_t>(k) * w + x];
          } else if (!kUniform && has_q_row[k] && qx >= 0 && qx < w) {
            const int64_t q = q_row[k] + qx;
            const int qlo = in.lo[q], qn = in.count[q];
            const uint16_t* lq =
                horizontal(k)
                    ? line_of[k] + static_cast<size_t>(qx & 1) * slot
                    : q_ring[k] + (in.offset[q] - q_row_off[k] +
                                   (2 * static_cast<size_t>(qx) + 1) * kGuard);
            min_prev = q_min[k][qx];
            p2 = b.p2_rows[static_cast<size_t>(k) * w + x];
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
          vmin_prev[k] = Ops::Set1(min_prev);
          vjump[k] = Ops::Set1(AddSat16(min_prev, p2));
          vbest[k] = vinf;
          static_assert(kGuard == kLanes, "one vector of guards on each side");
          if constexpr (!kUniform) {
            Ops::Store(out[k] - kGuard, vinf);
            Ops::Store(out[k] + n, vinf);
          }
        }
        V vtot_best = vinf;
        uint16_t* tot = b.row_total + (in.offset[p] - row_off);
        // Right column of lane 15 of the first step; lane t of step j is column xr_top - j + 15 - t.
        const int xr_top = x + in.shift - lo - (kLanes - 1);
        // The backward sweep walks the volumes downwards: fetch a few pixels ahead.
        if (!forward && p >= 4) {
          const uint32_t ahead = in.offset[p - 4];
          for (int j = 0; j < n; j += 32) Ops::Prefetch(b.forward + ahead + j);
          for (int j = 0; j < n; j += 64) Ops::Prefetch(b.cost + ahead + j);
        }
        for (int j = 0; j < n; j += kLanes) {
          const V c16 = Ops::LoadCost(c + j);
          const V invalid = Ops::CmpEq(c16, vnone);
          const V cv = Ops::Min(c16, vbad);
          V acc = vzero;
          for (int k = 0; k < ND; ++k) {
            const uint16_t* pk = prev[k] + j;
            const V m = Ops::Min(Ops::Min(Ops::Load(pk + 1), Ops::Adds(Ops::Load(pk), vp1)),
                                 Ops::Min(Ops::Adds(Ops::Load(pk + 2), vp1), vjump[k]));
            const V l = Ops::Adds(cv, Ops::Subs(m, vmin_prev[k]));
            Ops::Store(out[k] + j, l);
            vbest[k] = Ops::Min(vbest[k], l);
            acc = Ops::Adds(acc, l);
          }
          if (forward) {
            Ops::Store(fw + j, acc);
            continue;
          }
          const V total = Ops::Adds(Ops::Load(fw + j), acc);
          Ops::Store(tot + j, total);
          const V masked = Ops::Or(total, invalid);  // kInfinity: never a winner
          vtot_best = Ops::Min(vtot_best, masked);
          if (Ops::Mask(invalid) == 0xFFFF) continue;  // no right partner in this step
          // Right winner (reversed lanes are consecutive right columns from xr0). Ties go to the
          // smallest left column, i.e. the last one in this right-to-left sweep: `<=`.
          const int xr0 = xr_top - j;
          uint16_t* br = b.best_right + kLanes + xr0;
          uint16_t* dr = reinterpret_cast<uint16_t*>(b.right_row + kLanes + xr0);
          const V rev = Ops::Reverse(masked);
          const V nb = Ops::Min(rev, Ops::Load(br));
          const V take = Ops::AndNot(Ops::Reverse(invalid), Ops::CmpEq(nb, rev));
          Ops::Store(br, nb);
          const V dv = Ops::Sub(Ops::Set1(static_cast<uint16_t>(lo + j + kLanes - 1)), iota);
          Ops::Store(dr, Ops::Blend(Ops::Load(dr), dv, take));
        }
        for (int k = 0; k < ND; ++k) cur_min[k][x] = Ops::HMin(vbest[k]);
        if (forward) continue;
        // Left winner: the first (smallest) disparity with the least aggregated cost.
        const uint16_t best = Ops::HMin(vtot_best);
        if (best == kInfinity) {
          win.disparity[p] = kNoDisparity;
          continue;
        }
        const V vb = Ops::Set1(best);
        int kb = 0;
        for (int j = 0; j < n; j += kLanes) {
          const V masked = Ops::Or(Ops::Load(tot + j), Ops::CmpEq(Ops::LoadCost(c + j), vnone));
          const uint32_t m = Ops::Mask(Ops::CmpEq(masked, vb));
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
          // Best cost outside the winner's +-1 neighbourhood (lane index - (kb - 1) <= 2 excluded).
          V vs = vinf;
          for (int j = 0; j < n; j += kLanes) {
            const V masked = Ops::Or(Ops::Load(tot + j), Ops::CmpEq(Ops::LoadCost(c + j), vnone));
            const V t = Ops::Add(Ops::Set1(static_cast<uint16_t>(j - kb + 1)), iota);
            vs = Ops::Min(vs, Ops::Or(masked, Ops::CmpEq(Ops::Min(t, vtwo), t)));
          }
          win.second[p] = Ops::HMin(vs);
        }
      }
      if (!forward)
        std::copy(b.right_row + kLanes, b.right_row + kLanes + wr,
                  win.right + static_cast<size_t>(y) * wr);
    }
  };
  pass(std::true_type{});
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

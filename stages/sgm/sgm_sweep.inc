// Body of the SGM path sweeps, included by sgm_kernels.cc (portable kernel) and
// sgm_kernels_avx2.cc (AVX2 kernel) so the per-pixel kernel inlines into the loops of each.
// Expects `AggregatePixel(cost, prev, min_prev, p1, p2, n, out, sum)` and `Volume`,
// `PathBuffers`, `kInfinity`, `kGuard` in scope.

inline void SweepImpl(const Volume& v, const float* image, const int (*dirs)[2], int nd,
                      uint16_t p1, const uint16_t* p2_of_step, uint16_t p2_max,
                      const PathBuffers& b) {
  const int w = v.width, h = v.height;
  constexpr int kMaxDirs = 8;
  uint16_t* cur_ring[kMaxDirs];
  uint16_t* cur_min[kMaxDirs];
  const uint16_t* q_ring[kMaxDirs];
  const uint16_t* q_min[kMaxDirs];
  int64_t q_row[kMaxDirs];
  uint32_t q_row_off[kMaxDirs];
  int step_x[kMaxDirs];
  for (int sign : {1, -1}) {
    for (int iy = 0; iy < h; ++iy) {
      const int y = sign > 0 ? iy : h - 1 - iy;
      const int64_t row = static_cast<int64_t>(y) * w;
      const uint32_t row_off = v.offset[row];
      for (int k = 0; k < nd; ++k) {
        uint16_t* ring = b.rows + static_cast<size_t>(k) * 3 * b.ring_row;
        uint16_t* mins = b.mins + static_cast<size_t>(k) * 3 * w;
        cur_ring[k] = ring + static_cast<size_t>(y % 3) * b.ring_row;
        cur_min[k] = mins + static_cast<size_t>(y % 3) * w;
        const int qy = y - sign * dirs[k][1];
        step_x[k] = sign * dirs[k][0];
        if (qy >= 0 && qy < h) {
          q_ring[k] = ring + static_cast<size_t>(qy % 3) * b.ring_row;
          q_min[k] = mins + static_cast<size_t>(qy % 3) * w;
          q_row[k] = static_cast<int64_t>(qy) * w;
          q_row_off[k] = v.offset[q_row[k]];
        } else {
          q_ring[k] = nullptr;
        }
      }
      for (int ix = 0; ix < w; ++ix) {
        const int x = sign > 0 ? ix : w - 1 - ix;
        const int64_t p = row + x;
        const int lo = v.lo[p], n = v.count[p];
        const uint8_t* c = v.cost + v.offset[p];
        uint16_t* s = v.sum + v.offset[p];
        const float ip = image[p];
        const size_t pos = v.offset[p] - row_off + (2 * static_cast<size_t>(x) + 1) * kGuard;
        for (int k = 0; k < nd; ++k) {
          const int qx = x - step_x[k];
          uint16_t* out = cur_ring[k] + pos;
          const uint16_t* prev = b.zeros;  // path start: L = C
          uint16_t min_prev = 0, p2 = p2_max;
          if (q_ring[k] && qx >= 0 && qx < w) {
            const int64_t q = q_row[k] + qx;
            const int qlo = v.lo[q], qn = v.count[q];
            const uint16_t* lq =
                q_ring[k] + (v.offset[q] - q_row_off[k] + (2 * static_cast<size_t>(qx) + 1) * kGuard);
            min_prev = q_min[k][qx];
            const float step = ip > image[q] ? ip - image[q] : image[q] - ip;
            p2 = p2_of_step[step < 255.0f ? static_cast<int>(step) : 255];
            if (lo >= qlo - kGuard + 1 && lo + n <= qlo + qn + kGuard - 1) {
              // This pixel's frame lies within q's range plus its kInfinity guards: read in place.
              prev = lq + (lo - qlo) - 1;
            } else {
              // Predecessor costs in this pixel's frame: f[i] is disparity lo - 1 + i.
              uint16_t* f = b.framed;
              const int d0 = std::max(lo - 1, qlo), d1 = std::min(lo + n, qlo + qn - 1);
              if (d1 < d0) {
                std::fill(f, f + n + 2, kInfinity);
              } else {
                std::fill(f, f + (d0 - lo + 1), kInfinity);
                std::copy(lq + (d0 - qlo), lq + (d1 - qlo) + 1, f + (d0 - lo + 1));
                std::fill(f + (d1 - lo + 2), f + n + 2, kInfinity);
              }
              prev = f;
            }
          }
          std::fill(out - kGuard, out, kInfinity);
          std::fill(out + n, out + n + kGuard, kInfinity);
          cur_min[k][x] = AggregatePixel(c, prev, min_prev, p1, p2, n, out, s);
        }
      }
    }
  }
}

// Ground tile of the scene simulator: heights (and radiance) on a north-up grid, a max-height
// pyramid for exact ray traversal against the bilinear surface, and horizon-sweep cast shadows.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace sat2dsm::simulation {

// Bilinear interpolation of a row-major w x h grid at (fx, fy) grid units, clamped to the grid.
inline float BilinearGrid(const std::vector<float>& a, int64_t w, int64_t h, double fx, double fy) {
  fx = std::clamp(fx, 0.0, static_cast<double>(w - 1) - 1e-9);
  fy = std::clamp(fy, 0.0, static_cast<double>(h - 1) - 1e-9);
  const auto i = static_cast<int64_t>(fx), j = static_cast<int64_t>(fy);
  const double ax = fx - static_cast<double>(i), ay = fy - static_cast<double>(j);
  const size_t k = static_cast<size_t>(j * w + i);
  const double v0 = a[k] + (a[k + 1] - a[k]) * ax;
  const double v1 = a[k + w] + (a[k + w + 1] - a[k + w]) * ax;
  return static_cast<float>(v0 + (v1 - v0) * ay);
}

struct GroundTile {
  double x0 = 0, y0 = 0, r = 0.25;  // sample (i, j) at (x0 + i r, y0 + j r), j toward north
  int64_t nx = 0, ny = 0;
  std::vector<float> h, rad;
  // mip[0][j * mw[0] + i]: max of the four samples of bilinear cell (i, j) (a bilinear patch never
  // exceeds its corners); mip[L]: max of the 2 x 2 cells of level L - 1 below it.
  std::vector<std::vector<float>> mip;
  std::vector<int64_t> mw, mh;
  float hmax = 0;
  double sun_x = 0, sun_y = 0, tan_el = 1;  // horizontal unit vector toward the sun, tan(elevation)
  // Sun-aligned grid of arriving shadow heights: point (ka, jb) at sa_min + ka r along the sun
  // direction and sb_min + jb r across it, metres from (x0, y0).
  std::vector<float> shadow;
  double sa_min = 0, sb_min = 0;
  int64_t sna = 0, snb = 0;

  float At(int64_t i, int64_t j) const { return h[static_cast<size_t>(j * nx + i)]; }
  float Bilinear(const std::vector<float>& a, double e, double n) const {
    return BilinearGrid(a, nx, ny, (e - x0) / r, (n - y0) / r);
  }
  float H(double e, double n) const { return Bilinear(h, e, n); }

  // Storage is reused from tile to tile (one GroundTile per thread): no page faults, no zeroing.
  void BuildPyramid() {
    mw.assign(1, nx - 1);
    mh.assign(1, ny - 1);
    while (mw.back() > 1 || mh.back() > 1) {
      mw.push_back((mw.back() + 1) / 2);
      mh.push_back((mh.back() + 1) / 2);
    }
    mip.resize(mw.size());
    std::vector<float>& l0 = mip[0];
    l0.resize(static_cast<size_t>(mw[0] * mh[0]));
    for (int64_t j = 0; j < mh[0]; ++j) {
      const float* r0 = &h[static_cast<size_t>(j * nx)];
      const float* r1 = r0 + nx;
      float* out = &l0[static_cast<size_t>(j * mw[0])];
      for (int64_t i = 0; i < mw[0]; ++i)
        out[i] = std::max(std::max(r0[i], r0[i + 1]), std::max(r1[i], r1[i + 1]));
    }
    for (size_t lv = 1; lv < mw.size(); ++lv) {
      const int64_t pw = mw[lv - 1], ph = mh[lv - 1], w = mw[lv], hh = mh[lv];
      const std::vector<float>& p = mip[lv - 1];
      std::vector<float>& l = mip[lv];
      l.resize(static_cast<size_t>(w * hh));
      for (int64_t j = 0; j < hh; ++j)
        for (int64_t i = 0; i < w; ++i) {
          float m = p[static_cast<size_t>(2 * j * pw + 2 * i)];
          if (2 * i + 1 < pw) m = std::max(m, p[static_cast<size_t>(2 * j * pw + 2 * i + 1)]);
          if (2 * j + 1 < ph) {
            m = std::max(m, p[static_cast<size_t>((2 * j + 1) * pw + 2 * i)]);
            if (2 * i + 1 < pw)
              m = std::max(m, p[static_cast<size_t>((2 * j + 1) * pw + 2 * i + 1)]);
          }
          l[static_cast<size_t>(j * w + i)] = m;
        }
    }
  }

  // Cast shadows for every sample at once by a horizon sweep in a sun-aligned grid: along each
  // line toward the sun the height of the shadow arriving at a point is the running
  // max(h, previous - step * tan(elevation)), exact in O(1) per sample. The lines are sampled at
  // the ground step r (heights resampled bilinearly), and the shadow height is read back
  // bilinearly at each sample: shadow edges are soft by about one sample (0.25 px at GSD / 2),
  // less than the sun's own penumbra at 40 m (0.37 m).
  void BuildShadowHeights() {
    const double ux = sun_x, uy = sun_y;  // along the sun direction
    const double wx = -sun_y, wy = sun_x;
    const double ex = static_cast<double>(nx - 1) * r, ey = static_cast<double>(ny - 1) * r;
    sa_min = std::min({0.0, ex * ux, ey * uy, ex * ux + ey * uy});
    const double a_max = std::max({0.0, ex * ux, ey * uy, ex * ux + ey * uy});
    sb_min = std::min({0.0, ex * wx, ey * wy, ex * wx + ey * wy});
    const double b_max = std::max({0.0, ex * wx, ey * wy, ex * wx + ey * wy});
    sna = static_cast<int64_t>(std::ceil((a_max - sa_min) / r)) + 2;
    snb = static_cast<int64_t>(std::ceil((b_max - sb_min) / r)) + 2;
    shadow.resize(static_cast<size_t>(sna * snb));
    const float drop = static_cast<float>(r * tan_el);
    constexpr float kNone = -1e9f;
    for (int64_t jb = 0; jb < snb; ++jb) {
      const double b = sb_min + static_cast<double>(jb) * r;
      float arriving = kNone;
      float* row = &shadow[static_cast<size_t>(jb * sna)];
      for (int64_t ka = sna - 1; ka >= 0; --ka) {
        const double a = sa_min + static_cast<double>(ka) * r;
        // Grid coordinates of the point a u + b w (metres from the tile origin).
        const double fx = (a * ux + b * wx) / r, fy = (a * uy + b * wy) / r;
        float hh = kNone;
        if (fx >= 0 && fy >= 0 && fx <= static_cast<double>(nx - 1) &&
            fy <= static_cast<double>(ny - 1)) {
          const double cx = std::min(fx, static_cast<double>(nx - 1) - 1e-9);
          const double cy = std::min(fy, static_cast<double>(ny - 1) - 1e-9);
          const auto i = static_cast<int64_t>(cx), j = static_cast<int64_t>(cy);
          const double ax = cx - static_cast<double>(i), ay = cy - static_cast<double>(j);
          const size_t k = static_cast<size_t>(j * nx + i);
          const double v0 = h[k] + (h[k + 1] - h[k]) * ax;
          const double v1 = h[k + nx] + (h[k + nx + 1] - h[k + nx]) * ax;
          hh = static_cast<float>(v0 + (v1 - v0) * ay);
        }
        row[ka] = arriving;  // shadow height arriving from the sun side, excluding this point
        arriving = std::max(hh, arriving) - drop;
      }
    }
  }
  // Height of the shadow cast onto ground point (e, n) by everything toward the sun.
  float ShadowHeight(double e, double n) const {
    const double de = e - x0, dn = n - y0;
    const double a = de * sun_x + dn * sun_y, b = -de * sun_y + dn * sun_x;
    return BilinearGrid(shadow, sna, snb, (a - sa_min) / r, (b - sb_min) / r);
  }

  // First parameter t in [t, t_end] where the ray (px + t dx, py + t dy) (grid units: samples),
  // height pz + t dz (metres) meets the bilinear surface. Walks the max pyramid (descend where
  // the ray may touch a cell, skip the cell and climb a level where it passes above), and solves
  // the exact quadratic inside the bilinear cells it reaches. Outside the grid is empty.
  // `start_level` (clamped to the pyramid) is where the walk begins: high for rays from above
  // everything, 0 for rays leaving the surface (their first cell holds their own start point).
  bool FirstHit(double px, double py, double pz, double dx, double dy, double dz, double t,
                double t_end, int start_level, double* t_hit) const {
    constexpr double kInf = std::numeric_limits<double>::infinity();
    const int top = static_cast<int>(mip.size()) - 1;
    const double inv_dx = dx != 0 ? 1.0 / dx : kInf, inv_dy = dy != 0 ? 1.0 / dy : kInf;
    int64_t ix = static_cast<int64_t>(std::floor(px + t * dx));
    int64_t iy = static_cast<int64_t>(std::floor(py + t * dy));
    int level = std::clamp(start_level, 0, top);
    // Position on the non-exit axis after leaving a cell: inside the cell's range on that axis
    // and never backwards (integer monotonicity guarantees termination).
    auto follow = [](double f, int64_t cur, double dir, int64_t lo, int64_t hi) {
      if (dir == 0) return cur;
      int64_t v = std::clamp(static_cast<int64_t>(std::floor(f)), lo, hi);
      return dir > 0 ? std::max(v, cur) : std::min(v, cur);
    };
    while (t <= t_end) {
      if (ix < 0 || iy < 0 || ix >= mw[0] || iy >= mh[0]) return false;
      const int64_t cx = ix >> level, cy = iy >> level;
      const double size = static_cast<double>(int64_t{1} << level);
      const double tx = dx > 0   ? (static_cast<double>(cx + 1) * size - px) * inv_dx
                        : dx < 0 ? (static_cast<double>(cx) * size - px) * inv_dx
                                 : kInf;
      const double ty = dy > 0   ? (static_cast<double>(cy + 1) * size - py) * inv_dy
                        : dy < 0 ? (static_cast<double>(cy) * size - py) * inv_dy
                                 : kInf;
      const double te = std::max(t, std::min({tx, ty, t_end}));
      const double zmin = std::min(pz + t * dz, pz + te * dz);
      bool skip = zmin > mip[static_cast<size_t>(level)]
                            [static_cast<size_t>(cy * mw[static_cast<size_t>(level)] + cx)];
      if (!skip && level > 0) {
        --level;
        continue;
      }
      if (!skip) {
        // Bilinear cell (ix, iy): f = ray height - surface height is exactly quadratic in t.
        const double h00 = At(ix, iy), h10 = At(ix + 1, iy), h01 = At(ix, iy + 1),
                     h11 = At(ix + 1, iy + 1);
        auto f = [&](double tt) {
          const double ax = px + tt * dx - static_cast<double>(ix);
          const double ay = py + tt * dy - static_cast<double>(iy);
          const double v0 = h00 + (h10 - h00) * ax, v1 = h01 + (h11 - h01) * ax;
          return pz + tt * dz - (v0 + (v1 - v0) * ay);
        };
        const double fa = f(t);
        if (fa <= 0) {
          *t_hit = t;
          return true;
        }
        const double fm = f(0.5 * (t + te)), fb = f(te);
        const double a2 = 2 * fa - 4 * fm + 2 * fb, a1 = -3 * fa + 4 * fm - fb;
        double s_hi = -1;
        if (fb <= 0) {
          s_hi = 1;
        } else if (a2 > 0) {
          const double s = -a1 / (2 * a2);
          if (s > 0 && s < 1 && fa + s * (a1 + s * a2) <= 0) s_hi = s;
        }
        if (s_hi > 0) {
          // Smallest root of fa + a1 s + a2 s^2 in (0, s_hi] (q(0) > 0 >= q(s_hi)).
          double root = -1;
          if (std::abs(a2) < 1e-12 * (std::abs(a1) + fa)) {
            if (a1 < 0) root = -fa / a1;
          } else {
            const double disc = a1 * a1 - 4 * a2 * fa;
            if (disc >= 0) {
              const double q = -0.5 * (a1 + std::copysign(std::sqrt(disc), a1));
              const double r1 = q / a2, r2 = q != 0 ? fa / q : -1;
              root = std::min(r1 >= 0 ? r1 : 2.0, r2 >= 0 ? r2 : 2.0);
            }
          }
          if (!(root >= 0 && root <= s_hi * (1 + 1e-9))) {
            // Rounding at a tangent: bisection.
            double lo = 0, hi = s_hi;
            for (int it = 0; it < 16; ++it) {
              const double mid = 0.5 * (lo + hi);
              if (fa + mid * (a1 + mid * a2) <= 0)
                hi = mid;
              else
                lo = mid;
            }
            root = 0.5 * (lo + hi);
          }
          *t_hit = t + std::min(root, s_hi) * (te - t);
          return true;
        }
      }
      // The ray passes above this cell: leave it and climb one level.
      if (te >= t_end) return false;
      t = te;
      const int64_t span = int64_t{1} << level;
      const int64_t ox = cx * span, oy = cy * span;
      if (tx <= ty) {
        ix = dx > 0 ? (cx + 1) * span : cx * span - 1;
        iy = follow(py + t * dy, iy, dy, cy * span, (cy + 1) * span - 1);
      } else {
        iy = dy > 0 ? (cy + 1) * span : cy * span - 1;
        ix = follow(px + t * dx, ix, dx, cx * span, (cx + 1) * span - 1);
      }
      // Climb while the ray has also left the ancestor cell (inside the same parent the sibling
      // is the right size already).
      while (level < top && ((ix >> (level + 1)) != (ox >> (level + 1)) ||
                             (iy >> (level + 1)) != (oy >> (level + 1))))
        ++level;
    }
    return false;
  }

  // From (e, n, hh) toward the sun: false when the surface blocks it.
  bool Lit(double e, double n, double hh) const {
    if (hh >= hmax) return true;
    double t_hit = 0;
    const double t_end = (hmax - hh) / tan_el;  // metres of horizontal travel
    return !FirstHit((e - x0) / r, (n - y0) / r, hh, sun_x / r, sun_y / r, tan_el, 0, t_end, 0,
                     &t_hit);
  }
};

}  // namespace sat2dsm::simulation

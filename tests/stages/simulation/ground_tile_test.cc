// The simulator's ground tile against brute force: the max-pyramid ray walk finds the same first
// hits as a fine march along the ray, and the horizon-sweep shadows agree with marching toward
// the sun except along shadow edges.
#include "stages/simulation/ground_tile.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>

namespace sat2dsm::simulation {
namespace {

// 100 m x 100 m at 0.25 m: a sloping ground with 40 boxes (3-25 m) and 20 cone-shaped crowns.
GroundTile SyntheticTile(double sun_az_deg, double sun_el_deg) {
  GroundTile g;
  g.r = 0.25;
  g.x0 = 1000;
  g.y0 = 2000;
  g.nx = g.ny = 400;
  g.h.assign(static_cast<size_t>(g.nx * g.ny), 0.0f);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(0, 1);
  for (int64_t j = 0; j < g.ny; ++j)
    for (int64_t i = 0; i < g.nx; ++i)
      g.h[static_cast<size_t>(j * g.nx + i)] = static_cast<float>(100 + 0.02 * i - 0.01 * j);
  for (int b = 0; b < 40; ++b) {
    const int64_t w = 16 + static_cast<int64_t>(44 * u(rng)),
                  d = 16 + static_cast<int64_t>(44 * u(rng));
    const int64_t i0 = static_cast<int64_t>(u(rng) * (g.nx - w)),
                  j0 = static_cast<int64_t>(u(rng) * (g.ny - d));
    const double top = 3 + 22 * u(rng);
    for (int64_t j = j0; j < j0 + d; ++j)
      for (int64_t i = i0; i < i0 + w; ++i) {
        float& v = g.h[static_cast<size_t>(j * g.nx + i)];
        v = std::max(v, static_cast<float>(100 + top));
      }
  }
  for (int t = 0; t < 20; ++t) {
    const double ci = u(rng) * g.nx, cj = u(rng) * g.ny, rad = 8 + 8 * u(rng), top = 5 + 9 * u(rng);
    for (int64_t j = 0; j < g.ny; ++j)
      for (int64_t i = 0; i < g.nx; ++i) {
        const double d = std::hypot(i - ci, j - cj);
        if (d >= rad) continue;
        float& v = g.h[static_cast<size_t>(j * g.nx + i)];
        v = std::max(v, static_cast<float>(100 + top * (1 - d / rad)));
      }
  }
  g.hmax = *std::max_element(g.h.begin(), g.h.end());
  g.sun_x = std::sin(sun_az_deg * M_PI / 180);
  g.sun_y = std::cos(sun_az_deg * M_PI / 180);
  g.tan_el = std::tan(sun_el_deg * M_PI / 180);
  g.BuildPyramid();
  g.BuildShadowHeights();
  return g;
}

// First t in [0, 1] where the ray meets the surface, marching in `steps` steps then bisecting.
double MarchFirstHit(const GroundTile& g, double px, double py, double pz, double dx, double dy,
                     double dz, int steps) {
  auto f = [&](double t) {
    return pz + t * dz - BilinearGrid(g.h, g.nx, g.ny, px + t * dx, py + t * dy);
  };
  for (int k = 1; k <= steps; ++k) {
    const double t = static_cast<double>(k) / steps;
    if (f(t) > 0) continue;
    double lo = static_cast<double>(k - 1) / steps, hi = t;
    for (int it = 0; it < 40; ++it) {
      const double mid = 0.5 * (lo + hi);
      (f(mid) <= 0 ? hi : lo) = mid;
    }
    return 0.5 * (lo + hi);
  }
  return 2;  // no hit
}

TEST(GroundTile, PyramidWalkFindsTheFirstHitOfAFineMarch) {
  const GroundTile g = SyntheticTile(135, 35);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  int rays = 0, hits = 0, off = 0;
  double worst_m = 0;
  for (int k = 0; k < 1500; ++k) {
    const double zen = 40 * u(rng) * M_PI / 180, az = 2 * M_PI * u(rng);
    const double top = g.hmax + 1, bottom = 95;
    const double reach = (top - bottom) * std::tan(zen) / g.r;  // grid units
    const double px = 80 + 240 * u(rng), py = 80 + 240 * u(rng);
    const double dx = reach * std::sin(az), dy = reach * std::cos(az), dz = bottom - top;
    const double len_m = std::hypot(reach * g.r, dz);  // metres along the ray per unit t
    double t_walk = 2;
    const int level = 1 + static_cast<int>(std::ceil(std::log2(1.0 + reach)));
    if (!g.FirstHit(px, py, top, dx, dy, dz, 0, 1, level, &t_walk)) t_walk = 2;
    const double t_march = MarchFirstHit(g, px, py, top, dx, dy, dz, 20000);
    ++rays;
    hits += t_march <= 1;
    const double err = std::abs(t_walk - t_march) * len_m;
    worst_m = std::max(worst_m, err);
    off += err > 0.005;
  }
  std::printf("%d rays, %d hits; first hit walk vs march: worst %.2g m, %d rays off by > 5 mm\n",
              rays, hits, worst_m, off);
  EXPECT_EQ(hits, rays);  // every ray ends below the ground
  EXPECT_LE(off, 1);      // a grazing ray may meet a crown between two march steps
  EXPECT_LT(worst_m, 0.5);
}

TEST(GroundTile, SweepShadowsAgreeWithSunRaysExceptAlongEdges) {
  const GroundTile g = SyntheticTile(135, 35);
  // Truth: march from every third sample toward the sun in 1 cm steps.
  auto marched_lit = [&](int64_t i, int64_t j) {
    const double z0 = g.At(i, j) + 0.05;
    for (double s = 0.01; z0 + s * g.tan_el <= g.hmax; s += 0.01) {
      const double fx = i + s * g.sun_x / g.r, fy = j + s * g.sun_y / g.r;
      if (fx < 0 || fy < 0 || fx > g.nx - 1 || fy > g.ny - 1) return true;
      if (BilinearGrid(g.h, g.nx, g.ny, fx, fy) > z0 + s * g.tan_el) return false;
    }
    return true;
  };
  const int64_t lo = 4, hi = 396, step = 3;
  const int64_t n = (hi - lo + step - 1) / step;
  std::vector<int> truth(static_cast<size_t>(n * n)), sweep(truth.size());
  int64_t shadowed = 0, walk_agree = 0;
  for (int64_t b = 0; b < n; ++b)
    for (int64_t a = 0; a < n; ++a) {
      const int64_t i = lo + a * step, j = lo + b * step;
      const double e = g.x0 + i * g.r, nn = g.y0 + j * g.r;
      const size_t k = static_cast<size_t>(b * n + a);
      truth[k] = marched_lit(i, j);
      sweep[k] = g.At(i, j) + 0.05 >= g.ShadowHeight(e, nn);
      walk_agree += g.Lit(e, nn, g.At(i, j) + 0.05) == (truth[k] != 0);
      shadowed += !truth[k];
    }
  int64_t agree = 0, edge = 0;
  for (int64_t b = 0; b < n; ++b)
    for (int64_t a = 0; a < n; ++a) {
      const size_t k = static_cast<size_t>(b * n + a);
      if (sweep[k] == truth[k]) {
        ++agree;
        continue;
      }
      // A disagreement near a truth shadow edge (within two probes, 1.5 m: the sweep's
      // interpolation softens the far ends of long shadows).
      bool near_edge = false;
      for (int64_t db = -2; db <= 2; ++db)
        for (int64_t da = -2; da <= 2; ++da) {
          const int64_t aa = a + da, bb = b + db;
          if (aa >= 0 && bb >= 0 && aa < n && bb < n &&
              truth[static_cast<size_t>(bb * n + aa)] != truth[k])
            near_edge = true;
        }
      edge += near_edge;
    }
  const double total = static_cast<double>(truth.size());
  std::printf(
      "%.0f samples, %.1f%% in shadow; sweep agrees on %.2f%% (%lld of %lld "
      "disagreements at an edge); pyramid sun rays agree on %.3f%%\n",
      total, 100 * shadowed / total, 100 * agree / total, static_cast<long long>(edge),
      static_cast<long long>(truth.size() - agree), 100 * walk_agree / total);
  EXPECT_GT(shadowed, total * 0.05);  // the scene does cast shadows
  // Measured: 99.21% agreement, 125 of 135 disagreements within 1.5 m of an edge.
  EXPECT_GT(agree, total * 0.99);
  EXPECT_GE(edge, (static_cast<int64_t>(truth.size()) - agree) * 90 / 100);
  EXPECT_GT(walk_agree, total * 0.999);
}

}  // namespace
}  // namespace sat2dsm::simulation

// Procedural surface: every object is placed from a hash of its street block, so evaluation at a
// point only looks at that block (objects never cross block borders).
#include "stages/simulation/surface.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace sat2dsm::simulation {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kSidewalk = 3.0;  // metres between kerb and lots

inline uint64_t Mix(uint64_t z) {
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

inline double Smooth(double f) { return f * f * (3.0 - 2.0 * f); }

}  // namespace

uint64_t Hash64(uint64_t a, uint64_t b, uint64_t c, uint64_t d) {
  return Mix(Mix(Mix(Mix(a) ^ b) ^ c) ^ d);
}

double ValueNoise(double x, double y, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  const double sx = Smooth(x - fx), sy = Smooth(y - fy);
  // One mixing round per lattice point: this is the hottest hash of the renderer.
  auto v = [&](int64_t i, int64_t j) {
    return 2.0 * Unit(Mix(seed ^ (static_cast<uint64_t>(i) * 0x9E3779B97F4A7C15ULL) ^
                          (static_cast<uint64_t>(j) * 0xC2B2AE3D27D4EB4FULL))) -
           1.0;
  };
  const double a = v(ix, iy), b = v(ix + 1, iy), c = v(ix, iy + 1), d = v(ix + 1, iy + 1);
  return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy;
}

double SurfaceParams::MaxObjectHeight() const {
  const double midrise = 7 * 3.2 + 0.4 + 1.4 + 2.7;  // storeys, parapet, rooftop unit
  const double tower = tower_fraction > 0 ? tower_max_height + 1.4 + 6.0 : 0.0;
  const double tree = 14.0;
  return std::max({midrise, tower, tree}) + 0.5;
}

SurfaceEvaluator::SurfaceEvaluator(const SurfaceParams& p)
    : p_(p),
      cos_g_(std::cos(p.grid_angle_deg * kDeg)),
      sin_g_(std::sin(p.grid_angle_deg * kDeg)),
      terrain_seed_(Hash64(p.seed, 0x7e77a1)),
      texture_seed_(Hash64(p.seed, 0x7e3)),
      cars_seed_(Hash64(p.seed, 0xCA75)) {}

double SurfaceEvaluator::Noise(int channel, double x, double y, uint64_t seed) {
  // Same arithmetic as ValueNoise, corners memoised.
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  const double sx = Smooth(x - fx), sy = Smooth(y - fy);
  NoiseMemo& m = memo_[static_cast<size_t>(channel)];
  if (m.ix != ix || m.iy != iy || m.seed != seed) {
    auto v = [&](int64_t i, int64_t j) {
      return 2.0 * Unit(Mix(seed ^ (static_cast<uint64_t>(i) * 0x9E3779B97F4A7C15ULL) ^
                            (static_cast<uint64_t>(j) * 0xC2B2AE3D27D4EB4FULL))) -
             1.0;
    };
    m.ix = ix;
    m.iy = iy;
    m.seed = seed;
    m.a = v(ix, iy);
    m.b = v(ix + 1, iy);
    m.c = v(ix, iy + 1);
    m.d = v(ix + 1, iy + 1);
  }
  const double a = m.a, b = m.b, c = m.c, d = m.d;
  return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy;
}

double SurfaceEvaluator::TerrainCached(double e, double n) {
  const double de = e - p_.origin_e, dn = n - p_.origin_n;
  const uint64_t s = terrain_seed_;
  return p_.base_height + p_.slope_e * de + p_.slope_n * dn +
         p_.undulation * (0.6 * Noise(0, de / 420.0, dn / 420.0, s) +
                          0.3 * Noise(1, de / 170.0, dn / 170.0, s + 1) +
                          0.1 * Noise(2, de / 65.0, dn / 65.0, s + 2));
}

double SurfaceEvaluator::Terrain(double e, double n) const {
  const double de = e - p_.origin_e, dn = n - p_.origin_n;
  const uint64_t s = terrain_seed_;
  return p_.base_height + p_.slope_e * de + p_.slope_n * dn +
         p_.undulation * (0.6 * ValueNoise(de / 420.0, dn / 420.0, s) +
                          0.3 * ValueNoise(de / 170.0, dn / 170.0, s + 1) +
                          0.1 * ValueNoise(de / 65.0, dn / 65.0, s + 2));
}

void SurfaceEvaluator::ToGrid(double e, double n, double& u, double& v) const {
  const double de = e - p_.origin_e, dn = n - p_.origin_n;
  // The scene centre sits in the middle of a block.
  u = cos_g_ * de + sin_g_ * dn + 0.5 * p_.pitch_u;
  v = -sin_g_ * de + cos_g_ * dn + 0.5 * p_.pitch_v;
}

void SurfaceEvaluator::FromGrid(double u, double v, double& e, double& n) const {
  const double du = u - 0.5 * p_.pitch_u, dv = v - 0.5 * p_.pitch_v;
  e = p_.origin_e + cos_g_ * du - sin_g_ * dv;
  n = p_.origin_n + sin_g_ * du + cos_g_ * dv;
}

const SurfaceEvaluator::Block& SurfaceEvaluator::GetBlock(int64_t bi, int64_t bj) {
  Block& slot = cache_[static_cast<size_t>(((bi & 3) << 2) | (bj & 3))];
  if (slot.bi != bi || slot.bj != bj) {
    BuildBlock(bi, bj, slot);
    IndexBlock(slot);
  }
  return slot;
}

void SurfaceEvaluator::BuildBlock(int64_t bi, int64_t bj, Block& b) const {
  b.bi = bi;
  b.bj = bj;
  b.n_buildings = 0;
  b.n_trees = 0;
  uint64_t k = 0;
  auto rnd = [&] {
    return Unit(Hash64(p_.seed, static_cast<uint64_t>(bi), static_cast<uint64_t>(bj), k++));
  };
  const double pu = p_.pitch_u, pv = p_.pitch_v, w2 = 0.5 * p_.street_width;
  const double m0 = w2 + kSidewalk;
  const double su = pu - 2 * m0, sv = pv - 2 * m0;
  auto terrain_local = [&](double lu, double lv) {
    double e, n;
    FromGrid(static_cast<double>(bi) * pu + lu, static_cast<double>(bj) * pv + lv, e, n);
    return Terrain(e, n);
  };
  auto add_tree = [&](double cu, double cv, double radius, double height) {
    if (b.n_trees >= static_cast<int>(b.trees.size())) return;
    Tree& t = b.trees[static_cast<size_t>(b.n_trees++)];
    t.cu = cu;
    t.cv = cv;
    t.radius = radius;
    t.height = height;
    t.base = terrain_local(cu, cv);
    t.evergreen = rnd() < 0.3;
  };

  const double r0 = rnd();
  b.kind = r0 < p_.park_fraction                         ? BlockKind::kPark
           : r0 < p_.park_fraction + p_.parking_fraction ? BlockKind::kParking
                                                         : BlockKind::kBuilt;
  if (b.kind == BlockKind::kBuilt && rnd() < p_.tower_fraction) b.kind = BlockKind::kTower;
  b.asphalt = static_cast<float>(0.09 + 0.05 * rnd());

  // Street trees on the sidewalks, every ~10 m.
  for (int side = 0; side < 4; ++side) {
    const bool along_u = side < 2;  // the side runs along u (at v = low or high)
    const double len = along_u ? pu : pv;
    const double off = w2 + 1.5;
    for (double s = m0 + 3; s < len - m0 - 3; s += 9.0 + 3.0 * rnd()) {
      if (rnd() >= p_.tree_density) continue;
      const double radius = 1.8 + 1.7 * rnd(), height = 5.0 + 6.0 * rnd();
      const double other = (side % 2 == 0) ? off : (along_u ? pv : pu) - off;
      if (along_u)
        add_tree(s, other, radius, height);
      else
        add_tree(other, s, radius, height);
    }
  }

  auto add_building = [&](double cu, double cv, double lx, double ly, bool tower) {
    if (b.n_buildings >= static_cast<int>(b.buildings.size())) return;
    Building& bd = b.buildings[static_cast<size_t>(b.n_buildings++)];
    // The slot is reused: no ridge, parapet or unit of an earlier block's building.
    bd = Building{};
    const double phi = rnd() < 0.3 ? (2 * rnd() - 1) * 35.0 * kDeg : 0.0;
    bd.cos_r = std::cos(phi);
    bd.sin_r = std::sin(phi);
    double a = lx * (0.6 + 0.4 * rnd()), bb = ly * (0.6 + 0.4 * rnd());
    // Shrink so that the rotated rectangle stays inside its lot.
    const double c = std::abs(bd.cos_r), s = std::abs(bd.sin_r);
    const double fit = std::min(lx / (a * c + bb * s), ly / (a * s + bb * c));
    if (fit < 1) {
      a *= fit;
      bb *= fit;
    }
    bd.cu = cu;
    bd.cv = cv;
    bd.a = a;
    bd.b = bb;
    bd.base = terrain_local(cu, cv);
    if (tower) {
      bd.eave = p_.tower_min_height + (p_.tower_max_height - p_.tower_min_height) * rnd();
      bd.parapet = 1.2;
      bd.albedo = static_cast<float>(0.2 + 0.3 * rnd());
      bd.unit = true;
      bd.ua = 0.35 * a;
      bd.ub = 0.35 * bb;
      bd.ux = (2 * rnd() - 1) * 0.3 * a;
      bd.uy = (2 * rnd() - 1) * 0.3 * bb;
      bd.uh = 4.0 + 2.0 * rnd();
      return;
    }
    const int storeys = rnd() < p_.midrise_fraction ? 4 + static_cast<int>(4 * rnd())
                                                    : 1 + static_cast<int>(3 * rnd());
    bd.eave = storeys * 3.2 + 0.4;
    const double roof = rnd();
    if (storeys <= 2 && roof < 0.4) {
      bd.ridge = std::min(a, bb) * (0.4 + 0.25 * rnd());
      bd.albedo = static_cast<float>(0.12 + 0.18 * rnd());
      return;
    }
    bd.parapet = roof < 0.85 ? 0.8 + 0.6 * rnd() : 0.0;
    bd.albedo = static_cast<float>(0.15 + 0.4 * rnd());
    if (rnd() < 0.6 && a > 4 && bb > 4) {
      bd.unit = true;
      bd.ua = 1.0 + 2.0 * rnd();
      bd.ub = 1.0 + 1.5 * rnd();
      bd.ux = (2 * rnd() - 1) * (a - bd.ua - 1.5);
      bd.uy = (2 * rnd() - 1) * (bb - bd.ub - 1.5);
      bd.uh = 1.2 + 1.5 * rnd();
    }
  };

  switch (b.kind) {
    case BlockKind::kPark:
      for (double gu = m0 + 4.5; gu < pu - m0 - 4.5; gu += 9)
        for (double gv = m0 + 4.5; gv < pv - m0 - 4.5; gv += 9) {
          if (rnd() >= 0.6) continue;
          const double ju = (2 * rnd() - 1) * 2.5, jv = (2 * rnd() - 1) * 2.5;
          add_tree(gu + ju, gv + jv, 2.0 + 2.5 * rnd(), 6.0 + 8.0 * rnd());
        }
      break;
    case BlockKind::kParking:
      break;
    case BlockKind::kTower:
      add_building(0.5 * pu, 0.5 * pv, 0.5 * su - 6, 0.5 * sv - 6, true);
      break;
    case BlockKind::kBuilt: {
      int nx = 1 + static_cast<int>(3 * rnd()), ny = 1 + static_cast<int>(2 * rnd());
      nx = std::max(1, std::min(nx, static_cast<int>(su / 22)));
      ny = std::max(1, std::min(ny, static_cast<int>(sv / 22)));
      for (int i = 0; i < nx; ++i)
        for (int j = 0; j < ny; ++j) {
          const double lu0 = m0 + su * i / nx, lv0 = m0 + sv * j / ny;
          const double lw = su / nx, lh = sv / ny;
          if (rnd() < 0.12) {  // a yard with a tree or two
            add_tree(lu0 + lw * (0.3 + 0.4 * rnd()), lv0 + lh * (0.3 + 0.4 * rnd()),
                     2.0 + 2.0 * rnd(), 6.0 + 6.0 * rnd());
            continue;
          }
          const double setback = 1.0 + 3.0 * rnd();
          add_building(lu0 + 0.5 * lw, lv0 + 0.5 * lh, 0.5 * lw - setback, 0.5 * lh - setback,
                       false);
        }
      break;
    }
  }
}

void SurfaceEvaluator::IndexBlock(Block& b) const {
  b.ncu = std::min(16, static_cast<int>(std::ceil(p_.pitch_u / Block::kCell)));
  b.ncv = std::min(12, static_cast<int>(std::ceil(p_.pitch_v / Block::kCell)));
  const int ncells = b.ncu * b.ncv;
  // Cells touched by a local box [u0, u1] x [v0, v1] (padded: the tests below are strict).
  auto cells = [&](double u0, double u1, double v0, double v1, int& cu0, int& cu1, int& cv0,
                   int& cv1) {
    cu0 = std::clamp(static_cast<int>(std::floor((u0 - 0.01) / Block::kCell)), 0, b.ncu - 1);
    cu1 = std::clamp(static_cast<int>(std::floor((u1 + 0.01) / Block::kCell)), 0, b.ncu - 1);
    cv0 = std::clamp(static_cast<int>(std::floor((v0 - 0.01) / Block::kCell)), 0, b.ncv - 1);
    cv1 = std::clamp(static_cast<int>(std::floor((v1 + 0.01) / Block::kCell)), 0, b.ncv - 1);
  };
  std::array<std::array<int, 4>, 10> bbox{};
  std::array<std::array<int, 4>, 112> tbox{};
  for (int i = 0; i < b.n_buildings; ++i) {
    const Building& bd = b.buildings[static_cast<size_t>(i)];
    const double c = std::abs(bd.cos_r), s = std::abs(bd.sin_r);
    const double hu = bd.a * c + bd.b * s, hv = bd.a * s + bd.b * c;
    auto& q = bbox[static_cast<size_t>(i)];
    cells(bd.cu - hu, bd.cu + hu, bd.cv - hv, bd.cv + hv, q[0], q[1], q[2], q[3]);
  }
  for (int i = 0; i < b.n_trees; ++i) {
    const Tree& t = b.trees[static_cast<size_t>(i)];
    auto& q = tbox[static_cast<size_t>(i)];
    cells(t.cu - t.radius, t.cu + t.radius, t.cv - t.radius, t.cv + t.radius, q[0], q[1], q[2],
          q[3]);
  }
  size_t nb = 0, nt = 0;
  for (int cell = 0; cell < ncells; ++cell) {
    const int cu = cell % b.ncu, cv = cell / b.ncu;
    b.bstart[static_cast<size_t>(cell)] = static_cast<uint16_t>(nb);
    b.tstart[static_cast<size_t>(cell)] = static_cast<uint16_t>(nt);
    for (int i = 0; i < b.n_buildings; ++i) {
      const auto& q = bbox[static_cast<size_t>(i)];
      if (cu < q[0] || cu > q[1] || cv < q[2] || cv > q[3]) continue;
      if (nb >= b.bidx.size()) throw std::logic_error("simulation: block index overflow");
      b.bidx[nb++] = static_cast<uint8_t>(i);
    }
    for (int i = 0; i < b.n_trees; ++i) {
      const auto& q = tbox[static_cast<size_t>(i)];
      if (cu < q[0] || cu > q[1] || cv < q[2] || cv > q[3]) continue;
      if (nt >= b.tidx.size()) throw std::logic_error("simulation: block index overflow");
      b.tidx[nt++] = static_cast<uint8_t>(i);
    }
  }
  b.bstart[static_cast<size_t>(ncells)] = static_cast<uint16_t>(nb);
  b.tstart[static_cast<size_t>(ncells)] = static_cast<uint16_t>(nt);
}

float SurfaceEvaluator::Height(double e, double n) { return Eval<false>(e, n, nullptr).height; }

SurfaceSample SurfaceEvaluator::Sample(double e, double n, const DateState& date) {
  return Eval<true>(e, n, &date);
}

template <bool kWithAlbedo>
SurfaceSample SurfaceEvaluator::Eval(double e, double n, const DateState* date) {
  const double t = TerrainCached(e, n);
  double u, v;
  ToGrid(e, n, u, v);
  const double pu = p_.pitch_u, pv = p_.pitch_v, w2 = 0.5 * p_.street_width;
  const auto bi = static_cast<int64_t>(std::floor(u / pu));
  const auto bj = static_cast<int64_t>(std::floor(v / pv));
  const double lu = u - static_cast<double>(bi) * pu, lv = v - static_cast<double>(bj) * pv;
  const Block& blk = GetBlock(bi, bj);
  double z = t;
  Material mat = Material::kGrass;
  double alb = 0.15;
  const double du = std::min(lu, pu - lu), dv = std::min(lv, pv - lv);  // to the street axes
  const double m0 = w2 + kSidewalk;
  const uint64_t cars_seed = cars_seed_;

  if (std::min(du, dv) < w2) {
    mat = Material::kRoad;
    alb = blk.asphalt;
    if constexpr (kWithAlbedo) {
      // Dashed centre lines, then parked and moving cars that differ by date.
      if ((du < 0.08 && dv > w2 && std::fmod(lv, 6.0) < 3.0) ||
          (dv < 0.08 && du > w2 && std::fmod(lu, 6.0) < 3.0)) {
        mat = Material::kMarking;
        alb = 0.55;
      }
      const bool along_v = du < w2 && dv > w2;  // on a street running along v
      const bool along_u = dv < w2 && du > w2;
      if (along_v || along_u) {
        const double across = along_v ? du : dv;
        const double along = along_v ? lv : lu;
        const int side = along_v ? (lu < 0.5 * pu ? 0 : 1) : (lv < 0.5 * pv ? 2 : 3);
        const double lanes[2] = {w2 - 1.3, w2 - 4.6};
        const double probs[2] = {0.45, 0.15};
        for (int lane = 0; lane < 2; ++lane) {
          if (std::abs(across - lanes[lane]) > 0.9) continue;
          const double slot = std::floor(along / 6.5);
          const double pos = along - slot * 6.5 - 3.25;
          if (std::abs(pos) > 2.2) continue;
          const uint64_t h =
              Hash64(cars_seed, static_cast<uint64_t>(bi * 7919 + bj), side * 4 + lane,
                     static_cast<uint64_t>(slot) * 131 + static_cast<uint64_t>(date->date_index));
          if (Unit(h) >= probs[lane]) continue;
          mat = Material::kCar;
          const double c = Unit(Mix(h));
          alb = c < 0.3 ? 0.05 : c < 0.6 ? 0.6 : 0.15 + 0.25 * Unit(Mix(h + 1));
          if (std::abs(pos) > 0.5 && std::abs(pos) < 1.3) alb = 0.07;  // windscreen
        }
      }
    }
  } else if (std::min(du, dv) < m0) {
    mat = Material::kSidewalk;
    alb = 0.27;
  } else {
    switch (blk.kind) {
      case BlockKind::kParking: {
        mat = Material::kRoad;
        alb = 0.15;
        if constexpr (kWithAlbedo) {
          // Rows of stalls along u: 5.5 m stalls on both sides of a 6 m aisle (17 m per row).
          const double rv = std::fmod(lv - m0, 17.0);
          const double stall_u = std::fmod(lu - m0, 2.7);
          const bool in_stall = rv < 5.5 || rv > 11.5;
          if (in_stall && stall_u < 0.12) {
            mat = Material::kMarking;
            alb = 0.5;
          } else if (in_stall) {
            const uint64_t h = Hash64(cars_seed, static_cast<uint64_t>(bi * 7919 + bj),
                                      static_cast<uint64_t>((lu - m0) / 2.7) * 977 +
                                          static_cast<uint64_t>((lv - m0) / 5.5),
                                      static_cast<uint64_t>(date->date_index) + 17);
            const double cu = std::fmod(stall_u, 2.7) - 1.35;
            const double cv = (rv < 5.5 ? rv : rv - 11.5) - 2.75;
            if (Unit(h) < 0.6 && std::abs(cu) < 0.9 && std::abs(cv) < 2.2) {
              mat = Material::kCar;
              const double c = Unit(Mix(h));
              alb = c < 0.3 ? 0.05 : c < 0.6 ? 0.6 : 0.15 + 0.25 * Unit(Mix(h + 1));
              if (std::abs(cv) > 0.5 && std::abs(cv) < 1.3) alb = 0.07;
            }
          }
        }
        break;
      }
      case BlockKind::kTower:
        mat = Material::kPlaza;
        alb = 0.3;
        break;
      default:
        mat = Material::kGrass;
        alb = 0.15;
        break;
    }
  }

  // Buildings (they never overlap each other).
  const int cell =
      std::clamp(static_cast<int>(std::floor(lv / Block::kCell)), 0, blk.ncv - 1) * blk.ncu +
      std::clamp(static_cast<int>(std::floor(lu / Block::kCell)), 0, blk.ncu - 1);
  for (int q = blk.bstart[static_cast<size_t>(cell)]; q < blk.bstart[static_cast<size_t>(cell) + 1];
       ++q) {
    const Building& bd = blk.buildings[blk.bidx[static_cast<size_t>(q)]];
    const double x = bd.cos_r * (lu - bd.cu) + bd.sin_r * (lv - bd.cv);
    const double y = -bd.sin_r * (lu - bd.cu) + bd.cos_r * (lv - bd.cv);
    if (std::abs(x) >= bd.a || std::abs(y) >= bd.b) continue;
    double roof = bd.base + bd.eave;
    Material m = Material::kFlatRoof;
    double a = bd.albedo;
    if (bd.ridge > 0) {
      const double f = bd.a >= bd.b ? 1.0 - std::abs(y) / bd.b : 1.0 - std::abs(x) / bd.a;
      roof += bd.ridge * f;
      m = Material::kGableRoof;
    } else if (bd.parapet > 0 && std::min(bd.a - std::abs(x), bd.b - std::abs(y)) < 0.4) {
      roof += bd.parapet;
      m = Material::kParapet;
      a = 0.38;
    } else if (bd.unit && std::abs(x - bd.ux) < bd.ua && std::abs(y - bd.uy) < bd.ub) {
      roof += bd.uh;
      m = Material::kRoofUnit;
      a = 0.5;
    }
    z = roof;
    mat = m;
    alb = a;
    break;
  }

  // Tree crowns: an ellipsoidal cap over a bare trunk zone.
  for (int q = blk.tstart[static_cast<size_t>(cell)]; q < blk.tstart[static_cast<size_t>(cell) + 1];
       ++q) {
    const Tree& tr = blk.trees[blk.tidx[static_cast<size_t>(q)]];
    const double dx = lu - tr.cu, dy = lv - tr.cv;
    const double d2 = dx * dx + dy * dy, r2 = tr.radius * tr.radius;
    if (d2 >= r2) continue;
    const double crown = tr.base + tr.height * (0.35 + 0.65 * std::sqrt(1.0 - d2 / r2));
    if (crown <= z) continue;
    z = crown;
    mat = Material::kTree;
    if constexpr (kWithAlbedo) {
      const double leaf = tr.evergreen ? 1.0 : date->leaf_on;
      alb = 0.06 * leaf + 0.16 * (1.0 - leaf);
    }
  }

  SurfaceSample out;
  out.height = static_cast<float>(z);
  out.material = mat;
  if constexpr (kWithAlbedo) {
    if (mat == Material::kGrass) alb = 0.11 + 0.09 * (1.0 - date->grass_green);
    // Texture: what image matching locks on to. Coarser for roofs, strong for vegetation.
    const uint64_t ts = texture_seed_;
    double tex = 1.0 + 0.14 * Noise(3, e / 0.8, n / 0.8, ts) +
                 0.10 * Noise(4, e / 2.6, n / 2.6, ts + 1) +
                 0.06 * Noise(5, e / 9.0, n / 9.0, ts + 2);
    if (mat == Material::kTree || mat == Material::kGrass)
      tex += 0.25 * Noise(6, e / 0.6, n / 0.6, ts + 3);
    out.albedo = static_cast<float>(std::clamp(alb * tex, 0.01, 0.95));
  }
  return out;
}

template SurfaceSample SurfaceEvaluator::Eval<true>(double, double, const DateState*);
template SurfaceSample SurfaceEvaluator::Eval<false>(double, double, const DateState*);

}  // namespace sat2dsm::simulation

// The procedural world: terrain, street grid, buildings and trees as height(E, N) and
// albedo(E, N, date) in UTM metres. Everything is a pure function of (seed, parameters, point), so
// any tile of any size can be evaluated on its own and gives the same values.
#pragma once

#include <array>
#include <cstdint>

namespace sat2dsm::simulation {

struct SurfaceParams {
  uint64_t seed = 1;
  double origin_e = 0, origin_n = 0;        // UTM metres: scene centre (terrain and grid reference)
  double base_height = 320;                 // ellipsoidal metres at the origin
  double slope_e = 0.02, slope_n = -0.015;  // terrain gradient, metres per metre
  double undulation = 4;                    // amplitude of the terrain undulation, metres
  double grid_angle_deg = 17;               // street grid rotation, counter-clockwise from east
  double pitch_u = 110, pitch_v = 86;       // street centreline spacing along the grid axes, metres
  double street_width = 14;                 // kerb to kerb, metres
  double park_fraction = 0.08;              // share of blocks that are parks
  double parking_fraction = 0.07;           // share of blocks that are parking lots
  double midrise_fraction = 0.15;           // share of buildings with 4-7 storeys
  double tower_fraction = 0;                // share of built blocks holding one tower
  double tower_min_height = 30, tower_max_height = 45;  // metres above ground
  double tree_density = 0.55;                           // probability of a street tree at each slot

  // Upper bound of any object above the local terrain, metres.
  double MaxObjectHeight() const;
};

enum class Material : uint8_t {
  kRoad,
  kMarking,
  kCar,
  kSidewalk,
  kGrass,
  kTree,
  kFlatRoof,
  kParapet,
  kGableRoof,
  kRoofUnit,
  kPlaza,
};

// What changes from one acquisition date to the next.
struct DateState {
  int date_index = 0;      // keys the cars present on this date
  double leaf_on = 1;      // 0 = bare deciduous trees (winter), 1 = full foliage (summer)
  double grass_green = 1;  // 0 = dry grass, 1 = green
};

struct SurfaceSample {
  float height = 0;  // ellipsoidal metres
  float albedo = 0;  // 0..1 panchromatic reflectance
  Material material = Material::kRoad;
};

// Evaluates the surface. Holds a small cache of block layouts, so use one per thread.
class SurfaceEvaluator {
 public:
  explicit SurfaceEvaluator(const SurfaceParams& p);

  const SurfaceParams& params() const { return p_; }
  double Terrain(double e, double n) const;
  float Height(double e, double n);
  SurfaceSample Sample(double e, double n, const DateState& date);

  struct Building {
    double cu = 0, cv = 0;        // centre in block-local grid coordinates, metres
    double cos_r = 1, sin_r = 0;  // rotation relative to the street grid
    double a = 0, b = 0;          // half sizes, metres
    double base = 0;              // ellipsoidal metres of the ground floor
    double eave = 0;              // roof height above base (flat roofs: the roof), metres
    double ridge = 0;             // extra height of a gable ridge, metres (0 for flat roofs)
    double parapet = 0;           // parapet height, metres (0: none)
    float albedo = 0.3f;
    bool unit = false;                              // rooftop unit (HVAC or penthouse)
    double ux = 0, uy = 0, ua = 0, ub = 0, uh = 0;  // unit centre, half sizes, height (local)
  };
  struct Tree {
    double cu = 0, cv = 0, radius = 0, height = 0, base = 0;
    bool evergreen = false;
  };
  enum class BlockKind : uint8_t { kBuilt, kPark, kParking, kTower };
  struct Block {
    int64_t bi = INT64_MIN, bj = INT64_MIN;
    BlockKind kind = BlockKind::kBuilt;
    int n_buildings = 0, n_trees = 0;
    std::array<Building, 10> buildings;
    std::array<Tree, 112> trees;
    float asphalt = 0.11f;
    // Spatial index over the block (cells of kCell metres in block-local u, v): the objects whose
    // bounding boxes touch each cell, in ascending order, so a point tests only its cell's few.
    static constexpr double kCell = 8.0;
    static constexpr int kMaxCells = 16 * 12;  // pitches up to 128 x 96 m
    int ncu = 0, ncv = 0;
    std::array<uint16_t, kMaxCells + 1> bstart{}, tstart{};
    std::array<uint8_t, 2048> bidx{};
    std::array<uint8_t, 4096> tidx{};
  };

 private:
  const Block& GetBlock(int64_t bi, int64_t bj);
  void BuildBlock(int64_t bi, int64_t bj, Block& b) const;
  // Grid coordinates (u, v) of a UTM point.
  void ToGrid(double e, double n, double& u, double& v) const;
  void FromGrid(double u, double v, double& e, double& n) const;
  template <bool kWithAlbedo>
  SurfaceSample Eval(double e, double n, const DateState* date);

  void IndexBlock(Block& b) const;
  // ValueNoise with the lattice corners of the last call kept per channel: bit-identical, and the
  // row-by-row evaluation of a ground tile mostly stays in the same lattice cell.
  double Noise(int channel, double x, double y, uint64_t seed);
  double TerrainCached(double e, double n);

  struct NoiseMemo {
    int64_t ix = INT64_MIN, iy = INT64_MIN;
    uint64_t seed = 0;
    double a = 0, b = 0, c = 0, d = 0;
  };
  SurfaceParams p_;
  double cos_g_ = 1, sin_g_ = 0;
  uint64_t terrain_seed_ = 0, texture_seed_ = 0, cars_seed_ = 0;
  std::array<Block, 16> cache_;
  std::array<NoiseMemo, 8> memo_;
};

// Deterministic hashing used everywhere in the simulator (splitmix64 finaliser).
uint64_t Hash64(uint64_t a, uint64_t b = 0, uint64_t c = 0, uint64_t d = 0);
// Uniform in [0, 1) from a hash.
inline double Unit(uint64_t h) { return static_cast<double>(h >> 11) * (1.0 / 9007199254740992.0); }
// Smooth value noise in [-1, 1] with unit lattice spacing.
double ValueNoise(double x, double y, uint64_t seed);

}  // namespace sat2dsm::simulation

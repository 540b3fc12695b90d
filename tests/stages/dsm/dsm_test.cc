// The per-pair DSM: accuracy against the simulator's truth DSM (truth-corrected RPCs given as an
// orientation folder), lattice vs exact triangulation, the whole-pipeline halo-seam suite (core
// agreement within tolerance, no seam along tile borders, negative control), the real Pleiades
// pair against the s2p DSM, bad input.
#include "stages/dsm/dsm.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <tuple>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/evaluation/evaluate.h"
#include "stages/simulation/simulate.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tiling/block_cache.h"

namespace sat2dsm::stages::dsm {
namespace {

// The tiny simulated scene on disk, once per test binary, with the truth RPCs (bias removed)
// written as an orientation folder, as `sat2dsm orient` would.
struct Scene {
  testing::TempDir dir;
  simulation::ScenePlan plan;
  std::string orientation;
  std::string Image(int i) const { return dir / ("scene/img_0" + std::to_string(i) + ".tif"); }
  std::string truth() const { return dir / "scene/truth_dsm.tif"; }
};

const Scene& TinyScene() {
  static const Scene* s = [] {
    auto* sc = new Scene;
    simulation::SimulationOptions o;
    o.preset = "tiny";
    o.seed = 1;
    o.threads = 2;
    o.out_dir = sc->dir / "scene";
    sc->plan = std::move(simulation::PlanScene(o)).value();
    simulation::WriteScene(sc->plan).ThrowIfError();
    sc->orientation = sc->dir / "truth_orientation";
    std::filesystem::create_directories(sc->orientation);
    for (const simulation::ViewPlan& v : sc->plan.views)
      core::WriteRpb(sc->orientation + "/" + v.name + ".RPB", v.rpc_true).ThrowIfError();
    return sc;
  }();
  return *s;
}

// Pair img_02 / img_03 (26.6 degrees) on the truth grid (0.5 m, the truth's extent).
DsmOptions TinyOptions(const Scene& s, const std::string& out) {
  DsmOptions o;
  o.image1 = s.Image(2);
  o.image2 = s.Image(3);
  o.out = out;
  o.orientation = s.orientation;
  const double res = s.plan.truth_res;
  o.aoi = std::array<double, 4>{s.plan.truth_x_min, s.plan.truth_y_max - res * s.plan.truth_height,
                                s.plan.truth_x_min + res * s.plan.truth_width, s.plan.truth_y_max};
  o.epsg = s.plan.epsg;
  o.resolution = res;
  return o;
}

tiling::EngineOptions Quiet(int64_t tile_size = 512, int threads = 2) {
  tiling::EngineOptions e;
  e.tile_size = tile_size;
  e.threads = threads;
  e.progress = false;
  return e;
}

evaluation::Evaluation Evaluate(const std::string& dsm, const std::string& truth,
                                evaluation::AlignMethod method) {
  evaluation::EvaluateOptions eo;
  eo.align.method = method;
  return std::move(evaluation::Evaluate(evaluation::LoadDem(dsm).value(),
                                        evaluation::LoadDem(truth).value(), eo))
      .value();
}

TEST(PairDsm, SimulatedPairAgainstTruth) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  DsmOptions o = TinyOptions(s, out / "dsm.tif");
  o.reference = s.truth();
  const DsmRun r = RunDsm(o, Quiet(128)).value();
  EXPECT_TRUE(std::filesystem::exists(out / "dsm.report.json"));
  EXPECT_EQ(r.plan.grid.width, s.plan.truth_width);
  EXPECT_EQ(r.plan.grid.height, s.plan.truth_height);
  EXPECT_NEAR(r.plan.pair.intersection_deg, 26.6, 0.1);
  const evaluation::Evaluation raw = Evaluate(o.out, s.truth(), evaluation::AlignMethod::kNone);
  const evaluation::Evaluation al =
      Evaluate(o.out, s.truth(), evaluation::AlignMethod::kLeastSquares);
  const evaluation::ErrorStats& a = raw.accuracy.all;
  std::printf(
      "tiny img_02/img_03 (%.1f deg, d [%d, %d]): %.1f%% valid; as is: rmse %.3f m, nmad %.3f m, "
      "median %.3f m, |err| < 0.5 / 1 / 2 m: %.1f / %.1f / %.1f%%, nodata %.1f%%; lsq shift "
      "(%.3f, %.3f, %.3f) m, rmse after %.3f m, nmad %.3f m\n",
      r.plan.pair.intersection_deg, r.plan.pair.dmin, r.plan.pair.dmax,
      100.0 * r.valid_cells / r.cells, a.rmse, a.nmad, a.median, 100 * a.completeness_05,
      100 * a.completeness_1, 100 * a.completeness_2, 100 * a.nodata_fraction, al.alignment.shift.x,
      al.alignment.shift.y, al.alignment.dz, al.accuracy.all.rmse, al.accuracy.all.nmad);
  // Measured: nmad 0.310 m, median -0.052 m, rmse 2.14 m (building edges: walls matched at the
  // ground's disparity on one side, occlusions on the other), 73.4 % within 1 m, 14.5 % no data
  // (plain median without the visibility test: 0.319, -0.060, 2.28 m, 72.6 %, 14.0 %).
  EXPECT_LT(a.nmad, 0.4);
  EXPECT_LT(std::abs(a.median), 0.1);
  EXPECT_LT(a.rmse, 2.5);
  EXPECT_GT(a.completeness_1, 0.70);
  EXPECT_LT(a.nodata_fraction, 0.16);
  // With the truth RPCs no vertical offset remains (measured 0.03-0.05 m). The least-squares
  // horizontal shift (measured 0.57 m, (0.05, 0.57); 0.96-1.1 m before the visibility test,
  // about (0, +1) m, the same sign for the pairs 03/02, 03/04 and 04/03) is pulled by the
  // one-sided edge errors at building walls (all views look from the same side; see
  // VisibilityTestReducesTheWallShift); the geometric chain itself (rectification +
  // triangulation of truth points) is exact to < 1 cm in the epipolar tests. The bound guards
  // against gross errors.
  EXPECT_LT(std::hypot(al.alignment.shift.x, al.alignment.shift.y), 1.5);
  EXPECT_LT(std::abs(al.alignment.dz), 0.1);
  // The report carries the settings and the same evaluation.
  EXPECT_EQ(r.json["rasterization"]["visibility_tolerance_m"].get<double>(), 1.0);
  EXPECT_EQ(r.json["rasterization"]["visibility_passes"].get<int>(), 1);
  EXPECT_EQ(r.json["rasterization"]["min_confidence"].get<double>(), 0.0);
  ASSERT_TRUE(r.reference.is_object());
  EXPECT_NEAR(r.reference["nmad"].get<double>(), al.accuracy.all.nmad, 1e-9);
}

// Two DSMs of the tiny pair (one 512-px tile) and their least-squares alignments to the truth,
// the horizontal shift lengths and a one-line summary printed under `label_a` / `label_b`.
struct WallShifts {
  evaluation::Evaluation a, b;
  double shift_a = 0, shift_b = 0;
};
WallShifts CompareWallShifts(const Scene& s, const DsmOptions& oa, const DsmOptions& ob,
                             const char* label_a, const char* label_b) {
  RunDsm(oa, Quiet(512)).value();
  RunDsm(ob, Quiet(512)).value();
  WallShifts w{Evaluate(oa.out, s.truth(), evaluation::AlignMethod::kLeastSquares),
               Evaluate(ob.out, s.truth(), evaluation::AlignMethod::kLeastSquares)};
  w.shift_a = std::hypot(w.a.alignment.shift.x, w.a.alignment.shift.y);
  w.shift_b = std::hypot(w.b.alignment.shift.x, w.b.alignment.shift.y);
  for (const auto& [label, e, shift] :
       {std::tuple{label_a, &w.a, w.shift_a}, std::tuple{label_b, &w.b, w.shift_b}})
    std::printf("wall shift, %s: %.3f m (%.3f, %.3f), nmad %.3f m, rmse %.3f m, <1 m %.1f%%\n",
                label, shift, e->alignment.shift.x, e->alignment.shift.y, e->accuracy.all.nmad,
                e->accuracy.all.rmse, 100 * e->accuracy.all.completeness_1);
  return w;
}

// Wall bias with exact cameras: wall pixels matched at the ground's disparity land inside the
// building, under its roof, and pull the roof margin facing the left view down, which moves the
// DSM away from that view (about 1 m south here). The visibility test plus the upper-quartile
// cell rule (the defaults) take out part of it. Negative control: without them the full shift.
TEST(PairDsm, VisibilityTestReducesTheWallShift) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  DsmOptions o = TinyOptions(s, out / "before.tif");
  o.visibility_tolerance_m = 0;  // the rasterisation before: plain median, no visibility test
  o.cell_spread_m = 0;
  const WallShifts w = CompareWallShifts(s, o, TinyOptions(s, out / "defaults.tif"), "plain median",
                                         "defaults (visibility + upper quartile)");
  const evaluation::Evaluation &a = w.a, &b = w.b;
  const double shift_a = w.shift_a, shift_b = w.shift_b;
  // Measured: 0.984 m (0.00, +0.98), nmad 0.315 m, 72.6 %; 0.573 m (+0.05, +0.57), nmad
  // 0.287 m, 73.4 % (with eval's renormalised resampling; before it 0.964 m, 0.290 m, 70.2 % and
  // 0.586 m, 0.261 m, 71.0 %: cells beside DSM holes were dropped). Issue 7's bound (0.25 m) is
  // NOT reached (bench/RESULTS.md, dsm). Since SGM's coarse holes give the full range (sgm.cc
  // RangesFromCoarse): 1.248 m (-0.38, +1.19), nmad 0.275 m, 72.1 %; 0.584 m (-0.04, +0.58), nmad
  // 0.283 m, 73.9 %: the plain median's nmad gained more (0.315 -> 0.275 m), so the visibility
  // test then cost 0.008 m of nmad. Before the matcher knew the no-data margins (sgm::MatchTile's
  // masks): 1.094 m, nmad 0.311 m, 72.3 %; 0.539 m, 0.318 m, 74.0 %. With them: 0.979 m
  // (-0.20, +0.96), nmad 0.295 m, 72.4 %; 0.540 m (+0.02, +0.54), nmad 0.316 m, 74.0 %: the
  // plain median lost the matches into the right view's margin, so the visibility test now
  // costs 0.021 m of nmad (margin 0.004 m).
  EXPECT_GT(shift_a, 0.8);
  EXPECT_LT(shift_b, 0.7);
  EXPECT_LT(std::abs(b.alignment.dz), 0.1);
  EXPECT_LE(b.accuracy.all.nmad, a.accuracy.all.nmad + 0.025);
  EXPECT_GE(b.accuracy.all.completeness_1, a.accuracy.all.completeness_1 - 0.005);
}

// The visibility test against an upper envelope (DsmOptions::visibility_dilate_cells: the 3 x 3
// maximum of the first DSM) still hides the wall points under a roof margin whose median they
// pulled down: the wall shift drops further than with the defaults (seed 1 here). Two passes
// and the upper quartile as the occluder, tiled into 97-cell tiles, give the single tile's DSM
// (the stage's context grows with the passes).
TEST(PairDsm, VisibilityEnvelopeReducesTheWallShiftFurther) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  DsmOptions v = TinyOptions(s, out / "envelope.tif");
  v.visibility_dilate_cells = 1;
  const WallShifts w =
      CompareWallShifts(s, TinyOptions(s, out / "defaults.tif"), v, "defaults", "3x3 envelope");
  const evaluation::Evaluation &a = w.a, &b = w.b;
  const double shift_a = w.shift_a, shift_b = w.shift_b;
  // Measured: 0.573 m (0.05, 0.57), nmad 0.287 m, rmse 2.014 m, 73.4 %; envelope 0.483 m (0.10,
  // 0.47), nmad 0.283 m, rmse 2.005 m, 72.5 % (0.9 points of completeness: why it is not the
  // default; bench/RESULTS.md, dsm; before eval's renormalised resampling 0.587 / 0.500 m, nmad
  // 0.261 / 0.264 m, 71.0 / 69.8 %). Since SGM's coarse holes give the full range: 0.584 m
  // (-0.04, 0.58), rmse 1.775 m, 73.9 %; envelope 0.512 m (0.02, 0.51), rmse 1.762 m, 73.1 %; the
  // envelope's nmad 0.011 m above the defaults' (margin 0.016 m).
  EXPECT_LT(shift_b, shift_a - 0.05);
  EXPECT_LT(std::abs(b.alignment.dz), 0.1);
  EXPECT_LE(b.accuracy.all.nmad, a.accuracy.all.nmad + 0.016);

  DsmOptions p = TinyOptions(s, out / "unused.tif");
  p.visibility_dilate_cells = 1;
  p.visibility_quantile = 0.75;
  p.visibility_passes = 2;
  const core::Window grid{0, 0, s.plan.truth_width, s.plan.truth_height};
  const testing::SeamRunner run = [&](const tiling::EngineOptions& eo, const auto& sink) {
    DsmSetup setup = std::move(PrepareDsm(p, eo)).value();
    return setup.engine->Run(setup.pipeline(), setup.plan.grid, sink);
  };
  const core::Raster<float> one = testing::RunIntoRaster(run, Quiet(512, 1), grid).value().first;
  const core::Raster<float> tiled = testing::RunIntoRaster(run, Quiet(97, 2), grid).value().first;
  // Bit-identical, as the seam suite of the defaults (WholePipelinePassesTheSeamSuite).
  const testing::SeamComparison c = testing::CompareRasters(one, tiled);
  EXPECT_EQ(c.differing, 0) << "two passes, tile 97 vs one tile: max |diff| " << c.max_abs_diff;
}

// The lattice triangulation against the exact per-pixel one on the same disparities.
TEST(PairDsm, LatticeTriangulationMatchesExact) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  DsmOptions o = TinyOptions(s, out / "lattice.tif");
  o.fill_radius = 0;
  RunDsm(o, Quiet(512)).value();
  DsmOptions e = o;
  e.out = out / "exact.tif";
  e.exact_triangulation = true;
  RunDsm(e, Quiet(512)).value();
  core::Dataset a = std::move(core::Dataset::Open(o.out)).value();
  core::Dataset b = std::move(core::Dataset::Open(e.out)).value();
  const core::Raster<float> ra = a.ReadFloat(a.full_window(), 1, NAN);
  const core::Raster<float> rb = b.ReadFloat(b.full_window(), 1, NAN);
  int64_t both = 0, nan_differs = 0, over_1cm = 0;
  std::vector<float> diff;
  for (size_t i = 0; i < ra.size(); ++i) {
    const float x = ra.data()[i], y = rb.data()[i];
    if (std::isfinite(x) != std::isfinite(y)) ++nan_differs;
    if (!std::isfinite(x) || !std::isfinite(y)) continue;
    ++both;
    diff.push_back(std::abs(x - y));
    over_1cm += std::abs(x - y) > 0.01f;
  }
  ASSERT_GT(both, 15000);
  std::sort(diff.begin(), diff.end());
  std::printf(
      "lattice vs exact triangulation: %lld cells, median |dh| %.5f m, p99 %.4f m, > 1 cm "
      "%.3f%%, valid in one only %lld\n",
      static_cast<long long>(both), diff[diff.size() / 2], diff[diff.size() * 99 / 100],
      100.0 * over_1cm / both, static_cast<long long>(nan_differs));
  // A point moved by a millimetre may change cell (median of other points): a few cells differ.
  EXPECT_LT(diff[diff.size() / 2], 0.001);
  EXPECT_LT(static_cast<double>(over_1cm) / both, 0.02);
  EXPECT_LT(static_cast<double>(nan_differs) / both, 0.005);
}

// Mean |error| against truth in a band of `band` cells on either side of the tile borders and
// in tile interiors; missing cells counted separately.
struct BandStats {
  double border_mae = 0, interior_mae = 0;
  double border_missing = 0, interior_missing = 0;  // fractions of truth cells
};
BandStats BorderVsInterior(const core::Raster<float>& dsm, const core::Raster<float>& truth,
                           int64_t tile, int64_t band) {
  double s[2] = {0, 0};
  int64_t n[2] = {0, 0}, miss[2] = {0, 0}, cells[2] = {0, 0};
  for (int64_t y = 0; y < dsm.height(); ++y)
    for (int64_t x = 0; x < dsm.width(); ++x) {
      const float t = truth(x, y);
      if (!std::isfinite(t)) continue;
      auto near_border = [&](int64_t c, int64_t size) {
        const int64_t m = c % tile;
        return (c >= tile && m < band) || (m >= tile - band && c + (tile - m) < size);
      };
      const int k = near_border(x, dsm.width()) || near_border(y, dsm.height()) ? 0 : 1;
      ++cells[k];
      const float v = dsm(x, y);
      if (!std::isfinite(v)) {
        ++miss[k];
        continue;
      }
      s[k] += std::min(std::abs(v - t), 6.0f);  // blunders capped at the seed's 6 m threshold
      ++n[k];
    }
  return {s[0] / std::max<int64_t>(n[0], 1), s[1] / std::max<int64_t>(n[1], 1),
          static_cast<double>(miss[0]) / std::max<int64_t>(cells[0], 1),
          static_cast<double>(miss[1]) / std::max<int64_t>(cells[1], 1)};
}

// Determinism and seams: tile sizes 64, 97 and 256 (the grid is 200 x 200 cells, so 256 is one
// tile), 1 and 2 threads, a tiny cache and shuffled tile orders all give the single tile's DSM
// bit for bit. Why exact: every cell is computed through its own rectification block's epipolar
// pixels, whatever tile holds it (a tile across a block border is cut into pieces, below),
// the pyramid grids sit on multiples of the coarsest step, SGM's integer path costs have
// converged within its 48-pixel aggregation halo (a property of the scene, not a guarantee: a
// path could in principle carry a difference further; here no cell differs), and the
// triangulation lattice sits on multiples of its step in the block's epipolar frame (anchored at
// each tile's corner it made 58.6 % of the cells differ by millimetres and a few by up to 1.12 m,
// where a cell's median or visibility flipped).
// Negative control: without the SGM context (halo dropped) the tile borders show.
TEST(PairDsm, WholePipelinePassesTheSeamSuite) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  const DsmOptions o = TinyOptions(s, out / "unused.tif");
  const core::Window grid{0, 0, s.plan.truth_width, s.plan.truth_height};
  ASSERT_EQ(grid.width, 200);
  ASSERT_EQ(grid.height, 200);
  core::Dataset td = std::move(core::Dataset::Open(s.truth())).value();
  const core::Raster<float> truth = td.ReadFloat(td.full_window(), 1, NAN);
  const testing::SeamRunner run = [&](const tiling::EngineOptions& eo, const auto& sink) {
    DsmSetup setup = std::move(PrepareDsm(o, eo)).value();
    return setup.engine->Run(setup.pipeline(), setup.plan.grid, sink);
  };
  const tiling::EngineOptions base = Quiet();
  const std::vector<testing::SeamComparison> res = testing::RunSeamSuite(run, grid, base);
  ASSERT_EQ(res.size(), testing::DefaultSeamVariants().size());
  for (const testing::SeamComparison& c : res)
    std::printf("%s: %lld of %lld cells not bit-identical to one tile, max |diff| %.4f m\n",
                c.variant.c_str(), static_cast<long long>(c.differing),
                static_cast<long long>(c.pixels), c.max_abs_diff);
  testing::ExpectSeamless(res);

  // Across rectification blocks (40 m blocks on the 100 m grid: borders at cells 80 and 160):
  // a tile that straddles a border is processed piece by piece, each through its own block's
  // rectification, so a cell's value does not depend on the tile that holds it. Before (one
  // rectification per tile, that of its centre's block), 20787 / 27054 of the 40000 cells
  // differed from one tile at tiles 64 / 97, 3007 / 4128 by more than 0.5 m, up to 11.4 m.
  DsmOptions ob = o;
  ob.rectification_block_m = 40;
  {
    PairDsmStage stage(PlanDsm(ob).value(), ob, 0, 1);
    ASSERT_EQ(stage.BlockPieces({64, 64, 64, 64}).size(), 4u);  // crosses cell 80 both ways
    ASSERT_EQ(stage.BlockPieces({0, 0, 64, 64}).size(), 1u);
  }
  const testing::SeamRunner run_blocks = [&](const tiling::EngineOptions& eo, const auto& sink) {
    DsmSetup setup = std::move(PrepareDsm(ob, eo)).value();
    return setup.engine->Run(setup.pipeline(), setup.plan.grid, sink);
  };
  const std::vector<testing::SeamComparison> blocks = testing::RunSeamSuite(
      run_blocks, grid, base,
      {{64, 1, false, 0}, {64, 2, true, 99}, {97, 1, false, 0}, {97, 2, true, 98}});
  for (const testing::SeamComparison& c : blocks)
    std::printf("40 m blocks, %s: %lld of %lld cells not bit-identical to one tile\n",
                c.variant.c_str(), static_cast<long long>(c.differing),
                static_cast<long long>(c.pixels));
  testing::ExpectSeamless(blocks);

  // Negative control: without the SGM context (halo dropped), tile borders show.
  tiling::EngineOptions ref_opts = base;
  ref_opts.tile_size = 256;
  ref_opts.threads = 1;
  const core::Raster<float> ref = testing::RunIntoRaster(run, ref_opts, grid).value().first;
  tiling::EngineOptions nh = base;
  nh.drop_halo = true;
  nh.tile_size = 64;
  const core::Raster<float> t = testing::RunIntoRaster(run, nh, grid).value().first;
  const BandStats bs = BorderVsInterior(t, truth, 64, 3);
  const BandStats rs = BorderVsInterior(ref, truth, 64, 3);
  std::printf(
      "negative control (halo dropped, tile 64): border band mae %.3f m (one tile %.3f), "
      "missing %.2f%% (one tile %.2f%%), %lld cells not bit-identical\n",
      bs.border_mae, rs.border_mae, 100 * bs.border_missing, 100 * rs.border_missing,
      static_cast<long long>(testing::CompareRasters(ref, t).differing));
  // Measured: mae 0.737 m vs 0.793 m, missing 22.92 % vs 18.16 %.
  EXPECT_TRUE(bs.border_mae > rs.border_mae + 0.02 || bs.border_missing > rs.border_missing + 0.005)
      << "the seam measurement does not notice a dropped halo";
}

// A grid reaching past the images (as `run`'s AOI, the common footprint of all views, does for
// most pairs): the pair's common footprint widened by 40 m to the east and the south, where the
// epipolar images are no data. Before, 1234 of the 271816 cells of /work/repro's pair differed
// between tiles 256 and 1024 (up to 38 m): SGM paths kept their state across flat no-data, and
// the pyramid grew coarse disparities into holes without bound (PairDsmStage::ProcessPiece,
// sgm's RangesFromCoarse); here tiles 64 / 256 (tiny cache, shuffled) / 97 differed from one
// tile in 3819 / 2232 / 3268 of the 219024 cells, up to 47.7 m; now in 0 / 0 / 27 (see below).
TEST(PairDsm, GridPastTheImagesPassesTheSeamSuite) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  DsmOptions o = TinyOptions(s, out / "unused.tif");
  o.aoi.reset();
  const DsmPlan footprint = PlanDsm(o).value();  // the grid on the pair's common footprint
  const core::GeoTransform& gt = footprint.grid.transform;
  const double res = gt.PixelSizeX();
  const double xmin = gt.c[0], ymax = gt.c[3];
  const double xmax = xmin + res * footprint.grid.width;
  const double ymin = ymax - res * footprint.grid.height;
  o.aoi = std::array<double, 4>{xmin, ymin - 40, xmax + 40, ymax};
  o.epsg = footprint.grid.epsg;
  o.resolution = res;
  const int64_t past = static_cast<int64_t>(std::lround(40 / res));  // cells past the footprint
  const core::Window grid{0, 0, footprint.grid.width + past, footprint.grid.height + past};
  const testing::SeamRunner run = [&](const tiling::EngineOptions& eo, const auto& sink) {
    DsmSetup setup = std::move(PrepareDsm(o, eo)).value();
    EXPECT_EQ(setup.plan.grid.width, grid.width);
    EXPECT_EQ(setup.plan.grid.height, grid.height);
    return setup.engine->Run(setup.pipeline(), setup.plan.grid, sink);
  };
  const std::vector<testing::SeamComparison> res_cmp = testing::RunSeamSuite(
      run, grid, Quiet(), {{64, 1, false, 0}, {256, 2, true, 256}, {97, 1, false, 0}});
  for (const testing::SeamComparison& c : res_cmp)
    std::printf(
        "grid 40 m past the images, %s: %lld of %lld cells not bit-identical to one tile, "
        "max |diff| %.4f m\n",
        c.variant.c_str(), static_cast<long long>(c.differing), static_cast<long long>(c.pixels),
        c.max_abs_diff);
  // All three bit-identical. Before the matcher knew the no-data margins (sgm::MatchTile's
  // masks), tile 97 differed in 27-35 cells (up to 0.75 m): SGM's path memory beyond its 48 px
  // aggregation halo over the hashed noise that fills the strips (FillNodataWithNoise), where
  // the census costs say little and paths coalesce slowly; 128 px of halo made it exact. The
  // paths now restart after a pixel of no data, as at the image border, so what a path carries
  // into the footprint no longer depends on where the tile's window starts in the strip. With
  // the smaller ranges and the cut but without the restart, tiles 64 / 256 / 97 differed in
  // 4 / 46 / 32 cells, and 46 with a 128 px halo.
  testing::ExpectSeamless(res_cmp);

  // The case is real: the widened strips hold no data (beyond the footprint, 10 m of slack for
  // the footprint's height), the footprint mostly does.
  const core::Raster<float> one = testing::RunIntoRaster(run, Quiet(1024, 1), grid).value().first;
  int64_t strip = 0, strip_valid = 0, inside = 0, inside_valid = 0;
  const int64_t slack = static_cast<int64_t>(std::lround(10 / res));
  for (int64_t y = 0; y < grid.height; ++y)
    for (int64_t x = 0; x < grid.width; ++x) {
      const bool valid = std::isfinite(one(x, y));
      if (x >= footprint.grid.width + slack || y >= footprint.grid.height + slack) {
        ++strip;
        strip_valid += valid;
      } else if (x < footprint.grid.width && y < footprint.grid.height) {
        ++inside;
        inside_valid += valid;
      }
    }
  std::printf("valid: %.1f%% of the footprint, %lld of %lld cells of the strips past it\n",
              100.0 * inside_valid / inside, static_cast<long long>(strip_valid),
              static_cast<long long>(strip));
  EXPECT_GT(strip, 0);
  EXPECT_EQ(strip_valid, 0);
  EXPECT_GT(static_cast<double>(inside_valid) / inside, 0.5);
}

// The memory plan against what a thread really keeps: SGM's context (sgm::MatchBytesBound per
// piece, PairDsmStage::ThreadScratchBytes) is one per thread for all pair stages, so matching
// a second pair on the same thread's scratch does not add a second context. Before, each stage
// kept its own per thread and ScratchBytes assumed about 40 disparities per pixel: a `run` tile
// of 10 pairs held 10 contexts per thread, 5.2 GiB at --memory-budget 4G (bench/RESULTS.md).
TEST(PairDsm, MemoryPlanCoversTheMatcherScratchOfAllPairStages) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  const DsmOptions o23 = TinyOptions(s, out / "a.tif");
  DsmOptions o13 = o23;
  o13.image1 = s.Image(1);
  const core::Window grid{0, 0, s.plan.truth_width, s.plan.truth_height};
  tiling::Scratch scratch;  // one thread's, for every stage below
  size_t most = 0;
  for (const auto& [opts, window] :
       {std::pair{o23, grid}, std::pair{o13, grid}, std::pair{o23, core::Window{64, 64, 64, 64}}}) {
    DsmSetup setup = std::move(PrepareDsm(opts, Quiet(512, 1))).value();
    const PairDsmStage& stage = *setup.stage;
    // One cache per setup, as the engine has: source ids are per engine (0 is img_02 here and
    // img_01 in o13), so a shared cache would hand one file's blocks to the other.
    tiling::BlockCache cache(size_t{64} << 20);
    std::vector<core::Raster<float>> inputs;
    for (const tiling::SourceRequest& r : stage.Footprint(window)) {
      const core::Window w = r.window();
      inputs.push_back(w.empty() ? core::Raster<float>(w)
                                 : setup.engine->source(r.source).Read(w, cache, r.source));
    }
    core::Raster<float> dsm(window);
    const size_t before = PairDsmStage::MatcherScratch(scratch).peak_bytes();
    stage.Process(inputs, dsm, scratch);
    const size_t planned = stage.ThreadScratchBytes(window);
    const size_t held = PairDsmStage::MatcherScratch(scratch).peak_bytes();
    most = std::max(most, planned);
    std::printf("%s / %s %lldx%lld: SGM context %.2f MiB (was %.2f), planned per thread %.2f MiB\n",
                stage.plan().name1.c_str(), stage.plan().name2.c_str(),
                static_cast<long long>(window.width), static_cast<long long>(window.height),
                held / 1048576.0, before / 1048576.0, planned / 1048576.0);
    EXPECT_LE(held, most) << "a thread holds more than the largest planned context";
    // Measured: the first window's context (a fresh one, so held = what it needed) 19.2 MiB
    // against 41.5 MiB planned (2.16x: the full range at every pixel inside image 1, and
    // triangulation's points; the matcher gives most of them a narrow range from the coarse
    // level, and the pixels outside one SIMD step); img_01 / img_03 (range 145 px) then grows the
    // same context to 39.2 MiB, under its 68.4 MiB. Before the matcher knew the no-data
    // margins (sgm::MatchTile's masks): 40.7 MiB held, 58.0 MiB planned (1.42x), then 102.4
    // against 124.7 MiB.
    if (before == 0) {
      EXPECT_LE(planned, held * 2.4);
    }
  }
  // The engine reserves it per thread, outside the tiles in flight, within the budget.
  DsmSetup setup = std::move(PrepareDsm(o23, Quiet(512, 2))).value();
  const core::Result<tiling::RunReport> r =
      setup.engine->Run(setup.pipeline(), setup.plan.grid,
                        [](const core::Raster<float>&) { return core::Status::Ok(); });
  ASSERT_TRUE(r.ok()) << r.status().message();
  const tiling::MemoryPlan& m = r->memory;
  EXPECT_EQ(m.thread_scratch, 2 * setup.stage->ThreadScratchBytes(
                                      setup.engine->BranchWindow(setup.pipeline(), grid)));
  EXPECT_LE(m.gdal_cache + m.block_cache + m.tokens * m.tile_bytes + m.thread_scratch, m.budget);
}

TEST(PairDsm, BadInputGivesClearErrors) {
  const Scene& s = TinyScene();
  testing::TempDir out;
  auto message = [&](const DsmOptions& o) {
    core::Result<DsmPlan> p = PlanDsm(o);
    return p.ok() ? std::string("ok") : p.message();
  };
  DsmOptions o = TinyOptions(s, out / "x.tif");
  // img_02 / img_04 meet at 2.5 degrees.
  DsmOptions narrow = o;
  narrow.image2 = s.Image(4);
  EXPECT_NE(message(narrow).find("pair img_02 / img_04: the lines of sight meet at 2.47 degrees "
                                 "at the scene centre, below the minimum 5 degrees"),
            std::string::npos)
      << message(narrow);
  DsmOptions far = o;
  far.aoi = std::array<double, 4>{(*o.aoi)[0] + 5000, (*o.aoi)[1], (*o.aoi)[2] + 5000, (*o.aoi)[3]};
  EXPECT_NE(message(far).find("lies outside the pair's common footprint"), std::string::npos)
      << message(far);
  DsmOptions missing = o;
  testing::TempDir partial;
  std::filesystem::copy_file(s.orientation + "/img_02.RPB", partial / "img_02.RPB");
  missing.orientation = partial.path();
  EXPECT_NE(message(missing).find("no corrected RPC " + partial.path() + "/img_03.RPB for image " +
                                  s.Image(3)),
            std::string::npos)
      << message(missing);
  DsmOptions same = o;
  same.image2 = same.image1;
  EXPECT_NE(message(same).find("IMG1 and IMG2 are the same file"), std::string::npos);
  DsmOptions noepsg = o;
  noepsg.epsg = 0;
  EXPECT_EQ(message(noepsg), "--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32611)");
  DsmOptions heights = o;
  heights.height_range = std::array<double, 2>{400, 300};
  EXPECT_EQ(message(heights), "--height-range 400 300: needs HMIN < HMAX (metres)");
  DsmOptions quantile = o;
  quantile.visibility_quantile = 0.3;
  EXPECT_EQ(message(quantile), "the visibility quantile must be 0 (the cell rule) or in [0.5, 1]");
  DsmOptions passes = o;
  passes.visibility_passes = 0;
  EXPECT_EQ(message(passes), "the visibility passes must be 1..4");
  DsmOptions dilate = o;
  dilate.visibility_dilate_cells = 4;
  EXPECT_EQ(message(dilate), "the visibility dilation must be 0..3 cells");
  // A pair of images of different places.
  const std::string pleiades = testing::DataPath("pleiades-s2p/pair/img_01.tif");
  if (std::filesystem::exists(pleiades)) {
    DsmOptions apart;
    apart.image1 = s.Image(2);
    apart.image2 = pleiades;
    apart.out = out / "y.tif";
    apart.height_range = std::array<double, 2>{0, 400};
    EXPECT_NE(message(apart).find("pair img_02 / img_01: the images do not overlap on the ground"),
              std::string::npos)
        << message(apart);
  }
}

// The real Pleiades pair (Reunion, 2300 m of relief), compared with the peer's s2p DSM (a peer
// result, not truth).
TEST(PairDsm, PleiadesPairAgainstS2p) {
  const std::string dir = testing::DataPath("pleiades-s2p/pair/");
  SAT2DSM_REQUIRE_FILE(dir + "s2p_dsm.tif");
  core::Dataset ref = std::move(core::Dataset::Open(dir + "s2p_dsm.tif")).value();
  const core::Raster<float> z = ref.ReadFloat(ref.full_window(), 1, NAN);
  float lo = 1e9f, hi = -1e9f;
  for (float v : z.values())
    if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  const core::GeoTransform gt = ref.geotransform();
  double x0, y0, x1, y1;
  gt.PixelToGeo(0, 0, x0, y1);
  gt.PixelToGeo(static_cast<double>(ref.width()), static_cast<double>(ref.height()), x1, y0);
  testing::TempDir out;
  DsmOptions o;
  o.image1 = dir + "img_01.tif";
  o.image2 = dir + "img_02.tif";
  o.out = out / "pleiades.tif";
  o.aoi = std::array<double, 4>{x0, y0, x1, y1};
  o.epsg = ref.epsg();
  o.resolution = gt.PixelSizeX();
  // The height range a user takes from a coarse DEM (here the peer's, with 50 m of margin).
  o.height_range = std::array<double, 2>{std::floor(lo) - 50.0, std::ceil(hi) + 50.0};
  o.reference = dir + "s2p_dsm.tif";
  const DsmRun r = RunDsm(o, Quiet(256)).value();
  const nlohmann::json& e = r.reference;
  std::printf(
      "Pleiades pair (%.1f deg, heights [%.0f, %.0f] m, d [%d, %d] px): %lld x %lld cells, %.1f%% "
      "valid in %.1f s; vs s2p after lsq shift (%.2f, %.2f, %.2f) m: median %.3f m, nmad %.3f m, "
      "|diff| < 1 m %.1f%%, < 2 m %.1f%%\n",
      r.plan.pair.intersection_deg, r.plan.h_min, r.plan.h_max, r.plan.pair.dmin, r.plan.pair.dmax,
      static_cast<long long>(r.cells / r.plan.grid.height),
      static_cast<long long>(r.plan.grid.height), 100.0 * r.valid_cells / r.cells,
      r.report.wall_seconds, e["dx"].get<double>(), e["dy"].get<double>(), e["dz"].get<double>(),
      e["median"].get<double>(), e["nmad"].get<double>(), 100 * e["completeness_1m"].get<double>(),
      100 * e["completeness_2m"].get<double>());
  EXPECT_GT(static_cast<double>(r.valid_cells) / r.cells, 0.5);
  EXPECT_LT(e["nmad"].get<double>(), 1.0);
  EXPECT_GT(e["completeness_2m"].get<double>(), 0.5);
}

}  // namespace
}  // namespace sat2dsm::stages::dsm

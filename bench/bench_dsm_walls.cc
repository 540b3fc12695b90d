// Bias of the per-pair DSM near walls: seeds x matcher/post-processing variants on simulated
// scenes with exact cameras (the simulator's truth RPCs as the orientation folder), each DSM
// evaluated against the truth DSM (least-squares 3D shift, then NMAD / RMSE / completeness).
// Plain main: bench_dsm_walls [size_m=200] [seeds=1,2,3,4,5] [VARIANT...]; modes `e2e` and `block`
// below.
// VARIANT = name:key=value,key=value (keys: census=WxH, lr=N, subpixel=0|1, speckle=N,
// p1=N, p2=N, p2g=F, fill=R, band=K (edge_band_px), step=M (edge_step_m), fstep=M
// (fill_step_m), gap=N (edge_max_gap_px), both=1 (both sides of steps),
// wall=M (wall_slope_m), wr=N (wall_radius_px), conf=C (min_confidence), cr=N
// (confidence_radius_px),
// gm=R (guided_radius), gs=S (guided_sigma_grey), spread=M (cell_spread_m),
// uq=Q (cell_upper_quantile), ramp=R (ramp_radius_px), rtol=T (ramp_tolerance_px),
// vis=M (visibility_tolerance_m), vq=Q (visibility_quantile), vd=N (visibility_dilate_cells),
// vp=N (visibility_passes), tile=N (engine tile size), levels=N (sgm pyramid_levels),
// refine=N (sgm refine_radius), views=I/J; names diag* and oracle* are the diagnostics below);
// without variants: the built-in table. The oracle's DSM is written as <scene>/<variant>.tif
// like the others'. Scenes are simulated (preset tiny) into
// /tmp/bench_dsm_walls/<size>m_s<seed> ($BENCH_DSM_WALLS_DIR instead of /tmp/bench_dsm_walls)
// when missing. Error maps of every run:
// <scene>/<variant>_eval/error_map.png (+-3 m).
#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "bench/bench_support.h"
#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "stages/dsm/discontinuity.h"
#include "stages/dsm/dsm.h"
#include "stages/evaluation/evaluate.h"
#include "stages/orientation/truth_check.h"
#include "stages/simulation/simulate.h"
#include "tiling/footprint.h"

using namespace sat2dsm;

namespace {

std::vector<std::string> Split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  for (std::string item; std::getline(ss, item, sep);)
    if (!item.empty()) out.push_back(item);
  return out;
}

struct Variant {
  std::string name;
  std::vector<std::pair<std::string, std::string>> keys;
  int view1 = 2, view2 = 3;
};

Variant ParseVariant(const std::string& spec) {
  Variant v;
  const size_t colon = spec.find(':');
  v.name = spec.substr(0, colon);
  if (colon == std::string::npos) return v;
  for (const std::string& kv : Split(spec.substr(colon + 1), ',')) {
    const size_t eq = kv.find('=');
    if (eq == std::string::npos) throw std::runtime_error("variant key without '=': " + kv);
    v.keys.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
  }
  return v;
}

// Applies a variant's keys to the options (starting from the defaults of `sat2dsm dsm`).
void Apply(const Variant& v, stages::dsm::DsmOptions& o, Variant& views, int64_t& tile_size) {
  for (const auto& [k, val] : v.keys) {
    if (k == "census") {
      const std::vector<std::string> wh = Split(val, 'x');
      o.sgm.census_width = std::stoi(wh.at(0));
      o.sgm.census_height = std::stoi(wh.at(1));
    } else if (k == "lr") {
      o.sgm.lr_max_diff = std::stoi(val);
    } else if (k == "subpixel") {
      o.sgm.subpixel = val != "0";
    } else if (k == "speckle") {
      o.sgm.speckle_window = std::stoi(val);
    } else if (k == "p2") {
      o.sgm.p2 = std::stoi(val);
    } else if (k == "p1") {
      o.sgm.p1 = std::stoi(val);
    } else if (k == "p2g") {
      o.sgm.p2_gradient_scale = std::stof(val);
    } else if (k == "fill") {
      o.fill_radius = std::stoi(val);
    } else if (k == "band") {
      o.edge_band_px = std::stoi(val);
    } else if (k == "step") {
      o.edge_step_m = std::stod(val);
    } else if (k == "gap") {
      o.edge_max_gap_px = std::stoi(val);
    } else if (k == "both") {
      o.edge_occluded_side_only = val == "0";
    } else if (k == "wall") {
      o.wall_slope_m = std::stod(val);
    } else if (k == "wr") {
      o.wall_radius_px = std::stoi(val);
    } else if (k == "conf") {
      o.min_confidence = std::stod(val);
    } else if (k == "cr") {
      o.confidence_radius_px = std::stoi(val);
    } else if (k == "gm") {
      o.guided_radius = std::stoi(val);
    } else if (k == "gs") {
      o.guided_sigma_grey = std::stod(val);
    } else if (k == "spread") {
      o.cell_spread_m = std::stod(val);
    } else if (k == "uq") {
      o.cell_upper_quantile = std::stod(val);
    } else if (k == "ramp") {
      o.ramp_radius_px = std::stoi(val);
    } else if (k == "rtol") {
      o.ramp_tolerance_px = std::stod(val);
    } else if (k == "levels") {
      o.sgm.pyramid_levels = std::stoi(val);
    } else if (k == "refine") {
      o.sgm.refine_radius = std::stoi(val);
    } else if (k == "vis") {
      o.visibility_tolerance_m = std::stod(val);
    } else if (k == "vq") {
      o.visibility_quantile = std::stod(val);
    } else if (k == "vd") {
      o.visibility_dilate_cells = std::stoi(val);
    } else if (k == "vp") {
      o.visibility_passes = std::stoi(val);
    } else if (k == "tile") {
      tile_size = std::stoll(val);
    } else if (k == "fstep") {
      o.fill_step_m = std::stod(val);
    } else if (k == "views") {
      const std::vector<std::string> ij = Split(val, '/');
      views.view1 = std::stoi(ij.at(0));
      views.view2 = std::stoi(ij.at(1));
    } else {
      throw std::runtime_error("unknown variant key: " + k);
    }
  }
}

// The tiny scene in `dir` (simulated there when missing) with the simulator's exact RPCs written
// to <dir>/truth_orientation.
simulation::ScenePlan TinyScene(const std::string& dir, double size_m, int seed) {
  simulation::SimulationOptions so;
  so.preset = "tiny";
  so.seed = static_cast<uint64_t>(seed);
  so.out_dir = dir;
  so.size_m = size_m;
  so.threads = 1;
  simulation::ScenePlan plan = std::move(simulation::PlanScene(so)).value();
  if (!std::filesystem::exists(dir + "/truth_dsm.tif")) simulation::WriteScene(plan).ThrowIfError();
  const std::string orient = dir + "/truth_orientation";
  std::filesystem::create_directories(orient);
  for (const auto& v : plan.views)
    core::WriteRpb(orient + "/" + v.name + ".RPB", v.rpc_true).ThrowIfError();
  return plan;
}

// The variant's options for the scene's pair on its truth grid, and the engine's tile size.
stages::dsm::DsmOptions VariantOptions(const Variant& var, const simulation::ScenePlan& plan,
                                       const std::string& dir, const std::string& orientation,
                                       const std::string& out, int64_t& tile_size) {
  stages::dsm::DsmOptions o;
  Variant views;
  Apply(var, o, views, tile_size);
  o.image1 = dir + "/" + plan.views[views.view1 - 1].name + ".tif";
  o.image2 = dir + "/" + plan.views[views.view2 - 1].name + ".tif";
  o.orientation = orientation;
  const double res = plan.truth_res;
  o.aoi = std::array<double, 4>{plan.truth_x_min, plan.truth_y_max - res * plan.truth_height,
                                plan.truth_x_min + res * plan.truth_width, plan.truth_y_max};
  o.epsg = plan.epsg;
  o.resolution = res;
  o.out = out;
  return o;
}

// The geometric oracle: the truth DSM's own disparities (truth points splatted into the left
// epipolar image, the highest per pixel, i.e. the one the left view sees) through the same
// triangulation, per-cell median and hole fill as the pipeline. Whatever shift remains is not
// the matcher's.
core::Raster<float> OracleDisparity(const stages::dsm::DsmSetup& setup,
                                    const evaluation::DemGrid& truth) {
  const stages::dsm::DsmPlan& plan = setup.plan;
  const tiling::OutputGrid& grid = plan.grid;
  const auto g = setup.stage->Geometry(grid.full_window());
  const core::Window lw = g.left_out;
  core::Raster<float> disp(lw, NAN), top(lw, -1e30f);
  tiling::CrsTransform to_ll(grid.wkt);
  const int sub = 4;  // samples per truth cell side
  for (int64_t r = 0; r < truth.height(); ++r) {
    std::vector<double> x, y, h;
    for (int64_t c = 0; c < truth.width(); ++c) {
      const float z = truth.z(c, r);
      for (int j = 0; j < sub; ++j)
        for (int i = 0; i < sub; ++i) {
          double gx, gy;
          truth.transform.PixelToGeo(c + (i + 0.5) / sub, r + (j + 0.5) / sub, gx, gy);
          x.push_back(gx);
          y.push_back(gy);
          h.push_back(z);
        }
      // Walls (the DSM has none): vertical samples every 0.25 m on each cell side facing a
      // lower neighbour, so that a wall's pixels see the wall, not the ground behind it.
      static constexpr int kSides[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
      for (const auto& sd : kSides) {
        const int64_t nc = c + sd[0], nr = r + sd[1];
        if (nc < 0 || nr < 0 || nc >= truth.width() || nr >= truth.height()) continue;
        const float zn = truth.z(nc, nr);
        if (!(z - zn > 0.5f)) continue;
        for (int i = 0; i < sub; ++i)
          for (float hh = zn + 0.125f; hh < z; hh += 0.25f) {
            const double t = (i + 0.5) / sub;
            const double pc = sd[0] ? c + (sd[0] > 0 ? 1.0 : 0.0) : c + t;
            const double pr = sd[1] ? r + (sd[1] > 0 ? 1.0 : 0.0) : r + t;
            double gx, gy;
            truth.transform.PixelToGeo(pc, pr, gx, gy);
            x.push_back(gx);
            y.push_back(gy);
            h.push_back(hh);
          }
      }
    }
    to_ll.Transform(x.size(), x.data(), y.data());
    for (size_t k = 0; k < x.size(); ++k) {
      if (!std::isfinite(h[k])) continue;
      const Eigen::Vector2d e1 = g.rect.ToEpi1(plan.camera1->Project(x[k], y[k], h[k]));
      const Eigen::Vector2d e2 = g.rect.ToEpi2(plan.camera2->Project(x[k], y[k], h[k]));
      const int64_t u = static_cast<int64_t>(std::floor(e1.x())) - lw.x0;
      const int64_t v = static_cast<int64_t>(std::floor(e1.y())) - lw.y0;
      if (u < 0 || v < 0 || u >= lw.width || v >= lw.height) continue;
      if (h[k] > top(u, v)) {
        top(u, v) = static_cast<float>(h[k]);
        disp(u, v) = static_cast<float>(e1.x() - e2.x());
      }
    }
  }
  return disp;
}

evaluation::DemGrid OracleDsm(const stages::dsm::DsmOptions& o, const evaluation::DemGrid& truth) {
  tiling::EngineOptions e;
  e.progress = false;
  stages::dsm::DsmSetup setup = std::move(stages::dsm::PrepareDsm(o, e)).value();
  const stages::dsm::DsmPlan& plan = setup.plan;
  const tiling::OutputGrid& grid = plan.grid;
  const auto g = setup.stage->Geometry(grid.full_window());
  const core::Window lw = g.left_out;
  const core::Raster<float> disp = OracleDisparity(setup, truth);
  tiling::CrsTransform to_grid("", grid.wkt);
  std::vector<std::pair<int64_t, float>> cells;
  for (int64_t v = 0; v < lw.height; ++v)
    for (int64_t u = 0; u < lw.width; ++u) {
      if (!std::isfinite(disp(u, v))) continue;
      const stages::epipolar::GroundPoint q = stages::epipolar::Triangulate(
          g.rect, *plan.camera1, *plan.camera2, lw.x0 + u + 0.5, lw.y0 + v + 0.5, disp(u, v));
      if (!q.ok) continue;
      double px = q.lon, py = q.lat, c, r;
      to_grid.Transform(1, &px, &py);
      grid.transform.GeoToPixel(px, py, c, r);
      const int64_t ci = static_cast<int64_t>(std::floor(c)),
                    ri = static_cast<int64_t>(std::floor(r));
      if (ci < 0 || ri < 0 || ci >= grid.width || ri >= grid.height) continue;
      cells.emplace_back(ri * grid.width + ci, static_cast<float>(q.h));
    }
  core::Raster<float> raw(grid.full_window(), NAN);
  stages::dsm::RasterizeCells(cells, o.cell_spread_m, o.cell_upper_quantile, raw.data());
  evaluation::DemGrid out;
  out.z = core::Raster<float>(grid.full_window());
  tiling::Scratch scratch;
  stages::dsm::HoleFillStage(o.fill_radius, grid.full_window(), o.fill_step_m)
      .Process(raw, out.z, scratch);
  out.transform = grid.transform;
  out.wkt = grid.wkt;
  out.name = "oracle";
  return out;
}

// Where the matcher errs: SGM's disparities (the pipeline's resampling, stretch and matcher on
// one window) against the oracle's, per class of true neighbourhood within +-4 px: flat, or
// beside a step of more than 2 m, by the side the higher surface lies on.
void DiagnoseEdges(const stages::dsm::DsmOptions& o, const evaluation::DemGrid& truth) {
  tiling::EngineOptions e;
  e.progress = false;
  stages::dsm::DsmSetup setup = std::move(stages::dsm::PrepareDsm(o, e)).value();
  const stages::dsm::DsmPlan& plan = setup.plan;
  const auto g = setup.stage->Geometry(plan.grid.full_window());
  const core::Raster<float> truth_d = OracleDisparity(setup, truth);
  const core::Window lw = g.left_out;
  core::Raster<float> left(g.sgm.left), right(g.sgm.right);
  for (int k = 0; k < 2; ++k) {
    core::Dataset ds = std::move(core::Dataset::Open(k ? o.image2 : o.image1)).value();
    const core::Raster<float> img = ds.ReadFloat(ds.full_window(), 1, NAN);
    core::Raster<float>& out = k ? right : left;
    stages::epipolar::ResampleEpipolar(k ? g.rect.epi_to_img2 : g.rect.epi_to_img1, img, out);
    for (float& v : out.values())
      v = std::isfinite(v) ? static_cast<float>((v - plan.stretch_lo) * plan.stretch_gain) : 0.0f;
  }
  core::Raster<float> disp(lw);
  stages::sgm::SgmContext ctx;
  stages::sgm::MatchTile(plan.sgm, left, right, &disp, nullptr, &ctx).ThrowIfError();
  if (o.guided_radius > 0)
    stages::dsm::GuidedMedian(disp, left, o.guided_radius, static_cast<float>(o.guided_sigma_grey));
  if (const char* dump = std::getenv("BENCH_DSM_WALLS_DUMP")) {  // debugging aid: the rasters
    const std::string d = dump;
    std::printf(
        "dump: left window %lld,%lld, right window %lld,%lld, disparity window "
        "%lld,%lld %lldx%lld\n",
        static_cast<long long>(left.window().x0), static_cast<long long>(left.window().y0),
        static_cast<long long>(right.window().x0), static_cast<long long>(right.window().y0),
        static_cast<long long>(lw.x0), static_cast<long long>(lw.y0),
        static_cast<long long>(lw.width), static_cast<long long>(lw.height));
    core::WriteGeoTiff(d + "/left.tif", left, {}).ThrowIfError();
    core::WriteGeoTiff(d + "/right.tif", right, {}).ThrowIfError();
    core::WriteGeoTiff(d + "/sgm.tif", disp, {}).ThrowIfError();
    core::WriteGeoTiff(d + "/true.tif", truth_d, {}).ThrowIfError();
  }
  const double k = plan.pair.k_min;  // disparity px per metre
  const float step = static_cast<float>(2.0 * std::abs(k));
  const char* names[9] = {"flat",
                          "low, high on left",
                          "low, high on right",
                          "low, high above",
                          "low, high below",
                          "high, low on left",
                          "high, low on right",
                          "high, low above",
                          "high, low below"};
  double sum[9] = {}, n[9] = {}, bad[9] = {}, miss[9] = {};
  const float sign = k > 0 ? 1.0f : -1.0f;  // sign * d grows with height
  for (int64_t v = 4; v < lw.height - 4; ++v)
    for (int64_t u = 4; u < lw.width - 4; ++u) {
      const float t = truth_d(u, v);
      if (!std::isfinite(t)) continue;
      int cls = 0;
      for (int r = 1; r <= 4 && cls == 0; ++r) {
        const float nb[4] = {truth_d(u - r, v), truth_d(u + r, v), truth_d(u, v - r),
                             truth_d(u, v + r)};
        for (int q = 0; q < 4 && cls == 0; ++q) {
          if (!std::isfinite(nb[q])) continue;
          const float up = sign * (nb[q] - t);
          if (up > step) cls = 1 + q;
          if (up < -step) cls = 5 + q;
        }
      }
      const float d = disp(u, v);
      if (!std::isfinite(d)) {
        ++miss[cls];
        continue;
      }
      ++n[cls];
      sum[cls] += (d - t) / k;
      bad[cls] += std::abs(d - t) > 1;
    }
  for (int c = 0; c < 9; ++c)
    std::printf(
        "  %-20s %7.0f px, %4.1f%% invalid, mean height error %+.2f m, |err| > 1 px %4.1f%%\n",
        names[c], n[c] + miss[c], 100 * miss[c] / std::max(1.0, n[c] + miss[c]),
        sum[c] / std::max(1.0, n[c]), 100 * bad[c] / std::max(1.0, n[c]));
}

// One DSM of the end-to-end chain (issue 7): `bench_dsm_walls e2e SCENE_DIR SIZE SEED ORIENT_DIR
// OUT [VARIANT]` runs the pair img_02 / img_03 of the tiny scene in SCENE_DIR (simulated there
// when missing) with the corrected RPCs of ORIENT_DIR (what `sat2dsm orient` wrote; `truth` = the
// simulator's exact RPCs) on the truth grid, as `sat2dsm dsm ... --orientation ORIENT_DIR` with
// the variant's keys, and prints its shift against the truth DSM:
// "e2e <variant> dx dy dz nmad rmse <1m% valid%".
int EndToEnd(int argc, char** argv) {
  if (argc < 7) {
    std::fprintf(stderr,
                 "usage: bench_dsm_walls e2e SCENE_DIR SIZE SEED ORIENT_DIR|truth OUT [VARIANT]\n");
    return 2;
  }
  const std::string dir = argv[2];
  const simulation::ScenePlan plan = TinyScene(dir, std::stod(argv[3]), std::stoi(argv[4]));
  std::string orient = argv[5];
  if (orient == "truth") orient = dir + "/truth_orientation";
  const Variant var = ParseVariant(argc > 7 ? argv[7] : "default");
  int64_t tile_size = tiling::EngineOptions{}.tile_size;  // as `sat2dsm dsm`
  const stages::dsm::DsmOptions o = VariantOptions(var, plan, dir, orient, argv[6], tile_size);
  tiling::EngineOptions e;
  e.threads = 1;
  e.tile_size = tile_size;
  e.progress = false;
  const stages::dsm::DsmRun r = std::move(stages::dsm::RunDsm(o, e)).value();
  const evaluation::DemGrid truth = std::move(evaluation::LoadDem(dir + "/truth_dsm.tif")).value();
  const evaluation::DemGrid dsm = std::move(evaluation::LoadDem(o.out)).value();
  const evaluation::Evaluation ev =
      std::move(evaluation::Evaluate(dsm, truth, evaluation::EvaluateOptions{})).value();
  const evaluation::ErrorStats& a = ev.accuracy.all;
  std::printf("e2e %s %+.3f %+.3f %+.3f %.3f %.3f %.1f %.1f\n", var.name.c_str(),
              ev.alignment.shift.x, ev.alignment.shift.y, ev.alignment.dz, a.nmad, a.rmse,
              100 * a.completeness_1,
              100.0 * static_cast<double>(r.valid_cells) / static_cast<double>(r.cells));
  return 0;
}

// Where an orientation puts the block (issue 7): `bench_dsm_walls block SCENE_DIR SIZE SEED
// ORIENT_DIR...` prints, per folder of corrected RPCs (what `sat2dsm orient --out` wrote), the
// ground displacement of the whole block against the simulator's true cameras
// (orientation::BlockDisplacement at the scene centre, east / north / up metres): the shift a DSM
// made with those RPCs would have with perfect matching. "block <dir> dx dy dz misfit_px".
int Block(int argc, char** argv) {
  if (argc < 6) {
    std::fprintf(stderr, "usage: bench_dsm_walls block SCENE_DIR SIZE SEED ORIENT_DIR...\n");
    return 2;
  }
  const std::string dir = argv[2];
  const simulation::ScenePlan plan = TinyScene(dir, std::stod(argv[3]), std::stoi(argv[4]));
  std::vector<core::RpcCamera> truth;
  for (const simulation::ViewPlan& v : plan.views) truth.emplace_back(v.rpc_true);
  const Eigen::Vector3d centre(plan.centre.lon, plan.centre.lat, plan.centre.h);
  for (int a = 5; a < argc; ++a) {
    std::vector<core::RpcCamera> final_cameras;
    for (const simulation::ViewPlan& v : plan.views)
      final_cameras.push_back(
          std::move(core::LoadRpcCamera(dir + "/" + v.name + ".tif", argv[a])).value());
    double misfit = 0;
    const Eigen::Vector3d d = orientation::BlockDisplacement(truth, final_cameras, centre, misfit);
    std::printf("block %s %+.3f %+.3f %+.3f %.3f\n", argv[a], d.x(), d.y(), d.z(), misfit);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc > 1 && std::string(argv[1]) == "e2e") return EndToEnd(argc, argv);
  if (argc > 1 && std::string(argv[1]) == "block") return Block(argc, argv);
  const double size_m = argc > 1 ? std::stod(argv[1]) : 200;
  std::vector<int> seeds;
  for (const std::string& s : Split(argc > 2 ? argv[2] : "1,2,3,4,5", ','))
    seeds.push_back(std::stoi(s));
  std::vector<Variant> variants;
  for (int i = 3; i < argc; ++i) variants.push_back(ParseVariant(argv[i]));
  if (variants.empty())
    variants = {ParseVariant("default"), ParseVariant("census7x5:census=7x5"),
                ParseVariant("census5x5:census=5x5")};

  std::printf(
      "| seed | variant | dx m | dy m | dz m | NMAD m | RMSE m | <1 m %% | valid %% | CPU s |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|---|\n");
  for (int seed : seeds) {
    const char* base = std::getenv("BENCH_DSM_WALLS_DIR");
    const std::string dir = std::string(base ? base : "/tmp/bench_dsm_walls") + "/" +
                            std::to_string(static_cast<int>(size_m)) + "m_s" + std::to_string(seed);
    const simulation::ScenePlan plan = TinyScene(dir, size_m, seed);
    const evaluation::DemGrid truth =
        std::move(evaluation::LoadDem(dir + "/truth_dsm.tif")).value();
    for (const Variant& var : variants) {
      int64_t tile_size = 256;
      const stages::dsm::DsmOptions o = VariantOptions(var, plan, dir, dir + "/truth_orientation",
                                                       dir + "/" + var.name + ".tif", tile_size);
      tiling::EngineOptions e;
      e.threads = 1;
      e.tile_size = tile_size;
      e.progress = false;
      if (var.name.rfind("diag", 0) == 0) {
        std::printf("| %d | %s: SGM vs true disparities in the left epipolar image |\n", seed,
                    var.name.c_str());
        DiagnoseEdges(o, truth);
        continue;
      }
      const double c0 = bench::ProcessCpuSeconds();
      const bool oracle = var.name.rfind("oracle", 0) == 0;
      stages::dsm::DsmRun r;
      evaluation::DemGrid dsm;
      if (oracle) {
        dsm = OracleDsm(o, truth);
        core::GeoTiffOptions go;
        go.wkt = dsm.wkt;
        go.transform = dsm.transform;
        core::WriteGeoTiff(o.out, dsm.z, go).ThrowIfError();
        r.cells = static_cast<int64_t>(dsm.z.size());
        for (float v : dsm.z.values()) r.valid_cells += std::isfinite(v);
      } else {
        r = std::move(stages::dsm::RunDsm(o, e)).value();
        dsm = std::move(evaluation::LoadDem(o.out)).value();
      }
      const double cpu = bench::ProcessCpuSeconds() - c0;
      evaluation::EvaluateOptions eo;
      const evaluation::Evaluation ev = std::move(evaluation::Evaluate(dsm, truth, eo)).value();
      evaluation::WriteReportImages(ev, truth, dir + "/" + var.name + "_eval", 3.0).ThrowIfError();
      const evaluation::ErrorStats& a = ev.accuracy.all;
      std::printf("| %d | %s | %+.3f | %+.3f | %+.3f | %.3f | %.3f | %.1f | %.1f | %.2f |\n", seed,
                  var.name.c_str(), ev.alignment.shift.x, ev.alignment.shift.y, ev.alignment.dz,
                  a.nmad, a.rmse, 100 * a.completeness_1,
                  100.0 * static_cast<double>(r.valid_cells) / static_cast<double>(r.cells), cpu);
      std::fflush(stdout);
    }
  }
  return 0;
}

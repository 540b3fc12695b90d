// Epipolar resampling and SGM on a rectified simulated satellite pair: rectification planning,
// bicubic resampling rate, and SGM single-level vs coarse-to-fine (effective rate) against
// OpenCV StereoSGBM on the same rectified pair, one thread. Plain main (one-shot timings).
#include <time.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <string>

#include "bench/bench_support.h"
#include "stages/epipolar/rectify.h"
#include "stages/sgm/opencv_sgbm.h"
#include "stages/sgm/sgm.h"
#include "stages/simulation/simulate.h"

using namespace sat2dsm;
using stages::epipolar::Affine23;

using bench::Best;
using bench::Timing;

int main(int argc, char** argv) {
  const std::string preset = argc > 1 ? argv[1] : "small";
  simulation::SimulationOptions so;
  so.preset = preset;
  so.seed = 1;
  so.out_dir = "/tmp/bench_epipolar_unused";
  const simulation::ScenePlan plan = std::move(simulation::PlanScene(so)).value();
  std::vector<core::RpcCamera> cams;
  for (int i = 0; i < 2; ++i) {
    core::RpcCamera c(plan.views[i].rpc_written, plan.views[i].name);
    c.set_correction(
        core::ImageCorrection::Shift(-plan.views[i].bias_col, -plan.views[i].bias_row));
    cams.push_back(c);
  }
  const stages::epipolar::View v1{
      &cams[0], {0, 0, plan.views[0].width, plan.views[0].height}, "img_01"};
  const stages::epipolar::View v2{
      &cams[1], {0, 0, plan.views[1].width, plan.views[1].height}, "img_02"};
  const double res = plan.truth_res;
  const stages::epipolar::GroundTile scene{plan.epsg,
                                           plan.truth_x_min,
                                           plan.truth_y_max - res * plan.truth_height,
                                           plan.truth_x_min + res * plan.truth_width,
                                           plan.truth_y_max,
                                           plan.h_min,
                                           plan.h_max};
  stages::epipolar::PairPlan pp;
  stages::epipolar::Rectification r;
  const Timing tplan = Best(5, [&] { pp = stages::epipolar::PlanPair(v1, v2, scene).value(); });
  const Timing trect =
      Best(5, [&] { r = stages::epipolar::RectifyTile(pp, v1, v2, scene).value(); });
  auto read = [&](int view, const Affine23& m) {
    const stages::epipolar::View& v = view == 0 ? v1 : v2;
    const core::Window w = stages::epipolar::EpipolarFootprint(m, r.window, v.extent, 0).window();
    const core::Raster<uint16_t> dn = simulation::RenderViewWindow(plan, view, w);
    core::Raster<float> f(w);
    for (size_t i = 0; i < f.size(); ++i) f.data()[i] = dn.data()[i];
    return f;
  };
  const core::Raster<float> img1 = read(0, r.epi_to_img1), img2 = read(1, r.epi_to_img2);
  stages::epipolar::EpipolarPair pair;
  const Timing tres =
      Best(3, [&] { pair = stages::epipolar::ResampleTile(r, img1, img2).value(); });
  const double px = 2.0 * r.window.width * r.window.height;
  std::printf("preset %s, %s/%s, %.1f deg; scene %.0f x %.0f m, heights [%.1f, %.1f] m\n",
              preset.c_str(), v1.name.c_str(), v2.name.c_str(), pp.intersection_deg,
              scene.xmax - scene.xmin, scene.ymax - scene.ymin, scene.h_min, scene.h_max);
  std::printf(
      "PlanPair %.2f ms, RectifyTile %.2f ms (CPU); epipolar window %lldx%lld, d [%d, %d]\n",
      1e3 * tplan.cpu, 1e3 * trect.cpu, static_cast<long long>(r.window.width),
      static_cast<long long>(r.window.height), r.dmin, r.dmax);
  std::printf("bicubic resampling of both images: %.3f s CPU, %.1f Mpx/s\n", tres.cpu,
              px / tres.cpu / 1e6);
  stages::sgm::StretchPair(&pair.left, &pair.right);
  for (core::Raster<float>* im : {&pair.left, &pair.right})
    for (float& x : im->values())
      if (!std::isfinite(x)) x = 0;
  const double evals =
      static_cast<double>(r.window.width) * r.window.height * (r.dmax - r.dmin + 1);
  std::printf("| matcher | wall s | CPU s | M evals/s (CPU, W x H x D) | evaluations done |\n");
  std::printf("|---|---|---|---|---|\n");
  Timing hh;
  {
    stages::sgm::OpenCvSgbmOptions o;
    o.dmin = r.dmin;
    o.dmax = r.dmax;
    o.mode = stages::sgm::OpenCvSgbmOptions::Mode::kHH;
    stages::sgm::OpenCvSgbm m(o);
    core::Raster<float> d;
    hh = Best(3, [&] { m.Match(pair.left, pair.right, &d); });
    std::printf("| opencv MODE_HH (8 paths) | %.3f | %.3f | %.1f | %.3g |\n", hh.wall, hh.cpu,
                evals / hh.cpu / 1e6, evals);
  }
  for (int levels : {0, -1}) {
    stages::sgm::SgmOptions o;
    o.dmin = r.dmin;
    o.dmax = r.dmax;
    o.pyramid_levels = levels;
    core::Raster<float> d(r.window);
    stages::sgm::SgmContexts warm;
    stages::sgm::MatchStats st;
    const Timing t = Best(3, [&] {
      st =
          stages::sgm::MatchPair(o, pair.left, pair.right, 0, &d, nullptr, "l", "r", &warm).value();
    });
    std::printf(
        "| sat2dsm sgm 8 paths, %s | %.3f | %.3f | %.1f | %.3g |\n",
        levels == 0
            ? "single level (full range)"
            : ("coarse-to-fine " + std::to_string(o.Levels()) + " levels (effective rate)").c_str(),
        t.wall, t.cpu, evals / t.cpu / 1e6, static_cast<double>(st.evaluations));
    std::printf("ratio vs MODE_HH (CPU): %.2fx\n", hh.cpu / t.cpu);
  }
  return 0;
}

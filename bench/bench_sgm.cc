// SGM throughput (million disparity evaluations W x H x D per second, one core) against OpenCV
// StereoSGBM MODE_HH and MODE_SGBM in the same run on the same pairs and ranges, with accuracy,
// and the scratch memory of one tile against tile size and disparity range.
// Usage: bench_sgm [repeats=3] [debug]
#include <tbb/global_control.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <functional>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <string>
#include <vector>

#include "bench/bench_support.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "stages/sgm/opencv_sgbm.h"
#include "stages/sgm/sgm.h"
#include "stages/sgm/sgm_kernels.h"
#include "stages/sgm/synthetic_pair.h"

namespace {

using sat2dsm::core::Raster;
using sat2dsm::core::Window;
namespace sgm = sat2dsm::stages::sgm;

struct Pair {
  std::string name;
  Raster<float> left, right, truth, mask;  // mask > 0 and truth > 0: evaluated pixels
  int dmin = 0, dmax = 0;
};

using sat2dsm::bench::Best;
using sat2dsm::bench::Timing;

// Fraction of evaluated pixels with error > 1 px (invalid counts as an error).
double Bad1(const Raster<float>& d, const Pair& p) {
  int64_t n = 0, bad = 0;
  for (int64_t y = 0; y < d.height(); ++y)
    for (int64_t x = 0; x < d.width(); ++x) {
      if (p.mask(x, y) <= 0 || !(p.truth(x, y) > 0)) continue;
      ++n;
      bad += !std::isfinite(d(x, y)) || std::abs(d(x, y) - p.truth(x, y)) > 1 ? 1 : 0;
    }
  return static_cast<double>(bad) / n;
}

void Throughput(const Pair& p, int repeats) {
  const double evals =
      static_cast<double>(p.left.width()) * p.left.height() * (p.dmax - p.dmin + 1);
  std::printf("\n%s: %lldx%lld, d in [%d, %d] (D = %d), one thread\n", p.name.c_str(),
              static_cast<long long>(p.left.width()), static_cast<long long>(p.left.height()),
              p.dmin, p.dmax, p.dmax - p.dmin + 1);
  std::printf(
      "| matcher | wall s | CPU s | M evals/s (CPU) | M evals/s (wall) | bad1 (err > 1 px "
      "or invalid) |\n");
  std::printf("|---|---|---|---|---|---|\n");
  struct Row {
    std::string name;
    Timing t;
    double bad1;
  };
  std::vector<Row> rows;
  for (auto mode : {sgm::OpenCvSgbmOptions::Mode::kHH, sgm::OpenCvSgbmOptions::Mode::kSgbm}) {
    sgm::OpenCvSgbmOptions o;
    o.dmin = p.dmin;
    o.dmax = p.dmax;
    o.mode = mode;
    Raster<float> d;
    sgm::OpenCvSgbm matcher(o);  // kept across repeats: OpenCV reuses its buffers
    const Timing s = Best(repeats, [&] { matcher.Match(p.left, p.right, &d); });
    rows.push_back({mode == sgm::OpenCvSgbmOptions::Mode::kHH ? "opencv MODE_HH (8 paths)"
                                                              : "opencv MODE_SGBM (5 paths)",
                    s, Bad1(d, p)});
  }
  using Simd = sgm::SgmOptions::Simd;
  for (int levels : {0, -1}) {
    // The best kernels of this CPU (kAuto), then AVX2 and portable where they differ from it.
    for (Simd simd : {Simd::kAuto, Simd::kAvx2, Simd::kScalar}) {
      sgm::SgmOptions o;
      o.dmin = p.dmin;
      o.dmax = p.dmax;
      o.pyramid_levels = levels;
      o.simd = simd;
      if (simd != Simd::kAuto && sgm::KernelIsa(simd) == sgm::KernelIsa(Simd::kAuto)) continue;
      if (simd == Simd::kScalar && levels != 0) continue;
      Raster<float> d;
      sgm::SgmContexts warm;  // scratch reused across repeats, as across the tiles of a scene
      const Timing s = Best(
          repeats, [&] { sgm::MatchPair(o, p.left, p.right, 0, &d, nullptr, "l", "r", &warm); });
      rows.push_back({std::string("sat2dsm sgm 8 paths, ") +
                          (levels == 0 ? "single level (full range)"
                                       : "coarse-to-fine " + std::to_string(o.Levels()) +
                                             " levels (effective rate)") +
                          ", " + sgm::KernelIsa(simd) + " kernels",
                      s, Bad1(d, p)});
    }
  }
  // The other path counts, single level, best kernels: speed and accuracy of each against
  // MODE_SGBM (5 paths) and MODE_HH (8 paths); the targets are for 8 paths.
  for (int paths : {4, 16}) {
    sgm::SgmOptions o;
    o.dmin = p.dmin;
    o.dmax = p.dmax;
    o.pyramid_levels = 0;
    o.num_paths = paths;
    Raster<float> d;
    sgm::SgmContexts warm;
    const Timing s =
        Best(repeats, [&] { sgm::MatchPair(o, p.left, p.right, 0, &d, nullptr, "l", "r", &warm); });
    rows.push_back({"sat2dsm sgm " + std::to_string(paths) + " paths, single level (full range), " +
                        sgm::KernelIsa(Simd::kAuto) + " kernels",
                    s, Bad1(d, p)});
  }
  for (const Row& r : rows)
    std::printf("| %s | %.3f | %.3f | %.1f | %.1f | %.4f |\n", r.name.c_str(), r.t.wall, r.t.cpu,
                evals / r.t.cpu / 1e6, evals / r.t.wall / 1e6, r.bad1);
  const Timing hh = rows[0].t, sg = rows[1].t;
  for (size_t i = 2; i < rows.size(); ++i)
    std::printf("ratio %s: CPU %.2fx MODE_HH, %.2fx MODE_SGBM; wall %.2fx, %.2fx\n",
                rows[i].name.c_str(), hh.cpu / rows[i].t.cpu, sg.cpu / rows[i].t.cpu,
                hh.wall / rows[i].t.wall, sg.wall / rows[i].t.wall);
}

// Non-sweep parts in isolation, ns per pixel (CPU, best of 4 x repeats): the census of the left
// image per kernel set, and speckle removal on this pair's raw single-level disparities (speckle
// filter off) by RemoveSpeckles against the route it replaced (16x fixed point through
// cv::filterSpeckles); both include the same copy of the map.
void Components(const Pair& p, int repeats) {
  const int w = static_cast<int>(p.left.width()), h = static_cast<int>(p.left.height());
  const double px = static_cast<double>(w) * h;
  std::printf("\n%s, parts outside the sweeps (ns per pixel, CPU, one thread):\n", p.name.c_str());
  std::printf("| part | implementation | ns / px | vs first row |\n|---|---|---|---|\n");
  sgm::SgmOptions o;
  std::vector<uint64_t> census(static_cast<size_t>(w) * h);
  double first = 0;
  // (Isa::kAvx2 runs the portable census: there is no AVX2 census kernel.)
  for (auto isa : {sgm::kernels::Isa::kPortable, sgm::kernels::Isa::kAvx512}) {
    if (sgm::kernels::BestIsa(isa) != isa) continue;
    const Timing t = Best(4 * repeats, [&] {
      sgm::kernels::Census(p.left.data(), w, h, o.census_width, o.census_height, census.data(),
                           isa);
    });
    const double ns = t.cpu / px * 1e9;
    if (first == 0) first = ns;
    std::printf("| census %dx%d | %s | %.2f | %.2fx |\n", o.census_width, o.census_height,
                isa == sgm::kernels::Isa::kPortable ? "portable" : "avx512", ns, first / ns);
  }
  o.dmin = p.dmin;
  o.dmax = p.dmax;
  o.pyramid_levels = 0;
  sgm::SgmOptions raw = o;
  raw.speckle_window = 0;
  Raster<float> d0, d;
  sgm::MatchPair(raw, p.left, p.right, 0, &d0, nullptr, "l", "r");
  const float fixed = (std::max(std::abs(o.dmin), std::abs(o.dmax)) + 2) * 16 < 32000 ? 16 : 1;
  const int16_t kInvalid = std::numeric_limits<int16_t>::min();
  const Timing cv_t = Best(4 * repeats, [&] {
    d = d0;
    cv::Mat m(h, w, CV_16S);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        m.at<int16_t>(y, x) =
            std::isfinite(d(x, y)) ? static_cast<int16_t>(std::lround(d(x, y) * fixed)) : kInvalid;
    cv::filterSpeckles(m, kInvalid, o.speckle_window,
                       std::max(1.0, static_cast<double>(o.speckle_range * fixed)));
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        if (m.at<int16_t>(y, x) == kInvalid) d(x, y) = std::numeric_limits<float>::quiet_NaN();
  });
  int removed_cv = 0;
  for (size_t i = 0; i < d.size(); ++i)
    removed_cv += std::isfinite(d0.data()[i]) != std::isfinite(d.data()[i]);
  sgm::SgmContext ctx;
  const Timing ours = Best(4 * repeats, [&] {
    d = d0;
    sgm::RemoveSpeckles(o, &d, 1.0f, &ctx);
  });
  int removed = 0;
  for (size_t i = 0; i < d.size(); ++i)
    removed += std::isfinite(d0.data()[i]) != std::isfinite(d.data()[i]);
  std::printf(
      "| speckle removal (%d px, %.0f px range; %d / %d px removed) | cv::filterSpeckles "
      "route | %.2f | 1x |\n",
      o.speckle_window, o.speckle_range, removed_cv, static_cast<int>(px), cv_t.cpu / px * 1e9);
  std::printf("| same (%d px removed) | RemoveSpeckles (run union-find) | %.2f | %.2fx |\n",
              removed, ours.cpu / px * 1e9, cv_t.cpu / ours.cpu);
}

void Memory() {
  std::printf(
      "\nScratch memory of one tile (SgmContext peak, MiB; tile + halo matched) vs a full "
      "16-bit W x H x D volume of the same tile:\n");
  std::printf(
      "| tile (px) | D | levels | context MiB | full-res evals / px | full 16-bit volume "
      "MiB (tile + halo) |\n|---|---|---|---|---|---|\n");
  for (int tile : {256, 512, 1024}) {
    for (int range : {64, 128, 256}) {
      const int size = tile + 2 * 160;  // image large enough for one central tile with halo
      const sgm::SyntheticPair p =
          sgm::MakeSyntheticPair(size + range, size, 5, range * 0.5, range * 0.3);
      for (int levels : {-1, 0}) {
        sgm::SgmOptions o;
        o.dmin = 0;
        o.dmax = range - 1;
        o.pyramid_levels = levels;
        if (levels == 0 && range > 128) continue;  // the point: never this at large D
        const Window out{range + 160, 160, tile, tile};
        const sgm::SgmFootprint f = sgm::Footprint(o, out, p.left.width(), p.left.height(),
                                                   p.right.width(), p.right.height());
        auto crop = [](const Raster<float>& img, const Window& w) {
          Raster<float> r(w);
          for (int64_t y = 0; y < w.height; ++y)
            std::copy(img.row(w.y0 + y) + w.x0, img.row(w.y0 + y) + w.x1(), r.row(y));
          return r;
        };
        const Raster<float> lt = crop(p.left, f.left), rt = crop(p.right, f.right);
        Raster<float> d(out);
        sgm::SgmContext ctx;
        sgm::MatchTile(o, lt, rt, &d, nullptr, &ctx);
        const double px = static_cast<double>(f.left.area());
        std::printf("| %d | %d | %d | %.1f | %.1f | %.1f |\n", tile, range, o.Levels(),
                    ctx.peak_bytes() / 1048576.0, ctx.last_full_res_evaluations() / px,
                    px * range * 2 / 1048576.0);
      }
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  const int repeats = argc > 1 ? std::atoi(argv[1]) : 3;
  // Second argument "debug": per-level timings (census, cost, aggregation, WTA) on stderr.
  if (argc > 2 && std::string(argv[2]) == "debug")
    sat2dsm::core::SetLogLevel(sat2dsm::core::LogLevel::kDebug);
  tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
  std::printf("kernels: %s (best of this CPU), OpenCV: Debian's build with its own dispatch\n",
              sgm::KernelIsa(sgm::SgmOptions::Simd::kAuto));
  std::vector<Pair> pairs;
  const char* env = std::getenv("SAT2DSM_TEST_DATA");
  const std::string dir = std::string(env ? env : SAT2DSM_TEST_DATA_DEFAULT) + "/middlebury-cones/";
  if (std::filesystem::exists(dir + "Cones_LEFT.tif")) {
    auto read = [](const std::string& path) {
      auto ds = sat2dsm::core::Dataset::Open(path);
      return ds->ReadFloat(ds->full_window(), sat2dsm::core::kLuminanceBand);
    };
    Pair c{"Middlebury Cones",
           read(dir + "Cones_LEFT.tif"),
           read(dir + "Cones_RIGHT.tif"),
           read(dir + "Cones_LEFT_GT.tif"),
           read(dir + "Occlusion_LEFT.png"),
           0,
           63};
    sgm::StretchPair(&c.left, &c.right);
    pairs.push_back(std::move(c));
  } else {
    std::printf("(Cones not found under %s; synthetic pair only)\n", dir.c_str());
  }
  sgm::SyntheticPair s = sgm::MakeSyntheticPair(1024, 768, 3, 64.0, 12.0);
  pairs.push_back({"synthetic 1024x768", std::move(s.left), std::move(s.right), std::move(s.truth),
                   std::move(s.mask), 0, 127});
  for (const Pair& p : pairs) Throughput(p, repeats);
  for (const Pair& p : pairs) Components(p, repeats);
  Memory();
  return 0;
}

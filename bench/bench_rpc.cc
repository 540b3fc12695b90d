// RPC throughput: points per second for projection (ground -> image) and localization (image ->
// ground at a given height) of our RpcCamera against GDAL's own RPC transformer
// (GDALCreateRPCTransformerV2 / GDALRPCTransform) in the same run, on 1 thread and on N threads
// (oneTBB parallel_for; GDAL gets one transformer per thread). Also checks both give the same
// answers. Plain main(): `bench_rpc [IMAGE] [--threads N] [--points N]`.
#include <gdal_alg.h>
#include <gdal_priv.h>
#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/rpc_io.h"

namespace {

using namespace sat2dsm;

constexpr size_t kChunk = 8192;  // points per task: large enough to amortise, small for balance

// Best of `reps` wall times of `fn`, seconds.
double BestSeconds(int reps, const std::function<void()>& fn) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    best = std::min(best,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

void ForChunks(size_t n, int threads, const std::function<void(size_t, size_t)>& body) {
  if (threads == 1) {
    for (size_t b = 0; b < n; b += kChunk) body(b, std::min(n, b + kChunk));
    return;
  }
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, kChunk), [&](const auto& r) {
    for (size_t b = r.begin(); b < r.end(); b += kChunk) body(b, std::min(r.end(), b + kChunk));
  });
}

struct GdalTransformers {
  explicit GdalTransformers(const GDALRPCInfoV2& info, double threshold_px)
      : per_thread([info, threshold_px] {
          return GDALCreateRPCTransformerV2(&info, FALSE, threshold_px, nullptr);
        }) {}
  ~GdalTransformers() {
    for (void* t : per_thread) GDALDestroyRPCTransformer(t);
  }
  tbb::enumerable_thread_specific<void*> per_thread;
};

}  // namespace

int main(int argc, char** argv) {
  std::string image = std::string(SAT2DSM_TEST_DATA_DEFAULT) + "/pleiades-s2p/pair/img_01.tif";
  int threads = 2;
  size_t n_proj = 1 << 21, n_loc = 1 << 17;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--threads") && i + 1 < argc)
      threads = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--points") && i + 1 < argc)
      n_proj = std::strtoull(argv[++i], nullptr, 10), n_loc = n_proj / 16;
    else
      image = argv[i];
  }
  core::InitGdal();
  const core::LoadedRpc loaded = core::LoadRpc(image).value();
  const core::RpcCamera cam(loaded.coefficients, image);
  const core::RpcCoefficients& c = cam.coefficients();
  // The image area (GDAL convention), or the RPC's normalisation box when the size is unknown.
  const double w = loaded.width > 0 ? loaded.width : 2 * c.samp_scale;
  const double ht = loaded.height > 0 ? loaded.height : 2 * c.line_scale;
  const double c0 = loaded.width > 0 ? 0 : c.samp_off + 0.5 - c.samp_scale;
  const double r0 = loaded.height > 0 ? 0 : c.line_off + 0.5 - c.line_scale;
  GDALRPCInfoV2 info;
  {
    const std::map<std::string, std::string> md = core::RpcToGdalMetadata(c);
    char** list = nullptr;
    for (const auto& [k, v] : md) list = CSLSetNameValue(list, k.c_str(), v.c_str());
    if (!GDALExtractRPCInfoV2(list, &info)) {
      std::fprintf(stderr, "GDAL cannot use this RPC\n");
      return 1;
    }
    CSLDestroy(list);
  }

  // Ground points: random pixels of the image box localised at random heights, so both libraries
  // work on points where the RPC is meant to be used.
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(0, 1), uh(-0.9, 0.9);
  std::vector<double> lon(n_proj), lat(n_proj), h(n_proj), col(n_proj), row(n_proj);
  for (size_t i = 0; i < n_proj; ++i) {
    const double pc = c0 + w * u(rng), pr = r0 + ht * u(rng);
    h[i] = c.height_off + c.height_scale * uh(rng);
    const core::LocalizeResult g = cam.Localize(pc, pr, h[i]);
    lon[i] = g.converged ? g.lon : c.lon_off;
    lat[i] = g.converged ? g.lat : c.lat_off;
  }

  std::printf("bench_rpc: %s, %zu projection points, %zu localization points\n", image.c_str(),
              n_proj, n_loc);
  std::printf("%-34s %8s %14s %10s\n", "case", "threads", "points/s", "vs GDAL");
  const int reps = 5;
  for (int t : {1, threads}) {
    // --- projection ---
    const double ours = BestSeconds(reps, [&] {
      ForChunks(n_proj, t, [&](size_t b, size_t e) {
        cam.Project(lon.data() + b, lat.data() + b, h.data() + b, e - b, col.data() + b,
                    row.data() + b);
      });
    });
    GdalTransformers gt(info, 1e-6);
    std::vector<double> gx(n_proj), gy(n_proj), gz(n_proj);
    std::vector<int> ok(n_proj);
    const double gdal = BestSeconds(reps, [&] {
      ForChunks(n_proj, t, [&](size_t b, size_t e) {
        std::copy(lon.begin() + b, lon.begin() + e, gx.begin() + b);
        std::copy(lat.begin() + b, lat.begin() + e, gy.begin() + b);
        std::copy(h.begin() + b, h.begin() + e, gz.begin() + b);
        GDALRPCTransform(gt.per_thread.local(), TRUE, static_cast<int>(e - b), gx.data() + b,
                         gy.data() + b, gz.data() + b, ok.data() + b);
      });
    });
    double diff = 0;
    for (size_t i = 0; i < n_proj; ++i)
      diff = std::max({diff, std::abs(gx[i] - col[i]), std::abs(gy[i] - row[i])});
    std::printf("%-34s %8d %14.4g %10s\n", "projection GDAL", t, n_proj / gdal, "1.00x");
    std::printf("%-34s %8d %14.4g %9.2fx   (max |ours - GDAL| = %.2g px)\n",
                "projection sat2dsm (vectorised)", t, n_proj / ours, gdal / ours, diff);

    // --- localization at the point's height ---
    std::vector<double> lc(n_loc), lr(n_loc), lh(n_loc), olon(n_loc), olat(n_loc);
    for (size_t i = 0; i < n_loc; ++i) lc[i] = col[i], lr[i] = row[i], lh[i] = h[i];
    std::vector<uint8_t> conv(n_loc);
    auto ours_loc = [&](double tol) {
      return BestSeconds(reps, [&] {
        ForChunks(n_loc, t, [&](size_t b, size_t e) {
          cam.Localize(lc.data() + b, lr.data() + b, lh.data() + b, e - b, olon.data() + b,
                       olat.data() + b, conv.data() + b, tol);
        });
      });
    };
    std::vector<double> gl(n_loc), ga(n_loc), gh(n_loc);
    std::vector<int> gok(n_loc);
    auto gdal_loc = [&](double threshold) {
      GdalTransformers lt(info, threshold);
      return BestSeconds(reps, [&] {
        ForChunks(n_loc, t, [&](size_t b, size_t e) {
          std::copy(lc.begin() + b, lc.begin() + e, gl.begin() + b);
          std::copy(lr.begin() + b, lr.begin() + e, ga.begin() + b);
          std::copy(lh.begin() + b, lh.begin() + e, gh.begin() + b);
          GDALRPCTransform(lt.per_thread.local(), FALSE, static_cast<int>(e - b), gl.data() + b,
                           ga.data() + b, gh.data() + b, gok.data() + b);
        });
      });
    };
    const double g6 = gdal_loc(1e-6);
    const double o6 = ours_loc(1e-6);
    double ldiff = 0;
    for (size_t i = 0; i < n_loc; ++i)
      ldiff = std::max({ldiff, std::abs(gl[i] - olon[i]), std::abs(ga[i] - olat[i])});
    const double o9 = ours_loc(1e-9);
    std::printf("%-34s %8d %14.4g %10s\n", "localization GDAL (1e-6 px)", t, n_loc / g6, "1.00x");
    std::printf("%-34s %8d %14.4g %9.2fx   (max |ours - GDAL| = %.2g deg)\n",
                "localization sat2dsm (1e-6 px)", t, n_loc / o6, g6 / o6, ldiff);
    std::printf("%-34s %8d %14.4g %9.2fx\n", "localization sat2dsm (1e-9 px)", t, n_loc / o9,
                g6 / o9);
  }
  return 0;
}

// Median fusion benchmark: CPU seconds per Mpx of `fuse` (RunFusion through the tiling engine, one
// thread, COG output) for 2, 5 and 10 input DSMs of 4000 x 4000 cells, against the untiled peer:
// every input read whole into memory, a plain per-cell std::nth_element median over the grid and
// one GeoTIFF write. Peak RSS of both. Each measured run is a child process (`--child`) that
// reports its own CPU time and VmHWM (reset at exec); the parent checks the two outputs are
// bit-identical. Both also report the CPU seconds of the per-cell medians alone (the engine's
// "fusion" stage seconds; the peer's loop), which separates the kernel from the I/O (the engine
// writes a COG with overviews, the peer a plain tiled GeoTIFF).
//
//   bench_fusion [--dir DIR] [--size 4000] [--inputs 2,5,10] [--budget 512M] [--repeats 2]
//
// The inputs (made once in DIR, default /tmp/sat2dsm_bench_fusion): Float32 DEFLATE GeoTIFFs,
// 256 px tiles, a smooth surface plus per-input noise and bias, 10 % NaN holes in blobs.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "bench/bench_support.h"
#include "core/gdal_io.h"
#include "stages/fusion/fusion.h"
#include "tiling/memory.h"
#include "tiling/tile_grid.h"

namespace sat2dsm {
namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

std::string InputPath(const std::string& dir, int64_t size, int k) {
  return dir + "/in_" + std::to_string(size) + "_" + std::to_string(k) + ".tif";
}

void MakeInputs(const std::string& dir, int64_t size, int count) {
  std::filesystem::create_directories(dir);
  core::GeoTiffOptions o;
  o.wkt = tiling::WktFromEpsg(32631).value();
  o.transform = core::GeoTransform::NorthUp(500000, 4650000, 0.5);
  for (int k = 0; k < count; ++k) {
    const std::string path = InputPath(dir, size, k);
    if (std::filesystem::exists(path)) continue;
    std::mt19937 rng(100 + k);
    std::normal_distribution<float> noise(0.0f, 0.3f);
    std::uniform_real_distribution<double> u(0, 1);
    core::Raster<float> r(size, size);
    const double bias = 0.2 * (k - count / 2.0);  // metres, per input
    // Holes: 10 % of 16 x 16 blobs.
    const int64_t nb = (size + 15) / 16;
    std::vector<char> hole(static_cast<size_t>(nb * nb));
    for (char& h : hole) h = u(rng) < 0.1;
    for (int64_t y = 0; y < size; ++y)
      for (int64_t x = 0; x < size; ++x) {
        const double z = 100 + 10 * std::sin(x * 0.003) * std::cos(y * 0.002) + bias;
        r(x, y) = hole[static_cast<size_t>((y / 16) * nb + x / 16)]
                      ? kNan
                      : static_cast<float>(z) + noise(rng);
      }
    core::WriteGeoTiff(path, r, o).ThrowIfError();
  }
}

// The peer: everything in memory at once, one nth_element per cell. Returns the CPU seconds of
// the median loop alone.
double Baseline(const std::vector<std::string>& inputs, const std::string& out) {
  std::vector<core::Raster<float>> in;
  core::GeoTiffOptions o;
  for (const std::string& p : inputs) {
    core::Dataset ds = std::move(core::Dataset::Open(p)).value();
    in.push_back(ds.ReadFloat(ds.full_window(), 1, kNan));
    o.wkt = ds.projection_wkt();
    o.transform = ds.geotransform();
  }
  core::Raster<float> r(in[0].width(), in[0].height());
  const int64_t t0 = tiling::ThreadCpuNs();
  std::vector<float> v;
  for (size_t i = 0; i < r.size(); ++i) {
    v.clear();
    for (const auto& x : in)
      if (std::isfinite(x.data()[i])) v.push_back(x.data()[i]);
    if (v.empty()) {
      r.values()[i] = kNan;
      continue;
    }
    const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::nth_element(v.begin(), mid, v.end());
    r.values()[i] =
        v.size() % 2 ? *mid
                     : static_cast<float>(
                           0.5 * (static_cast<double>(*std::max_element(v.begin(), mid)) + *mid));
  }
  const double kernel = 1e-9 * static_cast<double>(tiling::ThreadCpuNs() - t0);
  o.nodata = std::numeric_limits<double>::quiet_NaN();
  core::WriteGeoTiff(out, r, o).ThrowIfError();
  return kernel;
}

int Child(const std::string& mode, const std::string& dir, int64_t size, int n,
          const std::string& budget, const std::string& out) {
  std::vector<std::string> inputs;
  for (int k = 0; k < n; ++k) inputs.push_back(InputPath(dir, size, k));
  const double c0 = bench::ProcessCpuSeconds();
  double kernel = 0;  // CPU s of the per-cell medians alone
  if (mode == "engine") {
    stages::fusion::FusionOptions o;
    o.inputs = inputs;
    o.out = out;
    tiling::EngineOptions e;
    e.threads = 1;
    e.progress = false;
    e.memory_budget = tiling::ParseByteSize(budget, "--budget").value();
    const stages::fusion::FusionRun r = stages::fusion::RunFusion(o, e).value();
    kernel = r.report.stage_seconds.at("fusion");
  } else {
    kernel = Baseline(inputs, out);
  }
  std::printf("result %.4f %zu %.4f\n", bench::ProcessCpuSeconds() - c0, tiling::PeakRssBytes(),
              kernel);
  return 0;
}

struct Measured {
  double cpu = 1e30, kernel = 0;
  size_t rss = 0;
};

Measured RunChild(const std::string& self, const std::string& args) {
  Measured m;
  FILE* p = popen((self + " --child " + args).c_str(), "r");
  char line[256];
  while (p && std::fgets(line, sizeof line, p)) {
    double cpu = 0, kernel = 0;
    size_t rss = 0;
    if (std::sscanf(line, "result %lf %zu %lf", &cpu, &rss, &kernel) == 3) {
      m.cpu = cpu;
      m.rss = rss;
      m.kernel = kernel;
    }
  }
  if (!p || pclose(p) != 0) {
    std::fprintf(stderr, "child failed: %s\n", args.c_str());
    std::exit(1);
  }
  return m;
}

bool Identical(const std::string& a, const std::string& b) {
  core::Dataset da = std::move(core::Dataset::Open(a)).value();
  core::Dataset db = std::move(core::Dataset::Open(b)).value();
  for (int64_t y = 0; y < da.height(); y += 512) {
    const core::Window w{0, y, da.width(), std::min<int64_t>(512, da.height() - y)};
    const core::Raster<float> ra = da.ReadFloat(w, 1, kNan), rb = db.ReadFloat(w, 1, kNan);
    for (size_t i = 0; i < ra.size(); ++i) {
      const float x = ra.data()[i], z = rb.data()[i];
      if (!((std::isnan(x) && std::isnan(z)) || x == z)) return false;
    }
  }
  return true;
}

}  // namespace
}  // namespace sat2dsm

int main(int argc, char** argv) {
  using namespace sat2dsm;
  std::string dir = "/tmp/sat2dsm_bench_fusion", budget = "512M", counts = "2,5,10";
  int64_t size = 4000;
  int repeats = 2;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--child" && i + 6 < argc)
      return Child(argv[i + 1], argv[i + 2], std::stoll(argv[i + 3]), std::stoi(argv[i + 4]),
                   argv[i + 5], argv[i + 6]);
    if (a == "--dir" && i + 1 < argc)
      dir = argv[++i];
    else if (a == "--size" && i + 1 < argc)
      size = std::stoll(argv[++i]);
    else if (a == "--inputs" && i + 1 < argc)
      counts = argv[++i];
    else if (a == "--budget" && i + 1 < argc)
      budget = argv[++i];
    else if (a == "--repeats" && i + 1 < argc)
      repeats = std::stoi(argv[++i]);
  }
  core::InitGdal();
  std::vector<int> ns;
  std::stringstream ss(counts);
  for (std::string t; std::getline(ss, t, ',');) ns.push_back(std::stoi(t));
  MakeInputs(dir, size, *std::max_element(ns.begin(), ns.end()));
  const std::string self = std::filesystem::canonical("/proc/self/exe").string();
  const double mpx = static_cast<double>(size * size) / 1e6;
  std::printf(
      "fusion of %lld x %lld cells (%.1f Mpx), engine: 1 thread, tile 512, budget %s; "
      "best of %d\n",
      static_cast<long long>(size), static_cast<long long>(size), mpx, budget.c_str(), repeats);
  std::printf(
      "| inputs | fuse CPU s | s / Mpx | of which median s | peak RSS | peer CPU s | s / Mpx | of "
      "which median s | peak RSS | CPU ratio fuse / peer | median ratio | identical |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (int n : ns) {
    const std::string common =
        dir + " " + std::to_string(size) + " " + std::to_string(n) + " " + budget + " ";
    const std::string eo = dir + "/fused_engine.tif", bo = dir + "/fused_peer.tif";
    Measured e, b;
    for (int r = 0; r < repeats; ++r) {
      const Measured me = RunChild(self, "engine " + common + eo);
      const Measured mb = RunChild(self, "baseline " + common + bo);
      if (me.cpu < e.cpu) e = me;
      if (mb.cpu < b.cpu) b = mb;
    }
    std::printf("| %d | %.2f | %.3f | %.2f | %s | %.2f | %.3f | %.2f | %s | %.2f | %.2f | %s |\n",
                n, e.cpu, e.cpu / mpx, e.kernel, tiling::FormatBytes(e.rss).c_str(), b.cpu,
                b.cpu / mpx, b.kernel, tiling::FormatBytes(b.rss).c_str(), e.cpu / b.cpu,
                e.kernel / b.kernel, Identical(eo, bo) ? "yes" : "NO");
    std::fflush(stdout);
  }
  return 0;
}

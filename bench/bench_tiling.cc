// Tiling engine benchmark: flat memory of `ortho` over growing areas of a large synthetic image,
// and tiles/s and cache hit rate against tile size; gdalwarp -rpc on the same input as the peer.
//
//   bench_tiling [--dir DIR] [--budget 256M] [--areas 1,4,16] [--tiles 128,256,512,1024]
//   bench_tiling --make-input DIR [--size W[xH]]   (only the input, e.g. 40000 for a full scene)
//   bench_tiling --make-pair DIR [--size W[xH]]    (a stereo pair for `run`, issue 15's full scale)
//
// The input (made once in DIR, default /tmp/sat2dsm_bench_tiling): a 10000 x 10000 UInt16 image
// at 0.5 m with an RPC fitted (core/rpc_fit.h) to a pushbroom-like geometry (off-nadir view,
// height parallax, slight along-track curvature), and a 4.4 km DEM with 2 m cells and hills.
// Every measured run is a child process (`--child`), so each peak RSS (VmHWM / ru_maxrss) is its
// own.
#include <gdal_priv.h>
#include <ogr_spatialref.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc.h"
#include "core/rpc_fit.h"
#include "core/rpc_io.h"
#include "stages/ortho/ortho.h"
#include "tiling/memory.h"
#include "tiling/tile_grid.h"

extern char** environ;

namespace {

using namespace sat2dsm;

// Image size in pixels: 10000 x 10000 for square areas, 3000 x 34000 (a 1.5 x 17 km strip) for
// areas grown along track (--strip).
int64_t g_width = 10000, g_height = 10000;
bool g_strip = false;
constexpr double kGsd = 0.5;                   // metres
constexpr double kLon0 = 5.40, kLat0 = 43.25;  // scene centre (UTM 31N)
constexpr int kEpsg = 32631;

// Pushbroom-like ground -> image: 0.5 m across and along track, `off_nadir` degrees across track
// (15: height parallax 0.27 px per metre), a slow along-track curvature.
Eigen::Vector2d SensorEn(double e, double n, double h, double off_nadir = 15) {
  const double col =
      g_width / 2.0 + e / kGsd + std::tan(off_nadir * M_PI / 180) * h / kGsd + 1e-6 * e * n / kGsd;
  const double row = g_height / 2.0 - n / kGsd + 2e-6 * e * e / kGsd;
  return {col, row};
}

Eigen::Vector2d Sensor(double lon, double lat, double h, double off_nadir = 15) {
  const Eigen::Vector2d mpd = core::MetresPerDegree(kLat0);
  return SensorEn((lon - kLon0) * mpd.x(), (lat - kLat0) * mpd.y(), h, off_nadir);
}

// RPC fitted to the sensor model over the scene volume (21 x 21 x 7 points, heights 100-600 m).
core::RpcFitResult FitSensorRpc(double off_nadir) {
  std::vector<Eigen::Vector3d> ground;
  std::vector<Eigen::Vector2d> pixels;
  const Eigen::Vector2d mpd = core::MetresPerDegree(kLat0);
  const double half_x = g_width * kGsd / 2 * 1.1, half_y = g_height * kGsd / 2 * 1.1;
  for (int i = 0; i <= 20; ++i)
    for (int j = 0; j <= 20; ++j)
      for (int k = 0; k <= 6; ++k) {
        const double lon = kLon0 + (-half_x + 2 * half_x * i / 20) / mpd.x();
        const double lat = kLat0 + (-half_y + 2 * half_y * j / 20) / mpd.y();
        const double h = 100 + 500.0 * k / 6;
        ground.emplace_back(lon, lat, h);
        pixels.push_back(Sensor(lon, lat, h, off_nadir));
      }
  return core::FitRpc(ground, pixels).value();
}

double Hill(double e, double n) {
  return 300 + 80 * std::sin(e / 700) * std::cos(n / 900) + 20 * std::sin((e + n) / 150);
}

// The scene centre (kLon0, kLat0) in UTM 31N metres.
Eigen::Vector2d CentreUtm() {
  OGRSpatialReference wgs, utm;
  wgs.SetWellKnownGeogCS("WGS84");
  wgs.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  utm.importFromEPSG(kEpsg);
  std::unique_ptr<OGRCoordinateTransformation> ct(OGRCreateCoordinateTransformation(&wgs, &utm));
  double x = kLon0, y = kLat0;
  ct->Transform(1, &x, &y);
  return {x, y};
}

void MakeInput(const std::string& dir) {
  core::InitGdal();
  std::filesystem::create_directories(dir);
  const std::string img = dir + "/image.tif", dem = dir + "/dem.tif";
  if (std::filesystem::exists(img) && std::filesystem::exists(dem)) return;
  std::printf("making the input in %s ...\n", dir.c_str());
  const core::RpcFitResult fit = FitSensorRpc(15);
  std::printf("RPC fit: rms %.2e px, max %.2e px\n", fit.rms_px, fit.max_px);
  GDALDriver* gtiff = GetGDALDriverManager()->GetDriverByName("GTiff");
  const char* co[] = {"TILED=YES", "COMPRESS=LZW", "PREDICTOR=2", nullptr};
  GDALDataset* ds =
      gtiff->Create((img + ".tmp.tif").c_str(), static_cast<int>(g_width),
                    static_cast<int>(g_height), 1, GDT_UInt16, const_cast<char**>(co));
  CPLStringList md;
  for (const auto& [k, v] : core::RpcToGdalMetadata(fit.coefficients))
    md.SetNameValue(k.c_str(), v.c_str());
  ds->SetMetadata(md.List(), "RPC");
  std::vector<uint16_t> row(static_cast<size_t>(g_width));
  for (int64_t y = 0; y < g_height; ++y) {
    for (int64_t x = 0; x < g_width; ++x) {
      const uint32_t hsh = static_cast<uint32_t>((x * 73856093) ^ (y * 19349663)) % 97;
      row[x] = static_cast<uint16_t>(1500 + 600 * std::sin(x / 37.0) * std::cos(y / 53.0) +
                                     300 * std::sin((x + 2 * y) / 11.0) + hsh);
    }
    if (ds->GetRasterBand(1)->RasterIO(GF_Write, 0, static_cast<int>(y), static_cast<int>(g_width),
                                       1, row.data(), static_cast<int>(g_width), 1, GDT_UInt16, 0,
                                       0, nullptr) != CE_None)
      throw std::runtime_error("bench_tiling: cannot write row " + std::to_string(y));
  }
  GDALClose(ds);
  std::filesystem::rename(img + ".tmp.tif", img);
  // DEM: 2 m cells over 4.4 km around the centre, UTM 31N, heights above the ellipsoid.
  const Eigen::Vector2d c = CentreUtm();
  const double hx = g_width * kGsd / 2 - 300, hy = g_height * kGsd / 2 - 300;
  const tiling::OutputGrid g =
      tiling::GridFromAoi(c.x() - hx, c.y() - hy, c.x() + hx, c.y() + hy, 2.0, kEpsg).value();
  core::Raster<float> h(g.width, g.height);
  for (int64_t y = 0; y < g.height; ++y)
    for (int64_t x = 0; x < g.width; ++x) h(x, y) = static_cast<float>(Hill(x * 2.0, y * 2.0));
  core::GeoTiffOptions o;
  o.transform = g.transform;
  o.wkt = g.wkt;
  core::WriteGeoTiff(dem, h, o).ThrowIfError();
}

// Ground texture for the stereo pair: value noise on lattices of 0.8, 2.6, 9 and 37 m plus a
// field pattern, a function of the ground position only, so both views see the same surface.
double Hash01(int64_t i, int64_t j, uint32_t octave) {
  uint64_t h = static_cast<uint64_t>(i) * 0x9E3779B97F4A7C15ull ^
               static_cast<uint64_t>(j) * 0xC2B2AE3D27D4EB4Full ^ (uint64_t{octave} << 56);
  h ^= h >> 31;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 29;
  return static_cast<double>(h >> 11) * (1.0 / 9007199254740992.0);
}

double ValueNoise(double x, double y, uint32_t octave) {
  const double fx = std::floor(x), fy = std::floor(y);
  const double tx = x - fx, ty = y - fy;
  const auto i = static_cast<int64_t>(fx), j = static_cast<int64_t>(fy);
  return (1 - ty) * ((1 - tx) * Hash01(i, j, octave) + tx * Hash01(i + 1, j, octave)) +
         ty * ((1 - tx) * Hash01(i, j + 1, octave) + tx * Hash01(i + 1, j + 1, octave));
}

double Albedo(double e, double n) {
  return 0.35 * ValueNoise(e / 0.8, n / 0.8, 0) + 0.25 * ValueNoise(e / 2.6, n / 2.6, 1) +
         0.2 * ValueNoise(e / 9.0, n / 9.0, 2) + 0.2 * ValueNoise(e / 37.0, n / 37.0, 3) +
         0.1 * std::sin(e / 23.0) * std::cos(n / 31.0);
}

// Two views of the hills (Hill) across track at -11 and +11 degrees off nadir (22 degrees of
// intersection, 0.78 px of disparity per metre), each a UInt16 GeoTIFF with its fitted RPC, and
// the truth at 0.5 m over the central 1 km x 1 km. Each pixel is the albedo at the ground point
// its ray meets on the hills (a fixed-point search: the terrain is smooth, nothing occludes), at
// 2 threads; about 0.1 us per pixel.
void MakePair(const std::string& dir) {
  core::InitGdal();
  std::filesystem::create_directories(dir);
  const Eigen::Vector2d mpd = core::MetresPerDegree(kLat0);
  GDALDriver* gtiff = GetGDALDriverManager()->GetDriverByName("GTiff");
  for (const auto& [name, off_nadir] : {std::pair<std::string, double>{"view_a", -11.0},
                                        std::pair<std::string, double>{"view_b", 11.0}}) {
    const std::string img = dir + "/" + name + ".tif";
    if (std::filesystem::exists(img)) continue;
    const auto t0 = std::chrono::steady_clock::now();
    const core::RpcFitResult fit = FitSensorRpc(off_nadir);
    const char* co[] = {"TILED=YES", "COMPRESS=DEFLATE", "PREDICTOR=2", "BIGTIFF=YES", nullptr};
    GDALDataset* ds =
        gtiff->Create((img + ".tmp.tif").c_str(), static_cast<int>(g_width),
                      static_cast<int>(g_height), 1, GDT_UInt16, const_cast<char**>(co));
    if (!ds) throw std::runtime_error("bench_tiling: cannot create " + img);
    CPLStringList md;
    for (const auto& [k, v] : core::RpcToGdalMetadata(fit.coefficients))
      md.SetNameValue(k.c_str(), v.c_str());
    ds->SetMetadata(md.List(), "RPC");
    const double t = std::tan(off_nadir * M_PI / 180);
    // Hill is in metres from the grid origin of the truth: (e, n) relative to the centre here.
    auto height = [&](double e, double n) { return Hill(e + 10000, n + 10000); };
    constexpr int64_t kRows = 256;
    std::vector<uint16_t> block(static_cast<size_t>(g_width * kRows));
    for (int64_t y0 = 0; y0 < g_height; y0 += kRows) {
      const int64_t rows = std::min(kRows, g_height - y0);
      auto work = [&](int64_t r0, int64_t r1) {
        for (int64_t y = r0; y < r1; ++y) {
          for (int64_t x = 0; x < g_width; ++x) {
            const double col = x + 0.5, row = y0 + y + 0.5;
            double e = (col - g_width / 2.0) * kGsd - t * 300, n = (g_height / 2.0 - row) * kGsd;
            for (int it = 0; it < 4; ++it) {
              const double h = height(e, n);
              n = (g_height / 2.0 - row) * kGsd + 2e-6 * e * e;
              e = ((col - g_width / 2.0) * kGsd - t * h) / (1 + 1e-6 * n);
            }
            const double a = Albedo(e, n);
            block[static_cast<size_t>(y * g_width + x)] =
                static_cast<uint16_t>(std::clamp(300 + 1400 * a, 0.0, 2047.0));
          }
        }
      };
      std::thread other(work, rows / 2, rows);
      work(0, rows / 2);
      other.join();
      if (ds->GetRasterBand(1)->RasterIO(
              GF_Write, 0, static_cast<int>(y0), static_cast<int>(g_width), static_cast<int>(rows),
              block.data(), static_cast<int>(g_width), static_cast<int>(rows), GDT_UInt16, 0, 0,
              nullptr) != CE_None)
        throw std::runtime_error("bench_tiling: cannot write rows of " + img);
    }
    GDALClose(ds);
    std::filesystem::rename(img + ".tmp.tif", img);
    std::printf("%s: %lld x %lld px, %.0f deg off nadir, RPC fit rms %.2e px (max %.2e), %.0f s\n",
                name.c_str(), static_cast<long long>(g_width), static_cast<long long>(g_height),
                off_nadir, fit.rms_px, fit.max_px,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  // Truth: the hills at 0.5 m over the central 1 km.
  const Eigen::Vector2d c = CentreUtm();
  const tiling::OutputGrid g =
      tiling::GridFromAoi(c.x() - 500, c.y() - 500, c.x() + 500, c.y() + 500, kGsd, kEpsg).value();
  OGRSpatialReference wgs, utm;
  wgs.SetWellKnownGeogCS("WGS84");
  wgs.SetAxisMappingStrategy(OAMS_TRADITIONAL_GIS_ORDER);
  utm.importFromEPSG(kEpsg);
  std::unique_ptr<OGRCoordinateTransformation> back(OGRCreateCoordinateTransformation(&utm, &wgs));
  core::Raster<float> h(g.width, g.height);
  for (int64_t y = 0; y < g.height; ++y)
    for (int64_t x = 0; x < g.width; ++x) {
      // Cell centre -> lon/lat -> the sensor model's local east/north.
      double lon = g.transform.c[0] + (x + 0.5) * g.transform.c[1],
             lat = g.transform.c[3] + (y + 0.5) * g.transform.c[5];
      back->Transform(1, &lon, &lat);
      h(x, y) = static_cast<float>(
          Hill((lon - kLon0) * mpd.x() + 10000, (lat - kLat0) * mpd.y() + 10000));
    }
  core::GeoTiffOptions o;
  o.transform = g.transform;
  o.wkt = g.wkt;
  core::WriteGeoTiff(dir + "/truth_1km.tif", h, o).ThrowIfError();
}

// Square AOI of `km2` around the scene centre, in UTM metres.
std::array<double, 4> Aoi(const std::string& dir, double km2) {
  core::Dataset dem = std::move(core::Dataset::Open(dir + "/dem.tif")).value();
  const core::GeoTransform gt = dem.geotransform();
  const double cx = gt.c[0] + gt.c[1] * dem.width() / 2.0,
               cy = gt.c[3] + gt.c[5] * dem.height() / 2.0;
  const double hx = g_strip ? 500 : 500 * std::sqrt(km2), hy = g_strip ? 500 * km2 : hx;
  return {cx - hx, cy - hy, cx + hx, cy + hy};
}

struct ChildResult {
  double seconds = 0;
  size_t maxrss = 0;  // bytes (ru_maxrss)
  int status = -1;
};

ChildResult Spawn(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  const auto t0 = std::chrono::steady_clock::now();
  pid_t pid;
  ChildResult r;
  if (posix_spawnp(&pid, argv[0], nullptr, nullptr, argv.data(), environ) != 0) return r;
  int status = 0;
  struct rusage ru {};
  wait4(pid, &status, 0, &ru);
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.maxrss = static_cast<size_t>(ru.ru_maxrss) * 1024;
  r.status = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

int Child(const std::string& dir, double km2, const std::string& budget, int64_t tile,
          const std::string& report) {
  stages::ortho::OrthoOptions o;
  o.image = dir + "/image.tif";
  o.dem = dir + "/dem.tif";
  o.out = dir + "/ortho.tif";
  o.aoi = Aoi(dir, km2);
  o.epsg = kEpsg;
  o.resolution = kGsd;
  o.report = report;
  tiling::EngineOptions e;
  e.memory_budget = tiling::ParseByteSize(budget, "--budget").value();
  e.tile_size = tile;
  e.progress = false;
  e.label = "bench";
  core::SetLogLevel(core::LogLevel::kWarn);
  core::Result<tiling::RunReport> r = stages::ortho::RunOrtho(o, e);
  if (!r.ok()) {
    std::fprintf(stderr, "error: %s\n", r.message().c_str());
    return 1;
  }
  return 0;
}

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

std::vector<double> SplitNumbers(const std::string& s) {
  std::vector<double> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(std::stod(item));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::string dir = "/tmp/sat2dsm_bench_tiling", budget = "256M", areas = "1,4,16",
              tiles = "128,256,512,1024";
  bool peer = true;
  for (int i = 1; i < argc; ++i)
    if (std::string(argv[i]) == "--strip") {
      g_strip = true;
      g_width = 3000;
      g_height = 34000;
    }
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--size") {
      // W or WxH pixels: the image size (the DEM covers it less 300 m on each side).
      const std::string v = argv[i + 1];
      const size_t x = v.find('x');
      g_width = std::stoll(v.substr(0, x));
      g_height = x == std::string::npos ? g_width : std::stoll(v.substr(x + 1));
    }
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--child" && i + 5 < argc)
      return Child(argv[i + 1], std::stod(argv[i + 2]), argv[i + 3], std::stoll(argv[i + 4]),
                   argv[i + 5]);
    if (a == "--make-input" && i + 1 < argc) {
      MakeInput(argv[i + 1]);
      return 0;
    }
    if (a == "--make-pair" && i + 1 < argc) {
      MakePair(argv[i + 1]);
      return 0;
    }
    if (a == "--dir" && i + 1 < argc) dir = argv[++i];
    if (a == "--budget" && i + 1 < argc) budget = argv[++i];
    if (a == "--areas" && i + 1 < argc) areas = argv[++i];
    if (a == "--tiles" && i + 1 < argc) tiles = argv[++i];
    if (a == "--no-peer") peer = false;
  }
  const std::string self = std::filesystem::canonical("/proc/self/exe").string();
  // Linux carries a process's peak RSS across exec into its children's ru_maxrss: make the input
  // in a child so this parent stays small, and report our own runs from VmHWM (reset at exec).
  if (g_strip && dir == "/tmp/sat2dsm_bench_tiling") dir += "_strip";
  const std::string strip = g_strip ? "--strip" : "--square";
  if (Spawn({self, "--make-input", dir, strip}).status != 0) return 1;
  std::printf("parent RSS at spawn: %.1f MiB (a lower bound of every child's ru_maxrss)\n",
              tiling::CurrentRssBytes() / 1048576.0);
  const std::string report = dir + "/report.json";

  std::printf("\n## flat memory: ortho of %s areas, --memory-budget %s, tile 512\n",
              g_strip ? "1 km wide along-track strip" : "square", budget.c_str());
  std::printf(
      "| area km2 | output px | wall s | tiles/s | peak RSS MiB | cache hit | gdalwarp s | "
      "gdalwarp peak MiB |\n|---|---|---|---|---|---|---|---|\n");
  for (double km2 : SplitNumbers(areas)) {
    const ChildResult c =
        Spawn({self, "--child", dir, std::to_string(km2), budget, "512", report, strip});
    if (c.status != 0) {
      std::printf("| %g | run failed (%d) |\n", km2, c.status);
      continue;
    }
    const nlohmann::json j = ReadJson(report);
    ChildResult g;
    if (peer) {
      const auto aoi = Aoi(dir, km2);
      char te[256];
      std::snprintf(te, sizeof te, "%.3f %.3f %.3f %.3f", aoi[0], aoi[1], aoi[2], aoi[3]);
      std::vector<std::string> cmd = {"gdalwarp",
                                      "-q",
                                      "-overwrite",
                                      "-rpc",
                                      "-to",
                                      "RPC_DEM=" + dir + "/dem.tif",
                                      "-t_srs",
                                      "EPSG:32631",
                                      "-tr",
                                      "0.5",
                                      "0.5",
                                      "-r",
                                      "bilinear",
                                      "-et",
                                      "0",
                                      "-ot",
                                      "Float32",
                                      "-dstnodata",
                                      "nan",
                                      "-co",
                                      "TILED=YES",
                                      "-co",
                                      "COMPRESS=DEFLATE",
                                      "-co",
                                      "BIGTIFF=YES",
                                      "-multi",
                                      "-wo",
                                      "NUM_THREADS=2",
                                      "-wm",
                                      "128",
                                      "--config",
                                      "GDAL_CACHEMAX",
                                      "64"};
      std::istringstream ts(te);
      std::string tok;
      cmd.insert(cmd.end(), {"-te"});
      while (ts >> tok) cmd.push_back(tok);
      cmd.push_back(dir + "/image.tif");
      cmd.push_back(dir + "/gdalwarp.tif");
      g = Spawn(cmd);
    }
    std::printf("| %g | %lld x %lld | %.1f | %.2f | %.1f | %.3f | %.1f | %.1f |\n", km2,
                j["grid"]["width"].get<long long>(), j["grid"]["height"].get<long long>(),
                c.seconds, j["tiles_per_second"].get<double>(),
                j["peak_rss_bytes"].get<double>() / 1048576.0, j["cache"]["hit_rate"].get<double>(),
                g.seconds, g.maxrss / 1048576.0);
    std::fflush(stdout);
  }

  std::printf("\n## tile size: ortho of 4 km2, --memory-budget %s\n", budget.c_str());
  std::printf(
      "| tile px | tiles | wall s | tiles/s | Mpx/s | cache hit | evictions | peak RSS MiB |\n"
      "|---|---|---|---|---|---|---|---|\n");
  for (double t : SplitNumbers(tiles)) {
    const ChildResult c = Spawn({self, "--child", dir, "4", budget,
                                 std::to_string(static_cast<int64_t>(t)), report, strip});
    if (c.status != 0) continue;
    const nlohmann::json j = ReadJson(report);
    const double px = j["grid"]["width"].get<double>() * j["grid"]["height"].get<double>();
    std::printf("| %g | %lld | %.1f | %.2f | %.2f | %.3f | %llu | %.1f |\n", t,
                j["tiles"].get<long long>(), c.seconds, j["tiles_per_second"].get<double>(),
                px / 1e6 / j["wall_seconds"].get<double>(), j["cache"]["hit_rate"].get<double>(),
                j["cache"]["evictions"].get<unsigned long long>(),
                j["peak_rss_bytes"].get<double>() / 1048576.0);
    std::fflush(stdout);
  }
  return 0;
}

// Byte sizes, resident set and the memory plan.
#include "tiling/memory.h"

#include <fmt/format.h>
#include <gdal.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <set>
#include <string>

namespace sat2dsm::tiling {

core::Result<size_t> ParseByteSize(const std::string& text, const std::string& option) {
  const auto bad = [&] {
    return core::Status::Failure(option + " '" + text +
                                 "': expected a size such as 4G, 512M or 1073741824 (bytes)");
  };
  if (text.empty()) return bad();
  size_t pos = 0;
  double value = 0;
  try {
    value = std::stod(text, &pos);
  } catch (...) {
    return bad();
  }
  std::string unit = text.substr(pos);
  std::transform(unit.begin(), unit.end(), unit.begin(),
                 [](unsigned char c) { return static_cast<char>(std::toupper(c)); });
  if (unit.size() > 1 && (unit.back() == 'B')) unit.pop_back();
  if (unit == "IB") return bad();
  if (unit.size() == 2 && unit[1] == 'I') unit.pop_back();  // "GiB" -> "G"
  double mult = 1;
  if (unit.empty() || unit == "B") {
    mult = 1;
  } else if (unit == "K") {
    mult = 1024.0;
  } else if (unit == "M") {
    mult = 1024.0 * 1024;
  } else if (unit == "G") {
    mult = 1024.0 * 1024 * 1024;
  } else if (unit == "T") {
    mult = 1024.0 * 1024 * 1024 * 1024;
  } else {
    return bad();
  }
  if (!(value > 0) || !std::isfinite(value)) return bad();
  return static_cast<size_t>(std::llround(value * mult));
}

std::string FormatBytes(size_t bytes) {
  const double b = static_cast<double>(bytes);
  if (b >= 1024.0 * 1024 * 1024) return fmt::format("{:.2f} GiB", b / (1024.0 * 1024 * 1024));
  if (b >= 1024.0 * 1024) return fmt::format("{:.1f} MiB", b / (1024.0 * 1024));
  if (b >= 1024.0) return fmt::format("{:.1f} KiB", b / 1024.0);
  return fmt::format("{} B", bytes);
}

namespace {
size_t StatusField(const char* key) {
  std::ifstream f("/proc/self/status");
  std::string line;
  const std::string k = std::string(key) + ":";
  while (std::getline(f, line)) {
    if (line.rfind(k, 0) == 0)
      return static_cast<size_t>(std::stoull(line.substr(k.size()))) * 1024;
  }
  return 0;
}
}  // namespace

namespace {
// The GdalCacheLimit objects alive, and the limit from before the first of them.
struct GdalCacheLimits {
  std::mutex mutex;
  std::multiset<size_t> active;
  GIntBig before = 0;
};
GdalCacheLimits& Limits() {
  static GdalCacheLimits limits;
  return limits;
}
}  // namespace

GdalCacheLimit::GdalCacheLimit(size_t bytes) : bytes_(bytes) {
  GdalCacheLimits& l = Limits();
  const std::lock_guard<std::mutex> lock(l.mutex);
  if (l.active.empty()) l.before = GDALGetCacheMax64();
  l.active.insert(bytes);
  GDALSetCacheMax64(static_cast<GIntBig>(*l.active.rbegin()));
}

GdalCacheLimit::~GdalCacheLimit() {
  GdalCacheLimits& l = Limits();
  const std::lock_guard<std::mutex> lock(l.mutex);
  l.active.erase(l.active.find(bytes_));
  GDALSetCacheMax64(l.active.empty() ? l.before : static_cast<GIntBig>(*l.active.rbegin()));
}

size_t PeakRssBytes() { return StatusField("VmHWM"); }
size_t CurrentRssBytes() { return StatusField("VmRSS"); }

core::Result<MemoryPlan> PlanMemory(size_t budget, size_t tile_bytes, size_t writer_row_bytes,
                                    size_t min_cache_bytes, int threads, size_t thread_bytes) {
  MemoryPlan p;
  p.budget = budget;
  p.tile_bytes = std::max<size_t>(tile_bytes, 1);
  p.thread_scratch = static_cast<size_t>(std::max(threads, 1)) * thread_bytes;
  constexpr size_t kMiB = 1024 * 1024;
  // GDAL's cache only serves the streaming writer (and the COG copy): sources bypass it (see
  // RasterSource). Bigger would just fill with written blocks and make RSS grow with the scene.
  p.gdal_cache = std::clamp<size_t>(writer_row_bytes + 8 * kMiB, kMinGdalCacheBytes,
                                    std::max<size_t>(budget / 8, kMinGdalCacheBytes));
  if (budget <= p.gdal_cache + min_cache_bytes + p.tile_bytes + p.thread_scratch)
    return core::Status::Failure(fmt::format(
        "--memory-budget {} is too small: one tile needs {}, the caches at least {}{}; raise "
        "--memory-budget or lower --tile-size{}",
        FormatBytes(budget), FormatBytes(p.tile_bytes), FormatBytes(p.gdal_cache + min_cache_bytes),
        p.thread_scratch ? fmt::format(", the threads' scratch {} ({} per thread)",
                                       FormatBytes(p.thread_scratch), FormatBytes(thread_bytes))
                         : std::string(),
        p.thread_scratch ? " or --threads" : ""));
  const size_t left = budget - p.gdal_cache - p.thread_scratch;
  const size_t want = static_cast<size_t>(2 * std::max(threads, 1) + 1);
  const size_t fit = std::max<size_t>(1, (left - min_cache_bytes) / 2 / p.tile_bytes);
  p.tokens = static_cast<int>(std::min(want, fit));
  p.block_cache = left - static_cast<size_t>(p.tokens) * p.tile_bytes;
  return p;
}

}  // namespace sat2dsm::tiling

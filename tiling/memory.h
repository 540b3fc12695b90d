// Memory accounting for a run: sizes as users write them ("4G", "512M"), the process's resident
// set, and the split of --memory-budget between the block cache, the GDAL block cache and the
// tiles in flight.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "core/status.h"

namespace sat2dsm::tiling {

// "4G", "512M", "1.5g", "300k", "1073741824" (binary units: K = 1024). Errors quote the text and
// name `option`.
core::Result<size_t> ParseByteSize(const std::string& text, const std::string& option);
// "3.9 GiB", "512.0 MiB", "17 B".
std::string FormatBytes(size_t bytes);

// Peak and current resident set of this process (Linux /proc/self/status VmHWM, VmRSS); 0 when
// unknown.
size_t PeakRssBytes();
size_t CurrentRssBytes();

// How a run spends its budget. Everything the engine allocates per tile is covered by
// tile_bytes * tokens, the stages' per-thread scratch by thread_scratch; the fixed part of the
// process (code, GDAL/PROJ state, thread stacks) is not in the budget and is measured by the
// benchmark.
struct MemoryPlan {
  size_t budget = 0;          // --memory-budget
  size_t gdal_cache = 0;      // GDAL's own block cache (misaligned reads, the COG step) and the
                              // streaming writer's partly filled blocks
  size_t block_cache = 0;     // our BlockCache budget
  size_t tile_bytes = 0;      // the largest tile's working set (inputs, outputs, scratch)
  int tokens = 0;             // tiles in flight at most
  size_t thread_scratch = 0;  // the stages' per-thread scratch of all worker threads, held for
                              // the run (SourceStage::ThreadScratchBytes times the threads)
  size_t working_set = 0;     // bytes of the blocks three consecutive tile rows of a band read (the
                              // block cache is capped to it: more would only hold dead blocks)
};

// The least GDAL block cache any plan assigns (PlanMemory's floor).
inline constexpr size_t kMinGdalCacheBytes = size_t{16} << 20;

// Holds GDAL's process-wide block cache limit (GDALSetCacheMax64) at `bytes` for the object's
// lifetime. GDAL's default (5% of RAM, or GDAL_CACHEMAX) would otherwise let any read through
// GDAL's cache (a whole-DEM min/max scan, a decimated overview read) grow the process by up to
// that much, outside --memory-budget. The limit is process-wide while runs may overlap (the
// learned ranking's sample DSMs run side by side), so the objects alive at once share it: the
// limit is the largest of their `bytes` (never more than one run's plan allowed), and the limit
// from before the first of them is restored when the last one ends, in whatever order they end.
class GdalCacheLimit {
 public:
  explicit GdalCacheLimit(size_t bytes);
  ~GdalCacheLimit();
  GdalCacheLimit(const GdalCacheLimit&) = delete;
  GdalCacheLimit& operator=(const GdalCacheLimit&) = delete;

 private:
  size_t bytes_ = 0;
};

// Splits `budget`: GDAL's cache gets what the writer holds (`writer_row_bytes`: the partly
// filled output blocks of the tiles in flight) plus 8 MiB (at least 16 MiB, at most 1/8 of the
// budget); each thread its `thread_bytes` of stage scratch; up to 2 * threads + 1 tiles in
// flight, but no more than half of what is left; the block cache gets the rest. Errors say how much
// is missing and what to change (--memory-budget, --tile-size, --threads).
core::Result<MemoryPlan> PlanMemory(size_t budget, size_t tile_bytes, size_t writer_row_bytes,
                                    size_t min_cache_bytes, int threads, size_t thread_bytes = 0);

}  // namespace sat2dsm::tiling

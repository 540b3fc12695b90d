// The bounded tile flow graph.
#include "tiling/engine.h"

#include <fmt/format.h>
#include <gdal.h>
#include <malloc.h>
#include <oneapi/tbb/enumerable_thread_specific.h>
#include <oneapi/tbb/flow_graph.h>
#include <oneapi/tbb/info.h>
#include <oneapi/tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <limits>
#include <mutex>
#include <numeric>
#include <optional>
#include <random>
#include <unordered_map>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "tiling/parallel.h"
#include "tiling/progress.h"

namespace sat2dsm::tiling {

namespace flow = oneapi::tbb::flow;

namespace {

// ThreadSanitizer cannot see the synchronisation inside libtbb (it is not instrumented). The
// graph's annotations (TsanRelease/TsanAcquire, tiling/parallel.h) state to TSan exactly what
// oneTBB guarantees and nothing more: a node body finishes before the message it returns is handed
// to the next node, the input node's body is serialised, and wait_for_all() returns after every
// body finished. Bodies are never ordered against each other by them, so races between our
// concurrent bodies are still reported. No-ops otherwise.
// In a node body: acquires the incoming message, releases it and the run at the end.
class NodeSync {
 public:
  NodeSync(const void* message, const void* run) : message_(message), run_(run) {
    TsanAcquire(message_);
  }
  ~NodeSync() {
    TsanRelease(message_);
    TsanRelease(run_);
  }
  NodeSync(const NodeSync&) = delete;
  NodeSync& operator=(const NodeSync&) = delete;

 private:
  const void* message_;
  const void* run_;
};

}  // namespace

core::Status EngineOptions::Validate() const {
  if (tile_size < 16 || tile_size > 16384)
    return core::Status::Failure("--tile-size " + std::to_string(tile_size) +
                                 ": must be between 16 and 16384 pixels");
  if (threads < 0) return core::Status::Failure("--threads must be 0 (all cores) or positive");
  if (block_size < 16 || block_size > 4096)
    return core::Status::Failure("internal: cache block size must be 16..4096 pixels");
  if (band_width < 0) return core::Status::Failure("internal: band width must be >= 0 pixels");
  if (memory_budget < (size_t{64} << 20))
    return core::Status::Failure("--memory-budget " + FormatBytes(memory_budget) +
                                 ": at least 64M is needed");
  return core::Status::Ok();
}

core::Status WriteReportJson(const std::string& path, const std::string& out,
                             const nlohmann::json& report) {
  const std::string file =
      path.empty() ? std::filesystem::path(out).replace_extension(".report.json").string() : path;
  return core::WriteFileAtomic(file, report.dump(2) + "\n");
}

nlohmann::json RunReport::ToJson() const {
  nlohmann::json j;
  j["tiles"] = tiles;
  j["tiles_failed"] = tiles_failed;
  j["tiles_skipped"] = tiles_skipped;
  j["tiles_resumed"] = tiles_resumed;
  j["tile_size_px"] = tile_size;
  j["threads"] = threads;
  j["halo_px"] = halo_px;
  j["band_tiles"] = band_tiles;
  j["writer_pending_peak_bytes"] = writer_pending_peak_bytes;
  j["wall_seconds"] = wall_seconds;
  j["tiles_per_second"] = wall_seconds > 0 ? static_cast<double>(tiles) / wall_seconds : 0.0;
  j["peak_rss_bytes"] = peak_rss_bytes;
  j["memory"] = {{"budget_bytes", memory.budget},
                 {"block_cache_bytes", memory.block_cache},
                 {"gdal_cache_bytes", memory.gdal_cache},
                 {"tile_bytes", memory.tile_bytes},
                 {"working_set_bytes", memory.working_set},
                 {"tiles_in_flight_max", memory.tokens},
                 {"thread_scratch_bytes", memory.thread_scratch}};
  j["cache"] = {{"hits", cache.hits},
                {"cold_hits", cache.cold_hits},
                {"misses", cache.misses},
                {"evictions", cache.evictions},
                {"demotions", cache.demotions},
                {"discards", cache.discards},
                {"waits", cache.waits},
                {"peak_bytes", cache.peak_bytes},
                {"budget_bytes", cache.budget_bytes},
                {"hit_rate", cache.hit_rate()}};
  j["stage_seconds"] = stage_seconds;
  nlohmann::json errs = nlohmann::json::array();
  for (const TileError& e : errors)
    errs.push_back({{"tile", e.tile},
                    {"x0", e.core.x0},
                    {"y0", e.core.y0},
                    {"width", e.core.width},
                    {"height", e.core.height},
                    {"message", e.message}});
  j["tile_errors"] = errs;
  return j;
}

Engine::Engine(EngineOptions options) : options_(std::move(options)) {
  options_.Validate().ThrowIfError();
  core::InitGdal();
  gdal_cache_limit_ = std::make_unique<GdalCacheLimit>(kMinGdalCacheBytes);
}

int Engine::AddSource(std::unique_ptr<RasterSource> source) {
  sources_.push_back(std::move(source));
  return static_cast<int>(sources_.size()) - 1;
}

core::Window Engine::NeededWindow(const Pipeline& pipeline, const core::Window& core) const {
  core::Window w = core;
  for (auto it = pipeline.post.rbegin(); it != pipeline.post.rend(); ++it)
    w = (*it)->Footprint(w).window(options_.drop_halo);
  return w;
}

core::Window Engine::BranchWindow(const Pipeline& pipeline, const core::Window& core) const {
  const core::Window w = NeededWindow(pipeline, core);
  return pipeline.fusion ? pipeline.fusion->BranchFootprint(w).window(options_.drop_halo ||
                                                                      options_.drop_fusion_halo)
                         : w;
}

namespace {

// Everything one tile carries through the graph.
struct TileWork {
  int64_t seq = 0;
  Tile tile;
  core::Window needed;  // the fusion's output window (the core grown by the grid stages' halo)
  core::Window branch;  // every branch's output window (needed grown by the fusion's halo)
  const std::vector<SourceRequest>* requests = nullptr;  // per branch, then the fusion's
  std::vector<core::Raster<float>> branch_out;
  // Per branch: its source windows (until its first step ran) and its steps' state; a branch
  // whose step failed or was stopped has no state and skips its remaining steps.
  std::vector<std::vector<core::Raster<float>>> branch_inputs;
  std::vector<StepData> branch_steps;
  std::vector<core::Raster<float>> result;  // the layers of the core tile
  std::atomic<int> pending{0};
  std::mutex error_mutex;
  std::string error;
  void Fail(const std::string& stage, const std::string& what) {
    std::lock_guard<std::mutex> lock(error_mutex);
    if (error.empty())
      error = fmt::format("tile {} [{},{} {}x{}] in stage {}: {}", tile.id, tile.core.x0,
                          tile.core.y0, tile.core.width, tile.core.height, stage, what);
  }
  bool failed() {
    std::lock_guard<std::mutex> lock(error_mutex);
    return !error.empty();
  }
};
// Messages are plain pointers: each TileWork is owned by the run (Run's `works`), made by the
// source and freed by the writer in our code, never by whichever oneTBB task drops the last copy.
using Msg = TileWork*;

// `r` cut to `core` (a window inside it).
core::Raster<float> CropTo(core::Raster<float> r, const core::Window& core) {
  if (r.window() == core) return r;
  core::Raster<float> out(core);
  for (int64_t y = 0; y < core.height; ++y)
    std::copy_n(r.row(core.y0 - r.window().y0 + y) + (core.x0 - r.window().x0), core.width,
                out.row(y));
  return out;
}

// Per-stage CPU time, summed over threads.
class StageClock {
 public:
  explicit StageClock(std::vector<std::string> names)
      : names_(std::move(names)), ns_(names_.size()) {
    for (auto& a : ns_) a = 0;
  }
  size_t size() const { return names_.size(); }
  template <typename F>
  void Time(size_t i, F&& f) {
    CpuTimer t(ns_[i]);
    f();
  }
  std::map<std::string, double> Seconds() const {
    std::map<std::string, double> out;
    for (size_t i = 0; i < names_.size(); ++i)
      out[names_[i]] += 1e-9 * static_cast<double>(ns_[i].load());
    return out;
  }

 private:
  std::vector<std::string> names_;
  std::vector<std::atomic<int64_t>> ns_;
};

}  // namespace

core::Result<RunReport> Engine::Run(
    const Pipeline& pipeline, const OutputGrid& grid,
    const std::function<core::Status(const core::Raster<float>&)>& sink) {
  if (pipeline.layers() != 1)
    return core::Status::Failure("internal: a pipeline of several layers needs a layer sink");
  return RunLayers(pipeline, grid,
                   [&](std::span<const core::Raster<float>> layers) { return sink(layers[0]); });
}

namespace {

// The largest number of distinct source blocks that three consecutive rows of one band read:
// what the block cache can still reuse. Rows of two bands are not taken together: the last row
// of a band and the first rows of the next read different parts of the images, so the blocks of
// the band just finished are dead (its side blocks come back only a whole band later, and the
// cache is not meant to hold them that long). `requests` holds `nr` request lists per tile.
size_t CacheWorkingSet(const TileGrid& tiles, int64_t band_tiles,
                       const std::vector<std::vector<SourceRequest>>& requests, size_t nr,
                       int64_t bs, bool drop_halo) {
  std::vector<std::vector<uint64_t>> row_blocks;  // per band row, in processing order
  std::vector<int64_t> row_band;                  // the band of each
  int64_t last_key = -1;
  for (const int64_t id : tiles.BandOrder(band_tiles)) {
    const int64_t band = (id % tiles.tiles_x()) / band_tiles;
    const int64_t key = band * tiles.tiles_y() + id / tiles.tiles_x();
    if (key != last_key) row_blocks.emplace_back(), row_band.push_back(band);
    last_key = key;
    auto& rb = row_blocks.back();
    for (size_t b = 0; b < nr; ++b)
      for (const SourceRequest& r : requests[static_cast<size_t>(id) * nr + b]) {
        const core::Window w = r.window(drop_halo);
        if (w.empty()) continue;
        for (int64_t by = w.y0 / bs; by <= (w.y1() - 1) / bs; ++by)
          for (int64_t bx = w.x0 / bs; bx <= (w.x1() - 1) / bs; ++bx)
            rb.push_back((static_cast<uint64_t>(r.source) << 56) ^
                         (static_cast<uint64_t>(by) << 28) ^ static_cast<uint64_t>(bx));
      }
  }
  for (auto& rb : row_blocks) {
    std::sort(rb.begin(), rb.end());
    rb.erase(std::unique(rb.begin(), rb.end()), rb.end());
  }
  size_t working_set = 0;
  for (size_t r = 0; r < row_blocks.size(); ++r) {
    std::vector<uint64_t> u;
    for (size_t k = r; k < std::min(r + 3, row_blocks.size()) && row_band[k] == row_band[r]; ++k)
      u.insert(u.end(), row_blocks[k].begin(), row_blocks[k].end());
    std::sort(u.begin(), u.end());
    working_set =
        std::max(working_set, static_cast<size_t>(std::unique(u.begin(), u.end()) - u.begin()));
  }
  return working_set;
}

}  // namespace

namespace {

// The planning pass of a run (once, before any tile): every tile's windows and source requests
// from the footprints, the tile halo and the largest tile working set for the memory plan.
struct TilePlan {
  TileGrid tiles;
  size_t nr = 0;  // request lists per tile: one per branch, then the fusion's
  std::vector<core::Window> needed, branch;          // per tile id (TileWork::needed, ::branch)
  std::vector<std::vector<SourceRequest>> requests;  // nr per tile id
  size_t tile_bytes = 0;
  size_t thread_bytes = 0;  // per thread: the sum over stage names of the largest scratch
  int64_t halo = 0;
};

core::Result<TilePlan> PlanTiles(const Engine& engine, const Pipeline& pipeline,
                                 const OutputGrid& grid, size_t sources, int64_t tile_size) {
  const EngineOptions& o = engine.options();
  const size_t nb = pipeline.branches.size();
  const size_t nl = static_cast<size_t>(pipeline.layers());
  TilePlan p{TileGrid(grid.width, grid.height, tile_size)};
  const int64_t n = p.tiles.count();
  p.nr = nb + 1;
  p.needed.resize(static_cast<size_t>(n));
  p.branch.resize(static_cast<size_t>(n));
  p.requests.resize(static_cast<size_t>(n) * p.nr);
  std::map<std::string, size_t> thread_scratch;  // per stage name: the largest per thread
  for (int64_t id = 0; id < n; ++id) {
    const Tile t = p.tiles.At(id);
    const core::Window w = engine.NeededWindow(pipeline, t.core);
    const core::Window bw = engine.BranchWindow(pipeline, t.core);
    p.needed[static_cast<size_t>(id)] = w;
    p.branch[static_cast<size_t>(id)] = bw;
    p.halo = std::max({p.halo, t.core.x0 - bw.x0, t.core.y0 - bw.y0, bw.x1() - t.core.x1(),
                       bw.y1() - t.core.y1()});
    // Branch outputs, the fused layers and the grid stages' copy.
    size_t bytes = static_cast<size_t>(bw.area()) * sizeof(float) * nb +
                   static_cast<size_t>(w.area()) * sizeof(float) * (nl + 1);
    for (size_t b = 0; b < p.nr; ++b) {
      auto& req = p.requests[static_cast<size_t>(id) * p.nr + b];
      const bool is_fusion = b == nb;
      if (is_fusion && !pipeline.fusion) continue;
      req = is_fusion ? pipeline.fusion->Footprint(w) : pipeline.branches[b]->Footprint(bw);
      const std::string name = is_fusion ? pipeline.fusion->name() : pipeline.branches[b]->name();
      for (const SourceRequest& r : req) {
        if (r.source < 0 || static_cast<size_t>(r.source) >= sources)
          return core::Status::Failure("internal: stage " + name + " asked for unknown source " +
                                       std::to_string(r.source));
        bytes += static_cast<size_t>(r.window(o.drop_halo).area()) * sizeof(float);
      }
      bytes +=
          is_fusion ? pipeline.fusion->ScratchBytes(w) : pipeline.branches[b]->ScratchBytes(bw);
      if (!is_fusion) {
        size_t& s = thread_scratch[name];
        s = std::max(s, pipeline.branches[b]->ThreadScratchBytes(bw));
      }
    }
    p.tile_bytes = std::max(p.tile_bytes, bytes);
  }
  for (const auto& [name, bytes] : thread_scratch) p.thread_bytes += bytes;
  return p;
}

// Tiles per band (EngineOptions::band_width), and the processing order: bands of that width, or
// shuffled (seam tests); tiles an earlier run finished (the resume journal) are left out.
int64_t BandTiles(const TilePlan& p, const EngineOptions& o, int64_t tile_size) {
  return o.band_width > 0
             ? std::min(p.tiles.tiles_x(),
                        std::max<int64_t>(1, (o.band_width + tile_size - 1) / tile_size))
             : p.tiles.tiles_x();
}

std::vector<int64_t> TileOrder(const TilePlan& p, int64_t band_tiles, const EngineOptions& o,
                               std::span<const int64_t> done) {
  std::vector<int64_t> order = p.tiles.BandOrder(band_tiles);
  if (o.shuffle_seed != 0)
    std::shuffle(order.begin(), order.end(), std::mt19937_64(o.shuffle_seed));
  std::vector<bool> is_done(static_cast<size_t>(p.tiles.count()), false);
  for (const int64_t id : done)
    if (id >= 0 && id < p.tiles.count()) is_done[static_cast<size_t>(id)] = true;
  std::erase_if(order, [&](int64_t id) { return is_done[static_cast<size_t>(id)]; });
  return order;
}

size_t BlockBytes(const EngineOptions& o) {
  return static_cast<size_t>(o.block_size * o.block_size) * sizeof(float) +
         BlockCache::kEntryOverhead;
}

// The memory plan of the run: tiles in flight, threads' scratch, GDAL's and the block cache.
core::Result<MemoryPlan> PlanRunMemory(const TilePlan& p, const OutputGrid& grid,
                                       const EngineOptions& o, int threads, int64_t band_tiles,
                                       int64_t tile_size) {
  const size_t block_bytes = BlockBytes(o);
  // The writer holds the output blocks (256 px) that tiles in flight filled partly: at most two
  // rows of them across a band (one more column for a band not aligned to the blocks).
  constexpr int64_t kOutBlock = 256;
  const int64_t band_px = std::min(grid.width, band_tiles * tile_size);
  const size_t writer_bytes = 2 * static_cast<size_t>((band_px + kOutBlock - 1) / kOutBlock + 1) *
                              static_cast<size_t>(kOutBlock * kOutBlock) * sizeof(float);
  const size_t min_cache = 4 * static_cast<size_t>(threads + 1) * block_bytes;
  core::Result<MemoryPlan> plan =
      PlanMemory(o.memory_budget, p.tile_bytes, writer_bytes, min_cache, threads, p.thread_bytes);
  if (!plan.ok()) return plan.status();
  // A cache larger than the blocks the tiles in flight can still reuse only keeps dead blocks:
  // in band order a block is reused within a band row and by the next one, so cap the cache at
  // the largest union of blocks over three consecutive rows of a band (the footprints give it
  // exactly). The band bounds it, so memory stays flat whatever the scene size. Within the cap
  // the cache holds the live blocks only: the flow drops each block at its last read within
  // three rows of its band (BlockUses).
  plan->working_set =
      CacheWorkingSet(p.tiles, band_tiles, p.requests, p.nr, o.block_size, o.drop_halo) *
      block_bytes;
  plan->block_cache = std::min(plan->block_cache, std::max(plan->working_set, min_cache));
  if (o.cache_bytes > 0) plan->block_cache = o.cache_bytes;
  return plan;
}

// Clocks: "read", each branch step ("<stage>" or "<stage>/<step>"), fusion, grid stages, write.
// `step_clock0`: per branch, the clock of its first step.
std::vector<std::string> ClockNames(const Pipeline& pipeline, std::vector<size_t>& step_clock0) {
  std::vector<std::string> names = {"read"};
  for (const SourceStage* s : pipeline.branches) {
    step_clock0.push_back(names.size());
    for (int k = 0; k < s->steps(); ++k)
      names.push_back(s->steps() == 1 ? s->name() : s->name() + "/" + s->step_name(k));
  }
  names.push_back(pipeline.fusion ? pipeline.fusion->name() : "fusion");
  for (const GridStage* s : pipeline.post) names.push_back(s->name());
  names.push_back("write");
  return names;
}

// The reads of the tiles to come, per source block, over a window of the processing order:
// when a read leaves a block that no counted read needs, the cache drops it then (a dead block
// would otherwise stay until the LRU end reaches it, so the cache would sit at its cap however
// few blocks are live, and a long run would hold more than a short one). The window is three
// rows of a band (`window` tiles, the rows the cache's cap is sized for), so the counts stay
// small whatever the scene size; a block next read farther ahead, e.g. at the side of the next
// band, is loaded again then, as the cap's design already has it.
class BlockUses {
 public:
  BlockUses(const TilePlan& plan, const std::vector<int64_t>& order,
            const std::vector<std::unique_ptr<RasterSource>>& sources, bool drop_halo,
            int64_t window)
      : plan_(plan), order_(order), sources_(sources), drop_halo_(drop_halo), window_(window) {}

  // Tile `seq` of the order enters the graph (in order): counts the reads of the tiles up to
  // `seq` + window.
  void Enter(int64_t seq) {
    const std::lock_guard<std::mutex> lock(mutex_);
    const int64_t end = std::min<int64_t>(static_cast<int64_t>(order_.size()), seq + window_ + 1);
    for (; counted_ < end; ++counted_)
      for (size_t list = 0; list < plan_.nr; ++list)
        ForEachBlock(counted_, list, [&](const BlockKey& key) { ++count_[key]; });
  }

  // Tile `seq` has read its request list `list`: the blocks no counted read needs any more
  // leave `cache`.
  void Read(int64_t seq, size_t list, BlockCache& cache) {
    std::vector<BlockKey> dead;
    {
      const std::lock_guard<std::mutex> lock(mutex_);
      ForEachBlock(seq, list, [&](const BlockKey& key) {
        const auto it = count_.find(key);
        if (it != count_.end() && --it->second == 0) {
          count_.erase(it);
          dead.push_back(key);
        }
      });
    }
    for (const BlockKey& key : dead) cache.Discard(key);
  }

 private:
  // The blocks RasterSource::Read takes for list `list` of the tile at order position `seq`
  // (a block twice when two requests read it).
  template <typename F>
  void ForEachBlock(int64_t seq, size_t list, F&& f) const {
    const int64_t id = order_[static_cast<size_t>(seq)];
    for (const SourceRequest& r : plan_.requests[static_cast<size_t>(id) * plan_.nr + list]) {
      const core::Window b = sources_[static_cast<size_t>(r.source)]->Blocks(r.window(drop_halo_));
      for (int64_t by = b.y0; by < b.y1(); ++by)
        for (int64_t bx = b.x0; bx < b.x1(); ++bx) f(BlockKey{r.source, bx, by});
    }
  }

  const TilePlan& plan_;
  const std::vector<int64_t>& order_;
  const std::vector<std::unique_ptr<RasterSource>>& sources_;
  const bool drop_halo_;
  const int64_t window_;
  std::mutex mutex_;
  std::unordered_map<BlockKey, int32_t, BlockKeyHash> count_;
  int64_t counted_ = 0;  // order positions [0, counted_) are in count_
};

// One run's flow graph: source -> limiter (the plan's tokens) -> every branch as a chain of its
// stage's steps -> gather -> fusion and grid stages -> sequencer -> serial writer, whose
// completions give the tokens back. The node bodies are the member functions below.
class TileFlow {
 public:
  TileFlow(const Pipeline& pipeline, const TilePlan& plan, const std::vector<int64_t>& order,
           const std::vector<std::unique_ptr<RasterSource>>& sources, BlockCache& cache,
           int64_t band_tiles, const EngineOptions& options, const Engine::LayerSink& sink,
           const Engine::LayerSink& failed_sink, Progress& progress)
      : pipeline_(pipeline),
        plan_(plan),
        order_(order),
        sources_(sources),
        cache_(cache),
        options_(options),
        sink_(sink),
        failed_sink_(failed_sink),
        progress_(progress),
        nb_(pipeline.branches.size()),
        nl_(static_cast<size_t>(pipeline.layers())),
        clock_(ClockNames(pipeline, step_clock0_)),
        works_(order.size()),
        uses_(plan, order, sources, options.drop_halo, 3 * band_tiles) {}

  // Runs every tile of `order` through the graph on `threads` threads.
  void Run(int threads, int tokens);
  std::vector<TileError>& errors() { return errors_; }
  const std::string& first_error() const { return first_error_; }
  std::map<std::string, double> Seconds() const { return clock_.Seconds(); }

 private:
  bool Stopped() const { return stop_.load() && options_.on_error == TileErrorPolicy::kStop; }
  Msg NextTile(oneapi::tbb::flow_control& fc);
  // Request list `list` of tile `m` (a branch's, or the fusion's last), read through the cache.
  std::vector<core::Raster<float>> Read(const TileWork& m, size_t list);
  Msg BranchStep(size_t b, int k, Msg m);
  Msg Fuse(Msg m);
  void Write(Msg m);

  const Pipeline& pipeline_;
  const TilePlan& plan_;
  const std::vector<int64_t>& order_;
  const std::vector<std::unique_ptr<RasterSource>>& sources_;
  BlockCache& cache_;
  const EngineOptions& options_;
  const Engine::LayerSink& sink_;
  const Engine::LayerSink& failed_sink_;
  Progress& progress_;
  const size_t nb_, nl_;
  std::vector<size_t> step_clock0_;
  StageClock clock_;
  oneapi::tbb::enumerable_thread_specific<Scratch> scratch_;
  std::atomic<bool> stop_{false};
  std::vector<TileError> errors_;
  std::string first_error_;
  std::vector<std::unique_ptr<TileWork>> works_;
  BlockUses uses_;
  int64_t next_ = 0;
  // TSan: the addresses every body releases (the run) and the writer releases (its tokens).
  const int run_sync_ = 0, writer_sync_ = 0;
};

Msg TileFlow::NextTile(oneapi::tbb::flow_control& fc) {
  TsanAcquire(&next_);
  TsanAcquire(&writer_sync_);  // a token comes back only after the writer freed its tile
  struct Done {
    const void* next;
    const void* run;
    ~Done() {
      TsanRelease(next);
      TsanRelease(run);
    }
  } done{&next_, &run_sync_};
  if (next_ >= static_cast<int64_t>(order_.size()) || stop_.load()) {
    fc.stop();
    return nullptr;
  }
  works_[static_cast<size_t>(next_)] = std::make_unique<TileWork>();
  TileWork* m = works_[static_cast<size_t>(next_)].get();
  m->seq = next_;
  m->tile = plan_.tiles.At(order_[static_cast<size_t>(next_)]);
  m->needed = plan_.needed[static_cast<size_t>(m->tile.id)];
  m->branch = plan_.branch[static_cast<size_t>(m->tile.id)];
  m->requests = &plan_.requests[static_cast<size_t>(m->tile.id) * plan_.nr];
  m->branch_out.resize(nb_);
  m->branch_inputs.resize(nb_);
  m->branch_steps.resize(nb_);
  m->pending = static_cast<int>(nb_);
  uses_.Enter(next_);
  ++next_;
  TsanRelease(m);
  return m;
}

std::vector<core::Raster<float>> TileFlow::Read(const TileWork& m, size_t list) {
  const std::vector<SourceRequest>& requests = m.requests[list];
  std::vector<core::Raster<float>> inputs;
  inputs.reserve(requests.size());
  for (const SourceRequest& r : requests) {
    const core::Window w = r.window(options_.drop_halo);
    inputs.push_back(w.empty()
                         ? core::Raster<float>(w)
                         : sources_[static_cast<size_t>(r.source)]->Read(w, cache_, r.source));
  }
  uses_.Read(m.seq, list, cache_);
  return inputs;
}

// Step k of branch b: the first reads the stage's windows through the cache, the last leaves
// the branch window's output for the gather. A failed or stopped branch skips its other steps.
Msg TileFlow::BranchStep(size_t b, int k, Msg m) {
  const NodeSync sync(m, &run_sync_);
  const SourceStage* stage = pipeline_.branches[b];
  StepData& d = m->branch_steps[b];
  try {
    if (k == 0) {
      if (Stopped()) return m;
      clock_.Time(0, [&] { m->branch_inputs[b] = Read(*m, b); });
      m->branch_out[b] = core::Raster<float>(m->branch, std::numeric_limits<float>::quiet_NaN());
      d.inputs = m->branch_inputs[b];
      d.out = &m->branch_out[b];
    } else if (!d.out || Stopped()) {
      d = {};
      return m;
    }
    clock_.Time(step_clock0_[b] + static_cast<size_t>(k),
                [&] { stage->Step(k, d, scratch_.local()); });
  } catch (const std::exception& e) {
    m->Fail(stage->name(), e.what());
    d = {};
  }
  if (k == 0) {  // the source windows are no longer needed
    d.inputs = {};
    m->branch_inputs[b].clear();
    m->branch_inputs[b].shrink_to_fit();
  }
  if (k == stage->steps() - 1) d = {};
  return m;
}

// The fusion of the tile's branch outputs, then the grid stages, cropped to the core tile.
Msg TileFlow::Fuse(Msg m) {
  const NodeSync sync(m, &run_sync_);
  const size_t fuse_clock = step_clock0_.back() + pipeline_.branches.back()->steps();
  std::string stage = pipeline_.fusion ? pipeline_.fusion->name() : "fusion";
  try {
    if (m->failed() || Stopped()) return m;
    core::Raster<float> cur;
    std::vector<core::Raster<float>> extra;
    if (pipeline_.fusion) {
      std::vector<core::Raster<float>> inputs;
      clock_.Time(0, [&] { inputs = Read(*m, nb_); });
      cur = core::Raster<float>(m->needed, std::numeric_limits<float>::quiet_NaN());
      for (size_t k = 1; k < nl_; ++k)
        extra.emplace_back(m->needed, std::numeric_limits<float>::quiet_NaN());
      clock_.Time(fuse_clock, [&] {
        pipeline_.fusion->Process(m->branch_out, inputs, cur, extra, scratch_.local());
      });
    } else {
      cur = std::move(m->branch_out[0]);
    }
    m->branch_out.clear();
    m->branch_out.shrink_to_fit();
    // Grid stages: each output window is the next stage's footprint (computed forward from the
    // same footprints the planning pass inverted).
    std::vector<core::Window> windows(pipeline_.post.size() + 1);
    windows.back() = m->tile.core;
    for (size_t k = pipeline_.post.size(); k-- > 0;)
      windows[k] = pipeline_.post[k]->Footprint(windows[k + 1]).window(options_.drop_halo);
    for (size_t k = 0; k < pipeline_.post.size(); ++k) {
      stage = pipeline_.post[k]->name();
      core::Raster<float> out(windows[k + 1], std::numeric_limits<float>::quiet_NaN());
      clock_.Time(fuse_clock + 1 + k,
                  [&] { pipeline_.post[k]->Process(cur, out, scratch_.local()); });
      cur = std::move(out);
    }
    // Crop the halo away: the tile writes its core only.
    m->result.push_back(CropTo(std::move(cur), m->tile.core));
    for (core::Raster<float>& e : extra) m->result.push_back(CropTo(std::move(e), m->tile.core));
  } catch (const std::exception& e) {
    m->Fail(stage, e.what());
  }
  return m;
}

// The serial writer: a failed tile stops the run or becomes no data (the policy); a finished
// one goes to the sink; the tile is freed and its token returned.
void TileFlow::Write(Msg m) {
  TsanAcquire(m);
  TsanAcquire(&writer_sync_);  // serial node: each call follows the previous one
  const bool skipped = m->result.empty() && !m->failed();  // stopped before it ran
  if (m->failed()) {
    std::string err;
    {
      std::lock_guard<std::mutex> lock(m->error_mutex);
      err = m->error;
    }
    errors_.push_back({m->tile.id, m->tile.core, err});
    if (options_.on_error == TileErrorPolicy::kStop) {
      if (first_error_.empty()) first_error_ = err;
      stop_ = true;
    } else {
      core::LogWarn(options_.label, "{} (written as nodata)", err);
      m->result.assign(nl_,
                       core::Raster<float>(m->tile.core, std::numeric_limits<float>::quiet_NaN()));
    }
  }
  if (!m->result.empty() && !Stopped()) {
    core::Status st;
    const Engine::LayerSink& to = m->failed() && failed_sink_ ? failed_sink_ : sink_;
    clock_.Time(clock_.size() - 1, [&] { st = to(m->result); });  // "write", the last
    if (!st.ok()) {
      if (first_error_.empty()) first_error_ = st.message();
      stop_ = true;
    }
  }
  if (!skipped) progress_.Tick();
  core::LogDebug(options_.label, "tile {} [{},{} {}x{}] done", m->tile.id, m->tile.core.x0,
                 m->tile.core.y0, m->tile.core.width, m->tile.core.height);
  m->result.clear();
  TsanRelease(m);
  works_[static_cast<size_t>(m->seq)].reset();
  TsanRelease(&writer_sync_);
  TsanRelease(&run_sync_);
  // Give the pages freed by this tile back to the system. glibc keeps freed memory in per-thread
  // arenas (and raises its mmap threshold after the first large free), so without this RSS
  // creeps up over a long run with fragmentation while the live bytes stay flat.
  const bool debug = core::GetLogLevel() <= core::LogLevel::kDebug;
  struct mallinfo2 heap {};
  if (debug) heap = mallinfo2();
  const size_t rss = debug ? CurrentRssBytes() : 0;
  malloc_trim(0);
  if (debug)
    core::LogDebug(options_.label,
                   "heap after a tile: {} in use, {} free in the arenas, {} mapped; resident {} "
                   "-> {} after the trim; block cache {}",
                   FormatBytes(heap.uordblks), FormatBytes(heap.fordblks), FormatBytes(heap.hblkhd),
                   FormatBytes(rss), FormatBytes(CurrentRssBytes()),
                   FormatBytes(cache_.stats().bytes));
}

// The node bodies' closures (their captures) are written by the thread that builds the graph
// and read by the workers that run them, which oneTBB's spawn orders out of TSan's sight (a
// worker of an earlier run sees no thread-creation edge). A body reads its captures only after
// acquiring this, which the builder releases once every node exists. Not per run: the address
// must be reachable without reading the closure.
const int kGraphBuilt = 0;

void TileFlow::Run(int threads, int tokens) {
  oneapi::tbb::task_arena arena(threads);
  arena.execute([&] {
    flow::graph g;
    flow::input_node<Msg> source(g, [this](oneapi::tbb::flow_control& fc) {
      TsanAcquire(&kGraphBuilt);
      return NextTile(fc);
    });
    flow::limiter_node<Msg> limiter(g, static_cast<size_t>(tokens));
    flow::broadcast_node<Msg> fan(g);
    std::vector<std::vector<std::unique_ptr<flow::function_node<Msg, Msg>>>> branch_nodes(nb_);
    for (size_t b = 0; b < nb_; ++b) {
      for (int k = 0; k < pipeline_.branches[b]->steps(); ++k) {
        branch_nodes[b].push_back(std::make_unique<flow::function_node<Msg, Msg>>(
            g, flow::unlimited, [this, b, k](Msg m) {
              TsanAcquire(&kGraphBuilt);
              return BranchStep(b, k, m);
            }));
        if (k > 0)
          flow::make_edge(*branch_nodes[b][static_cast<size_t>(k - 1)], *branch_nodes[b].back());
      }
    }
    // Waits for all branches of a tile (they finish in any order).
    using Gather = flow::multifunction_node<Msg, std::tuple<Msg>>;
    Gather gather(g, flow::unlimited, [this](const Msg& m, Gather::output_ports_type& ports) {
      TsanAcquire(&kGraphBuilt);
      const NodeSync sync(m, &run_sync_);
      if (--m->pending == 0) std::get<0>(ports).try_put(m);
    });
    flow::function_node<Msg, Msg> fuse(g, flow::unlimited, [this](Msg m) {
      TsanAcquire(&kGraphBuilt);
      return Fuse(m);
    });
    flow::sequencer_node<Msg> sequencer(g,
                                        [](const Msg& m) { return static_cast<size_t>(m->seq); });
    flow::function_node<Msg, flow::continue_msg> writer(g, flow::serial, [this](Msg m) {
      TsanAcquire(&kGraphBuilt);
      Write(m);
      return flow::continue_msg();
    });
    flow::make_edge(source, limiter);
    flow::make_edge(limiter, fan);
    for (auto& chain : branch_nodes) {
      flow::make_edge(fan, *chain.front());
      flow::make_edge(*chain.back(), gather);
    }
    flow::make_edge(flow::output_port<0>(gather), fuse);
    flow::make_edge(fuse, sequencer);
    flow::make_edge(sequencer, writer);
    flow::make_edge(writer, limiter.decrementer());
    TsanRelease(&kGraphBuilt);
    source.activate();
    g.wait_for_all();
    TsanAcquire(&run_sync_);
  });
}

}  // namespace

int Engine::Threads() const {
  return options_.threads > 0 ? options_.threads : oneapi::tbb::info::default_concurrency();
}

core::Status Engine::CheckPipeline(const Pipeline& pipeline, const OutputGrid& grid) {
  if (pipeline.branches.empty())
    return core::Status::Failure("internal: a pipeline needs at least one branch");
  if (!pipeline.fusion && pipeline.branches.size() != 1)
    return core::Status::Failure("internal: several branches need a fusion stage");
  if (grid.width <= 0 || grid.height <= 0)
    return core::Status::Failure("the output grid is empty; check the AOI / DEM extent");
  return core::Status::Ok();
}

core::Result<int64_t> Engine::FitTileSize(const Pipeline& pipeline, const OutputGrid& grid) const {
  std::string refused;  // the plan's message at the asked tile size
  for (int64_t t = options_.tile_size;; t /= 2) {
    core::Result<TilePlan> tiles = PlanTiles(*this, pipeline, grid, sources_.size(), t);
    if (!tiles.ok()) return tiles.status();
    const core::Result<MemoryPlan> plan =
        PlanRunMemory(*tiles, grid, options_, Threads(), BandTiles(*tiles, options_, t), t);
    if (plan.ok()) {
      if (t != options_.tile_size)
        core::LogWarn(options_.label,
                      "--tile-size {}: {}; tiles of {} px fit (the output does not depend on "
                      "the tile size, the time does)",
                      options_.tile_size, refused, t);
      return t;
    }
    if (refused.empty()) refused = plan.message();
    if (t / 2 < options_.min_tile_size || t / 2 < 16)
      return t == options_.tile_size
                 ? plan.status()
                 : core::Status::Failure(
                       fmt::format("{} (tiles down to {} px do not fit either)", refused, t));
  }
}

core::Result<RunReport> Engine::RunLayers(const Pipeline& pipeline, const OutputGrid& grid,
                                          const LayerSink& sink, std::span<const int64_t> done,
                                          const LayerSink& failed_sink) {
  if (core::Status s = CheckPipeline(pipeline, grid); !s.ok()) return s;
  core::Result<int64_t> tile_size = FitTileSize(pipeline, grid);
  if (!tile_size.ok()) return tile_size.status();
  return RunLayersAt(pipeline, grid, *tile_size, sink, done, failed_sink);
}

core::Result<RunReport> Engine::RunLayersAt(const Pipeline& pipeline, const OutputGrid& grid,
                                            int64_t tile_size, const LayerSink& sink,
                                            std::span<const int64_t> done,
                                            const LayerSink& failed_sink) {
  const auto wall0 = std::chrono::steady_clock::now();
  const int threads = Threads();
  core::Result<TilePlan> tiles = PlanTiles(*this, pipeline, grid, sources_.size(), tile_size);
  if (!tiles.ok()) return tiles.status();
  const int64_t band_tiles = BandTiles(*tiles, options_, tile_size);
  const std::vector<int64_t> order = TileOrder(*tiles, band_tiles, options_, done);
  core::Result<MemoryPlan> plan =
      PlanRunMemory(*tiles, grid, options_, threads, band_tiles, tile_size);
  if (!plan.ok()) return plan.status();
  BlockCache cache(plan->block_cache, options_.compress_cache);
  core::InitGdal();
  std::optional<GdalCacheLimit> gdal_cache(plan->gdal_cache);
  const int64_t n = tiles->tiles.count();
  core::LogInfo(options_.label,
                "{} tiles of {} px (halo {} px, bands of {} tiles) on {} threads; budget {}: "
                "cache {}, {} tiles in flight x {}, GDAL cache {}, threads' scratch {}",
                n, tile_size, tiles->halo, band_tiles, threads, FormatBytes(plan->budget),
                FormatBytes(plan->block_cache), plan->tokens, FormatBytes(plan->tile_bytes),
                FormatBytes(plan->gdal_cache), FormatBytes(plan->thread_scratch));

  const int64_t n_run = static_cast<int64_t>(order.size());
  Progress progress(options_.label, n_run, isatty(2) != 0, options_.progress);
  TileFlow flow(pipeline, *tiles, order, sources_, cache, band_tiles, options_, sink, failed_sink,
                progress);
  flow.Run(threads, plan->tokens);
  gdal_cache.reset();
  progress.Finish();

  RunReport report;
  report.tiles = n;
  report.tiles_skipped = n - n_run;
  report.tiles_resumed = options_.resume ? n_run : 0;
  std::vector<TileError>& errors = flow.errors();
  std::sort(errors.begin(), errors.end(),
            [](const TileError& a, const TileError& b) { return a.tile < b.tile; });
  report.tiles_failed = static_cast<int64_t>(errors.size());
  report.errors = errors;
  report.tile_size = tile_size;
  report.threads = threads;
  report.halo_px = tiles->halo;
  report.band_tiles = band_tiles;
  report.memory = *plan;
  report.cache = cache.stats();
  report.peak_rss_bytes = PeakRssBytes();
  report.stage_seconds = flow.Seconds();
  report.wall_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  if (!flow.first_error().empty()) return core::Status::Failure(flow.first_error());
  return report;
}

core::Result<RunReport> Engine::RunToFiles(const Pipeline& pipeline, const OutputGrid& grid,
                                           const std::vector<std::string>& paths,
                                           const std::vector<WriterOptions>& writers) {
  const size_t nl = static_cast<size_t>(pipeline.layers());
  if (paths.size() != nl || writers.size() != nl)
    return core::Status::Failure("internal: " + std::to_string(nl) +
                                 " output layers need as many "
                                 "paths and writer options");
  if (core::Status s = CheckPipeline(pipeline, grid); !s.ok()) return s;
  core::Result<int64_t> fitted = FitTileSize(pipeline, grid);
  if (!fitted.ok()) return fitted.status();
  const int64_t tile_size = *fitted;
  std::error_code ec;
  const bool had_partial = std::filesystem::exists(paths[0] + ".partial.tif", ec);
  // A fresh partial every time: a resumed run replays the journaled tiles into it (see
  // tile_journal.h for why the old partial is not reused).
  std::vector<std::unique_ptr<StreamingTiffWriter>> out;
  for (size_t k = 0; k < nl; ++k) {
    core::Result<std::unique_ptr<StreamingTiffWriter>> w =
        StreamingTiffWriter::Create(paths[k], grid, writers[k]);
    if (!w.ok()) return w.status();
    out.push_back(std::move(w).value());
  }
  auto write = [&](std::span<const core::Raster<float>> layers) {
    for (size_t k = 0; k < nl; ++k)
      if (core::Status st = out[k]->Write(layers[k]); !st.ok()) return st;
    return core::Status::Ok();
  };
  core::Result<std::unique_ptr<TileJournal>> journal =
      OpenJournal(grid, paths[0], nl, had_partial, tile_size,
                  [&](int64_t, std::span<const core::Raster<float>> l) { return write(l); });
  if (!journal.ok()) return journal.status();
  const TileGrid tiles(grid.width, grid.height, tile_size);
  core::Result<RunReport> r = RunLayersAt(
      pipeline, grid, tile_size,
      [&](std::span<const core::Raster<float>> layers) {
        if (core::Status st = write(layers); !st.ok()) return st;
        const core::Window& c = layers[0].window();
        return (*journal)->Append(c.y0 / tile_size * tiles.tiles_x() + c.x0 / tile_size, layers);
      },
      (*journal)->finished(), write);
  // The writers' destructors remove the partial files; a journal holding finished tiles stays
  // for --resume (an empty one is no work to keep, e.g. a memory plan refused before any tile).
  if (!r.ok()) {
    if ((*journal)->tiles() == 0) {
      (*journal)->Remove();
      return r;
    }
    core::LogWarn(options_.label,
                  "the finished tiles are kept in {}: rerun with --resume to "
                  "continue",
                  TileJournal::PathFor(paths[0]));
    return r;
  }
  const auto t0 = std::chrono::steady_clock::now();
  // The COG conversion reads and writes through GDAL's cache: keep it inside the plan.
  std::optional<GdalCacheLimit> gdal_cache(r->memory.gdal_cache);
  for (const auto& w : out) r->writer_pending_peak_bytes += w->peak_pending_bytes();
  core::Status st;
  size_t finished = 0;
  for (; finished < nl && st.ok(); ++finished) st = out[finished]->Finish();
  gdal_cache.reset();
  if (!st.ok()) {
    // All layers or none: a product whose companion layers are missing is not complete.
    std::error_code ec;
    for (size_t k = 0; k + 1 < finished; ++k) std::filesystem::remove(paths[k], ec);
    return st;
  }
  if (r->tiles_failed == 0) {
    (*journal)->Remove();
  } else {
    std::string ids;
    for (const TileError& e : r->errors) ids += (ids.empty() ? "" : ", ") + std::to_string(e.tile);
    core::LogWarn(options_.label,
                  "{} of {} tiles failed and were written as nodata (tiles {}); their "
                  "neighbours are kept in {}: rerun with --resume to retry only those tiles",
                  r->tiles_failed, r->tiles, ids, TileJournal::PathFor(paths[0]));
  }
  r->stage_seconds["finish_cog"] =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r->peak_rss_bytes = PeakRssBytes();
  return r;
}

core::Result<std::unique_ptr<TileJournal>> Engine::OpenJournal(
    const OutputGrid& grid, const std::string& out, size_t layers, bool had_partial,
    int64_t tile_size, const TileJournal::Replay& replay) const {
  const std::string path = TileJournal::PathFor(out);
  const JournalKey key{grid.width, grid.height, tile_size, static_cast<int>(layers),
                       Fnv1a64(options_.settings)};
  std::error_code ec;
  const bool have_journal = std::filesystem::exists(path, ec);
  if (options_.resume && have_journal) {
    const TileGrid tiles(grid.width, grid.height, tile_size);
    core::Result<std::unique_ptr<TileJournal>> j = TileJournal::Open(
        path, key, [&](int64_t id) { return tiles.At(id).core; }, replay);
    if (j.ok())
      core::LogInfo(options_.label, "resuming from {}: {} of {} tiles finished earlier", path,
                    (*j)->finished().size(), tiles.count());
    return j;
  }
  if (options_.resume)
    core::LogWarn(options_.label, "--resume: no journal {} (nothing to resume); starting afresh",
                  path);
  else if (have_journal || had_partial)
    core::LogWarn(options_.label,
                  "replacing the partial output of an interrupted run ({}); use --resume to "
                  "continue it instead",
                  have_journal ? path : out + ".partial.tif");
  return TileJournal::Create(path, key);
}

core::Result<RunReport> Engine::RunToFile(const Pipeline& pipeline, const OutputGrid& grid,
                                          const std::string& path, const WriterOptions& writer) {
  return RunToFiles(pipeline, grid, {path}, {writer});
}

}  // namespace sat2dsm::tiling

// The tiling engine: cuts the output grid into tiles, derives each tile's halo and input windows
// from the stages' footprints, and streams the tiles through a bounded oneTBB flow graph
//
//   tiles (input_node) -> limiter (tokens from --memory-budget) -> per-branch chains (one per
//   view or pair, in parallel; one node per step of the branch's stage, e.g. resampling ->
//   matching -> triangulation) -> gather -> fusion + grid stages -> sequencer -> ordered writer
//
// The writer returns the token, so at most MemoryPlan::tokens tiles exist at once whatever the
// scene size; with the bounded BlockCache this keeps memory flat. Exceptions inside a node become
// per-tile errors carrying the tile id; EngineOptions::on_error decides whether the run stops or
// the tile is written as nodata.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/status.h"
#include "tiling/block_cache.h"
#include "tiling/memory.h"
#include "tiling/raster_source.h"
#include "tiling/stage.h"
#include "tiling/tiff_writer.h"
#include "tiling/tile_grid.h"
#include "tiling/tile_journal.h"

namespace sat2dsm::tiling {

enum class TileErrorPolicy {
  kStop,    // the first failing tile stops the run; the run's error names the tile
  kNodata,  // failing tiles are written as NaN and listed in the report; the run goes on
};

struct EngineOptions {
  int64_t tile_size = 512;  // core tile side, output-grid pixels (--tile-size)
  // When the memory plan cannot hold a tile of tile_size, the engine halves it, down to this
  // side, before refusing the budget (logged; the outputs do not depend on the tile size: the
  // seam suites). A tile_size at or below it is never lowered.
  int64_t min_tile_size = 128;
  int threads = 0;                         // worker threads; 0 = all hardware threads (--threads)
  size_t memory_budget = size_t{4} << 30;  // bytes: block cache + tiles in flight + GDAL cache
  TileErrorPolicy on_error = TileErrorPolicy::kStop;
  uint64_t shuffle_seed = 0;      // != 0: tiles enter the graph in a shuffled order (seam tests)
  bool drop_halo = false;         // negative control of the seam suite: read every window without
                                  // its halo (the suite must then fail); never for real runs
  bool drop_fusion_halo = false;  // the same for the fusion node's filter window only (its
                                  // BranchFootprint): the branches' own halos stay
  // Tiles are walked in vertical bands at most this many output pixels wide (rounded up to whole
  // tiles), row-major inside a band (TileGrid::BandOrder): the blocks the tiles in flight share,
  // hence the block cache and the writer's partial blocks, are bounded by the band, not by the
  // scene width. 0 = whole rows (plain row-major).
  int64_t band_width = 2048;
  int64_t block_size = 256;    // block cache block side, source pixels
  bool compress_cache = true;  // LZ4 second tier in the block cache
  size_t cache_bytes = 0;      // block cache budget override (tests and benchmarks that force
                               // eviction); 0 = what the memory plan leaves
  bool progress = true;        // progress bar / log lines
  // RunToFiles checkpoints every finished tile in <out>.partial.tiles (tile_journal.h). resume:
  // continue from that journal (its finished tiles never enter the graph); otherwise a leftover
  // journal and partial are replaced. `settings` is what identifies the run beyond the grid,
  // tile size and layers (the caller's command line minus --resume/--threads); its hash is in the
  // journal and a resume with other settings is refused.
  bool resume = false;
  std::string settings;
  std::string label = "tiling";  // log component and progress label

  core::Status Validate() const;
};

// What runs per tile. Branches are the per-view (or per-pair) nodes; all produce the same window
// (the tile's core grown by the halo of the grid stages and of the fusion's filter window).
// `fusion` combines them (absent: exactly one branch, passed through); `post` are grid stages
// applied in order after fusion, to the main output only.
struct Pipeline {
  std::vector<const SourceStage*> branches;
  const FusionStage* fusion = nullptr;
  std::vector<const GridStage*> post;
  // Output layers per tile: 1 + fusion->extra_layers().
  int layers() const { return 1 + (fusion ? fusion->extra_layers() : 0); }
};

struct TileError {
  int64_t tile = 0;
  core::Window core;
  std::string message;  // "tile 12 [512,0 512x512] in stage ortho: ..."
};

struct RunReport {
  int64_t tiles = 0;
  int64_t tiles_failed = 0;
  int64_t tiles_skipped = 0;      // finished tiles taken from the resume journal (never computed)
  int64_t tiles_resumed = 0;      // tiles computed by a resumed run (0 in a fresh run)
  std::vector<TileError> errors;  // failing tiles in tile order (kNodata policy)
  int64_t tile_size = 0;
  int threads = 0;
  int64_t halo_px = 0;     // the largest halo any tile needed, output-grid pixels
  int64_t band_tiles = 0;  // tile columns per band of the tile order (see EngineOptions)
  size_t writer_pending_peak_bytes = 0;  // RunToFile: most bytes of partly filled output blocks
  MemoryPlan memory;
  CacheStats cache;
  size_t peak_rss_bytes = 0;
  double wall_seconds = 0;
  // CPU seconds summed over threads, per stage ("<stage>/<step>" per step of a stage in steps)
  std::map<std::string, double> stage_seconds;
  nlohmann::json ToJson() const;
};

// Writes a run report (indented) to `path`, or, when `path` is empty, next to the product `out`
// as <out stem>.report.json; fails naming the file when it cannot.
core::Status WriteReportJson(const std::string& path, const std::string& out,
                             const nlohmann::json& report);

class Engine {
 public:
  // Throws core::Error when the options do not validate. From construction to destruction the
  // engine holds GDAL's block cache at kMinGdalCacheBytes (a run raises it to its plan's
  // gdal_cache, then lowers it back): construct the engine BEFORE opening or scanning any
  // dataset (planning passes included), so no read grows GDAL's cache beyond the memory plan.
  explicit Engine(EngineOptions options);

  const EngineOptions& options() const { return options_; }
  // Replaces EngineOptions::settings, for a caller that knows what identifies its run only after
  // planning with this engine (e.g. `run`: the corrected RPCs and the chosen pairs).
  void set_settings(std::string settings) { options_.settings = std::move(settings); }
  // Registers a source; the returned id is what footprints put in SourceRequest::source.
  int AddSource(std::unique_ptr<RasterSource> source);
  const RasterSource& source(int id) const { return *sources_.at(static_cast<size_t>(id)); }

  // The fusion's output window a tile with core `core` needs: `core` grown backwards through the
  // grid stages' footprints.
  core::Window NeededWindow(const Pipeline& pipeline, const core::Window& core) const;
  // The branch output window of that tile: NeededWindow grown by the fusion's branch footprint.
  // Its margin around `core` is the tile halo.
  core::Window BranchWindow(const Pipeline& pipeline, const core::Window& core) const;

  // Runs the pipeline over `grid`. `sink` receives each finished core tile's layers (the main
  // output, then the fusion's extra layers), serially and in the order the tiles entered the
  // graph. Fails with the first tile error under kStop. Tiles whose ids are in `done` (finished
  // by an earlier run) never enter the graph; the report counts them in tiles_skipped. Under
  // kNodata a failed tile's NaN layers go to `failed_sink` when one is given (RunToFiles writes
  // them without journaling them as finished), else to `sink`.
  using LayerSink = std::function<core::Status(std::span<const core::Raster<float>> layers)>;
  core::Result<RunReport> RunLayers(const Pipeline& pipeline, const OutputGrid& grid,
                                    const LayerSink& sink, std::span<const int64_t> done = {},
                                    const LayerSink& failed_sink = nullptr);
  // The same for a pipeline of one layer.
  core::Result<RunReport> Run(const Pipeline& pipeline, const OutputGrid& grid,
                              const std::function<core::Status(const core::Raster<float>&)>& sink);
  // Run streaming into tiled BigTIFFs, finished as COGs: layer k to `paths[k]` with `writers[k]`
  // (one path and writer per layer; see StreamingTiffWriter). No file exists under a final name
  // unless every layer finished. Every finished tile is journaled in <paths[0]>.partial.tiles
  // (kept when the run fails or is killed, removed on success); EngineOptions::resume continues
  // from it. Tiles that failed under kNodata are written as NaN but not journaled: the journal
  // then stays after the product is committed, and a resume computes only those tiles again.
  core::Result<RunReport> RunToFiles(const Pipeline& pipeline, const OutputGrid& grid,
                                     const std::vector<std::string>& paths,
                                     const std::vector<WriterOptions>& writers);
  core::Result<RunReport> RunToFile(const Pipeline& pipeline, const OutputGrid& grid,
                                    const std::string& path, const WriterOptions& writer);

 private:
  // The checkpoint journal of the product `out`: resumed (options_.resume and one exists; its
  // tiles go to `replay`) or new. `had_partial`: <out>.partial.tif existed before this run.
  core::Result<std::unique_ptr<TileJournal>> OpenJournal(const OutputGrid& grid,
                                                         const std::string& out, size_t layers,
                                                         bool had_partial, int64_t tile_size,
                                                         const TileJournal::Replay& replay) const;
  int Threads() const;
  static core::Status CheckPipeline(const Pipeline& pipeline, const OutputGrid& grid);
  // The tile side of a run: options_.tile_size, or the largest halving of it (down to
  // min_tile_size) whose memory plan fits the budget; the budget's error when none does.
  core::Result<int64_t> FitTileSize(const Pipeline& pipeline, const OutputGrid& grid) const;
  // RunLayers at a tile side FitTileSize chose.
  core::Result<RunReport> RunLayersAt(const Pipeline& pipeline, const OutputGrid& grid,
                                      int64_t tile_size, const LayerSink& sink,
                                      std::span<const int64_t> done, const LayerSink& failed_sink);
  EngineOptions options_;
  std::unique_ptr<GdalCacheLimit> gdal_cache_limit_;
  std::vector<std::unique_ptr<RasterSource>> sources_;
};

}  // namespace sat2dsm::tiling

// Engine: halo-seam suite on a synthetic warp + box filter pipeline (and its negative control),
// tile errors under both policies, tokens bounding the tiles in flight, the COG writer, grids.
#include "tiling/engine.h"

#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <memory>
#include <numeric>
#include <optional>
#include <thread>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "tests/pixel_bits.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"
#include "tests/tiling/warp_stages.h"
#include "tiling/footprint.h"

namespace sat2dsm::tiling {
namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

// A 300 x 260 Float32 image with smooth and sharp content.
std::string MakeImage(const testing::TempDir& dir) {
  core::Raster<float> img(300, 260);
  for (int64_t y = 0; y < img.height(); ++y)
    for (int64_t x = 0; x < img.width(); ++x)
      img(x, y) = static_cast<float>(100 + 50 * std::sin(x * 0.07) * std::cos(y * 0.05) +
                                     ((x / 9 + y / 7) % 2) * 30);
  const std::string path = dir / "img.tif";
  core::GeoTiffOptions o;
  o.block_size = 64;
  core::WriteGeoTiff(path, img, o).ThrowIfError();
  return path;
}

// Output pixel centre (x+0.5, y+0.5) reads the image at an affine position, bilinear.
class WarpStage : public testing_stages::AffineWarp {
 public:
  explicit WarpStage(core::Window extent)
      : AffineWarp("warp", 0, extent, {0.8, 0.1, 7.3, -0.05, 0.9, 4.6}) {}
};

// Sum over a (2r+1)^2 box: a grid stage whose footprint gives the tiles a halo of r.
using BoxFilter = testing_stages::BoxSum;

// Throws for the tile containing output pixel (200, 10).
class FailingStage : public WarpStage {
 public:
  using WarpStage::WarpStage;
  std::string name() const override { return "boom"; }
  void Process(std::span<const core::Raster<float>> in, core::Raster<float>& out,
               Scratch& s) const override {
    if (out.window().Contains(200, 10)) throw core::Error("synthetic failure");
    WarpStage::Process(in, out, s);
  }
};

struct Fixture {
  testing::TempDir dir;
  std::string image = MakeImage(dir);
  core::Window extent{0, 0, 300, 260};
  WarpStage warp{extent};
  BoxFilter box{2};
  OutputGrid grid = testing_stages::TestGrid();

  // Options for the direct engine tests: 64-px tiles on 2 threads, quiet.
  static EngineOptions Small(int64_t tile_size = 64) {
    EngineOptions o;
    o.memory_budget = size_t{256} << 20;
    o.tile_size = tile_size;
    o.threads = 2;
    o.progress = false;
    return o;
  }
  std::unique_ptr<Engine> MakeEngine(const EngineOptions& o) {
    auto e = std::make_unique<Engine>(o);
    e->AddSource(std::move(RasterSource::Open(image)).value());
    return e;
  }

  testing::SeamRunner Runner(bool with_box) {
    return [this, with_box](const EngineOptions& o, const auto& sink) {
      Engine engine(o);
      engine.AddSource(std::move(RasterSource::Open(image, 1, o.block_size)).value());
      Pipeline p;
      p.branches = {&warp};
      if (with_box) p.post = {&box};
      return engine.Run(p, grid, sink);
    };
  }
};

TEST(EngineSeams, WarpPlusBoxFilterIsSeamless) {
  Fixture f;
  EngineOptions base;
  base.memory_budget = size_t{256} << 20;
  const auto results = testing::RunSeamSuite(f.Runner(true), f.grid.full_window(), base);
  testing::ExpectSeamless(results);
}

TEST(EngineSeams, NegativeControlZeroHaloFails) {
  Fixture f;
  EngineOptions base;
  base.memory_budget = size_t{256} << 20;
  base.drop_halo = true;
  // Both halos matter: the box filter's (grid) and the warp kernel's (image).
  const auto with_box = testing::RunSeamSuite(f.Runner(true), f.grid.full_window(), base);
  EXPECT_EQ(testing::CountDiffering(with_box), 12);
  const auto warp_only = testing::RunSeamSuite(f.Runner(false), f.grid.full_window(), base);
  EXPECT_EQ(testing::CountDiffering(warp_only), 12);
  // And with halos the warp alone is seamless too.
  base.drop_halo = false;
  testing::ExpectSeamless(testing::RunSeamSuite(f.Runner(false), f.grid.full_window(), base));
}

TEST(Engine, HaloIsDerivedFromFootprints) {
  Fixture f;
  EngineOptions o;
  o.memory_budget = size_t{256} << 20;
  Engine engine(o);
  Pipeline p;
  p.branches = {&f.warp};
  BoxFilter box3(3);
  p.post = {&f.box, &box3};
  EXPECT_EQ(engine.NeededWindow(p, {64, 64, 64, 64}), (core::Window{59, 59, 74, 74}));
  o.drop_halo = true;
  EXPECT_EQ(Engine(o).NeededWindow(p, {64, 64, 64, 64}), (core::Window{64, 64, 64, 64}));
}

TEST(Engine, TileErrorStopsTheRunWithTheTileId) {
  Fixture f;
  FailingStage boom(f.extent);
  EngineOptions o = Fixture::Small();
  auto engine_ptr = f.MakeEngine(o);
  Engine& engine = *engine_ptr;
  Pipeline p;
  p.branches = {&boom};
  core::Result<RunReport> r = engine.Run(p, f.grid, [](const auto&) { return core::Status::Ok(); });
  ASSERT_FALSE(r.ok());
  // Pixel (200, 10) is in tile column 3, row 0 of a 6-wide tile grid: tile 3.
  EXPECT_EQ(r.message(), "tile 3 [192,0 64x64] in stage boom: synthetic failure");
}

TEST(Engine, TileErrorAsNodataWritesNaNAndReportsIt) {
  Fixture f;
  FailingStage boom(f.extent);
  EngineOptions o = Fixture::Small();
  o.on_error = TileErrorPolicy::kNodata;
  auto engine_ptr = f.MakeEngine(o);
  Engine& engine = *engine_ptr;
  Pipeline p;
  p.branches = {&boom};
  int64_t nan_tiles = 0, written = 0;
  core::Result<RunReport> r = engine.Run(p, f.grid, [&](const core::Raster<float>& t) {
    ++written;
    bool all_nan = true;
    for (float v : t.values()) all_nan = all_nan && std::isnan(v);
    nan_tiles += all_nan;
    return core::Status::Ok();
  });
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(written, 30);  // 6 x 5 tiles
  EXPECT_EQ(nan_tiles, 1);
  EXPECT_EQ(r->tiles_failed, 1);
  ASSERT_EQ(r->errors.size(), 1u);
  EXPECT_EQ(r->errors[0].tile, 3);
  EXPECT_EQ(r->ToJson()["tile_errors"][0]["message"],
            "tile 3 [192,0 64x64] in stage boom: synthetic failure");
}

// The warp in three steps, each a node of the graph: "copy" keeps the source window in the state,
// "warp" warps it into the state (throwing for the window holding `fail_at`), "store" writes the
// output. Counts the windows each step ran on; a later step seeing the source windows throws
// (the engine hands them to the first step only).
class SteppedWarp : public WarpStage {
 public:
  explicit SteppedWarp(core::Window e, std::optional<std::pair<int64_t, int64_t>> fail_at = {})
      : WarpStage(e), fail_at_(fail_at) {}
  struct State : StepState {
    core::Raster<float> source, warped;
  };
  void Process(std::span<const core::Raster<float>> in, core::Raster<float>& out,
               Scratch& s) const override {
    RunSteps(in, out, s);
  }
  int steps() const override { return 3; }
  std::string step_name(int k) const override {
    return std::array<const char*, 3>{"copy", "warp", "store"}[static_cast<size_t>(k)];
  }
  void Step(int k, StepData& d, Scratch& s) const override {
    ++calls[k];
    if (k > 0 && !d.inputs.empty()) throw core::Error("step " + std::to_string(k) + " got inputs");
    if (k == 0) {
      auto st = std::make_unique<State>();
      st->source = d.inputs[0];
      d.state = std::move(st);
      return;
    }
    State& st = static_cast<State&>(*d.state);
    if (k == 1) {
      if (fail_at_ && d.out->window().Contains(fail_at_->first, fail_at_->second))
        throw core::Error("synthetic failure");
      st.warped = core::Raster<float>(d.out->window());
      WarpStage::Process(std::span<const core::Raster<float>>(&st.source, 1), st.warped, s);
      st.source = {};
      return;
    }
    std::copy(st.warped.values().begin(), st.warped.values().end(), d.out->data());
  }
  mutable std::atomic<int> calls[3] = {};

 private:
  std::optional<std::pair<int64_t, int64_t>> fail_at_;
};

// A stage in steps gives the one-step stage's output bit for bit (and passes the seam suite: tile
// sizes, threads, tiny cache, shuffled order), and reports each step's CPU time under
// "<stage>/<step>".
TEST(EngineSteps, StepsAsNodesGiveTheSameOutputAndTheirOwnClocks) {
  Fixture f;
  SteppedWarp stepped(f.extent);
  EngineOptions base;
  base.memory_budget = size_t{256} << 20;
  auto runner = [&](const SourceStage* s) -> testing::SeamRunner {
    return [&, s](const EngineOptions& o, const auto& sink) {
      Engine engine(o);
      engine.AddSource(std::move(RasterSource::Open(f.image, 1, o.block_size)).value());
      Pipeline p;
      p.branches = {s};
      p.post = {&f.box};
      return engine.Run(p, f.grid, sink);
    };
  };
  testing::ExpectSeamless(testing::RunSeamSuite(runner(&stepped), f.grid.full_window(), base));
  const auto one = testing::RunIntoRaster(runner(&f.warp), Fixture::Small(), f.grid.full_window());
  const auto three =
      testing::RunIntoRaster(runner(&stepped), Fixture::Small(), f.grid.full_window());
  ASSERT_TRUE(one.ok() && three.ok());
  const testing::SeamComparison c = testing::CompareRasters(one->first, three->first);
  EXPECT_EQ(c.differing, 0) << "of " << c.pixels;
  // Every tile went through every step.
  EXPECT_EQ(stepped.calls[0].load(), stepped.calls[2].load());
  const std::map<std::string, double>& sec = three->second.stage_seconds;
  for (const char* k : {"warp/copy", "warp/warp", "warp/store", "box"})
    EXPECT_TRUE(sec.count(k)) << k;
  EXPECT_FALSE(sec.count("warp"));
  EXPECT_TRUE(one->second.stage_seconds.count("warp"));
}

// A step that throws fails its tile (the message names the stage) and the tile's later steps do
// not run; the other tiles go on (kNodata).
TEST(EngineSteps, FailingStepSkipsTheRestOfItsTile) {
  Fixture f;
  SteppedWarp stepped(f.extent, std::make_pair(int64_t{200}, int64_t{10}));
  EngineOptions o = Fixture::Small();
  o.on_error = TileErrorPolicy::kNodata;
  auto engine = f.MakeEngine(o);
  Pipeline p;
  p.branches = {&stepped};
  core::Result<RunReport> r =
      engine->Run(p, f.grid, [](const auto&) { return core::Status::Ok(); });
  ASSERT_TRUE(r.ok()) << r.message();
  ASSERT_EQ(r->errors.size(), 1u);
  EXPECT_EQ(r->errors[0].message, "tile 3 [192,0 64x64] in stage warp: synthetic failure");
  EXPECT_EQ(stepped.calls[0].load(), 30);  // 6 x 5 tiles
  EXPECT_EQ(stepped.calls[1].load(), 30);
  EXPECT_EQ(stepped.calls[2].load(), 29);
}

// Counts the tiles between entering a branch and leaving the writer.
class CountingStage : public WarpStage {
 public:
  CountingStage(core::Window e, std::atomic<int>* live, std::atomic<int>* peak)
      : WarpStage(e), live_(live), peak_(peak) {}
  void Process(std::span<const core::Raster<float>> in, core::Raster<float>& out,
               Scratch& s) const override {
    const int now = ++*live_;
    int prev = peak_->load();
    while (now > prev && !peak_->compare_exchange_weak(prev, now)) {
    }
    WarpStage::Process(in, out, s);
  }

 private:
  std::atomic<int>* live_;
  std::atomic<int>* peak_;
};

TEST(Engine, TokensBoundTheTilesInFlight) {
  Fixture f;
  std::atomic<int> live{0}, peak{0};
  CountingStage counting(f.extent, &live, &peak);
  EngineOptions o = Fixture::Small(32);
  auto engine_ptr = f.MakeEngine(o);
  Engine& engine = *engine_ptr;
  Pipeline p;
  p.branches = {&counting};
  core::Result<RunReport> r = engine.Run(p, f.grid, [&](const core::Raster<float>&) {
    std::this_thread::sleep_for(std::chrono::microseconds(300));  // a slow disk
    --live;
    return core::Status::Ok();
  });
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles, 11 * 9);
  EXPECT_EQ(r->memory.tokens, 5);  // 2 * threads + 1, the budget is ample
  EXPECT_LE(peak.load(), r->memory.tokens);
  EXPECT_GE(peak.load(), 2);
}

TEST(Engine, RunToFileWritesACogAndNoPartialFiles) {
  Fixture f;
  EngineOptions o = Fixture::Small(97);
  auto engine_ptr = f.MakeEngine(o);
  Engine& engine = *engine_ptr;
  Pipeline p;
  p.branches = {&f.warp};
  p.post = {&f.box};
  const std::string out = f.dir / "out.tif";
  WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  core::Result<RunReport> r = engine.RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_FALSE(std::filesystem::exists(out + ".partial.tif"));
  EXPECT_FALSE(std::filesystem::exists(out + ".partial.cog.tif"));
  core::Dataset ds = std::move(core::Dataset::Open(out)).value();
  EXPECT_EQ(ds.width(), 333);
  EXPECT_EQ(ds.height(), 270);
  EXPECT_EQ(ds.epsg(), 32631);
  EXPECT_EQ(ds.metadata("IMAGE_STRUCTURE")["LAYOUT"], "COG");
  EXPECT_GE(ds.get()->GetRasterBand(1)->GetOverviewCount(), 1);  // COG overviews
  // Same values as the in-memory run.
  auto mem = testing::RunIntoRaster(f.Runner(true), o, f.grid.full_window());
  ASSERT_TRUE(mem.ok());
  const core::Raster<float> disk = ds.ReadFloat(f.grid.full_window());
  EXPECT_EQ(testing::CompareRasters(mem->first, disk).differing, 0);
  // The overview was streamed by the writer: each cell is the NaN-aware mean of its 2 x 2 cells.
  ASSERT_EQ(ds.get()->GetRasterBand(1)->GetOverviewCount(), 1);  // 333 px -> 167 fits a block
  GDALRasterBand* ovr = ds.get()->GetRasterBand(1)->GetOverview(0);
  ASSERT_EQ(ovr->GetXSize(), 167);
  ASSERT_EQ(ovr->GetYSize(), 135);
  std::vector<float> ov(167 * 135);
  ASSERT_EQ(ovr->RasterIO(GF_Read, 0, 0, 167, 135, ov.data(), 167, 135, GDT_Float32, 0, 0, nullptr),
            CE_None);
  int64_t wrong = 0, nan_cells = 0;
  for (int64_t y = 0; y < 135; ++y)
    for (int64_t x = 0; x < 167; ++x) {
      double sum = 0;
      int n = 0;
      for (int64_t fy = 2 * y; fy < std::min<int64_t>(2 * y + 2, 270); ++fy)
        for (int64_t fx = 2 * x; fx < std::min<int64_t>(2 * x + 2, 333); ++fx)
          if (!std::isnan(disk(fx, fy))) {
            sum += disk(fx, fy);
            ++n;
          }
      const float want = n ? static_cast<float>(sum / n) : kNan;
      const float got = ov[static_cast<size_t>(y * 167 + x)];
      nan_cells += std::isnan(got);
      wrong += !((std::isnan(want) && std::isnan(got)) || want == got);
    }
  EXPECT_EQ(wrong, 0);
  EXPECT_GT(nan_cells, 0);  // the warp leaves the image: some cells have no value
  // The writer held only partly filled blocks: a few 256 x 256 blocks, never the grid.
  EXPECT_GT(r->writer_pending_peak_bytes, 0u);
  EXPECT_LE(r->writer_pending_peak_bytes, size_t{4} * 256 * 256 * sizeof(float));
  // The report carries the plan and the cache statistics.
  const nlohmann::json j = r->ToJson();
  EXPECT_EQ(j["memory"]["budget_bytes"], size_t{256} << 20);
  EXPECT_GT(j["peak_rss_bytes"].get<size_t>(), 0u);
  EXPECT_GT(j["cache"]["misses"].get<uint64_t>(), 0u);
  EXPECT_TRUE(j["stage_seconds"].contains("warp"));
  EXPECT_TRUE(j["stage_seconds"].contains("box"));
  EXPECT_TRUE(j["stage_seconds"].contains("finish_cog"));
}

// Counts the tiles it computes; throws at the `stop_at`-th (1-based; 0 = never), like a run
// stopped after that many tiles.
class StopAtStage : public WarpStage {
 public:
  StopAtStage(core::Window extent, int stop_at) : WarpStage(extent), stop_at_(stop_at) {}
  std::string name() const override { return "count"; }
  void Process(std::span<const core::Raster<float>> in, core::Raster<float>& out,
               Scratch& s) const override {
    if (++count_ == stop_at_) throw core::Error("injected stop");
    WarpStage::Process(in, out, s);
  }
  int count() const { return count_.load(); }

 private:
  int stop_at_;
  mutable std::atomic<int> count_{0};
};

TEST(EngineResume, StoppedRunResumesBitIdenticalComputingOnlyTheRest) {
  Fixture f;
  EngineOptions o = Fixture::Small(32);  // 333 x 270 px: 11 x 9 = 99 tiles
  o.settings = "warp+box";
  WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  Pipeline p;
  p.post = {&f.box};
  // The truth: an uninterrupted run.
  StopAtStage plain(f.extent, 0);
  p.branches = {&plain};
  const std::string ref = f.dir / "ref.tif";
  ASSERT_TRUE(f.MakeEngine(o)->RunToFile(p, f.grid, ref, wo).ok());
  EXPECT_EQ(plain.count(), 99);
  EXPECT_FALSE(std::filesystem::exists(TileJournal::PathFor(ref)));  // removed on success

  // Stopped at the 40th tile computed: the run fails, the journal of the finished tiles stays.
  const std::string out = f.dir / "out.tif";
  StopAtStage stopping(f.extent, 40);
  p.branches = {&stopping};
  core::Result<RunReport> r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.message().find("in stage count: injected stop"), std::string::npos) << r.message();
  EXPECT_FALSE(std::filesystem::exists(out));
  ASSERT_TRUE(std::filesystem::exists(TileJournal::PathFor(out)));
  // What a kill leaves besides the journal: a partial the resumed run must replace, not trust.
  core::WriteFileAtomic(out + ".partial.tif", "not a tiff").ThrowIfError();

  // Settings, tile size: refused, naming what differs; the journal is left as it was.
  EngineOptions other = o;
  other.resume = true;
  other.settings = "warp+box --resolution 2";
  r = f.MakeEngine(other)->RunToFile(p, f.grid, out, wo);
  EXPECT_EQ(r.message(),
            out +
                ".partial.tiles: cannot resume: the interrupted run used different settings: "
                "the settings (inputs and options other than --resume, --threads, "
                "--memory-budget, --no-progress); rerun with the same settings, or without "
                "--resume to start afresh");
  other.settings = o.settings;
  other.tile_size = 64;
  r = f.MakeEngine(other)->RunToFile(p, f.grid, out, wo);
  EXPECT_EQ(r.message(),
            out +
                ".partial.tiles: cannot resume: the interrupted run used different settings: "
                "--tile-size 32 (now 64); rerun with the same settings, or without --resume "
                "to start afresh");

  // Resumed (on 1 thread: --threads does not identify the run): the journaled tiles never
  // reach the stage, the rest do, and the product is bit-identical to the uninterrupted run.
  EngineOptions resume = o;
  resume.resume = true;
  resume.threads = 1;
  StopAtStage rest(f.extent, 0);
  p.branches = {&rest};
  r = f.MakeEngine(resume)->RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles, 99);
  // Tiles before the stopping one in the graph's order finished: 39 computed before it, minus
  // those still in flight when it failed (2 threads, 5 tokens). Measured: 39 skipped.
  EXPECT_GE(r->tiles_skipped, 34);
  EXPECT_LE(r->tiles_skipped, 39);
  EXPECT_EQ(r->tiles_resumed, 99 - r->tiles_skipped);
  EXPECT_EQ(rest.count(), r->tiles_resumed);  // the stage's own count
  const nlohmann::json j = r->ToJson();
  EXPECT_EQ(j["tiles_skipped"], r->tiles_skipped);
  EXPECT_EQ(j["tiles_resumed"], r->tiles_resumed);
  EXPECT_TRUE(testing::PixelBits(out) == testing::PixelBits(ref));
  EXPECT_FALSE(std::filesystem::exists(TileJournal::PathFor(out)));
  EXPECT_FALSE(std::filesystem::exists(out + ".partial.tif"));
}

// A tile that fails under kNodata is written as NaN and listed, but not journaled as finished:
// the journal outlives the committed product and a resume computes that tile only.
TEST(EngineResume, NodataTileIsRetriedByTheResume) {
  Fixture f;
  EngineOptions o = Fixture::Small();  // 6 x 5 = 30 tiles of 64 px
  o.on_error = TileErrorPolicy::kNodata;
  o.settings = "warp";
  WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  Pipeline p;
  StopAtStage plain(f.extent, 0);
  p.branches = {&plain};
  const std::string ref = f.dir / "ref.tif", out = f.dir / "out.tif";
  ASSERT_TRUE(f.MakeEngine(o)->RunToFile(p, f.grid, ref, wo).ok());
  FailingStage boom(f.extent);
  p.branches = {&boom};
  core::Result<RunReport> r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles_failed, 1);
  EXPECT_EQ(r->ToJson()["tile_errors"][0]["tile"], 3);
  // The product is committed with tile 3 (pixels 192..255 x 0..63) as no data.
  const core::Dataset d = core::Dataset::Open(out).value();
  const core::Raster<float> t3 = d.ReadFloat({192, 0, 64, 64}, 1, 0.0f);
  int64_t nan = 0;
  for (const float v : t3.values()) nan += std::isnan(v) ? 1 : 0;
  EXPECT_EQ(nan, 64 * 64);
  EXPECT_FALSE(testing::PixelBits(out) == testing::PixelBits(ref));
  ASSERT_TRUE(std::filesystem::exists(TileJournal::PathFor(out)));
  // The resume (the failure gone) replays the 29 journaled tiles and computes tile 3 alone.
  o.resume = true;
  StopAtStage rest(f.extent, 0);
  p.branches = {&rest};
  r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles_skipped, 29);
  EXPECT_EQ(r->tiles_failed, 0);
  EXPECT_EQ(rest.count(), 1);
  EXPECT_TRUE(testing::PixelBits(out) == testing::PixelBits(ref));
  EXPECT_FALSE(std::filesystem::exists(TileJournal::PathFor(out)));
}

TEST(EngineResume, TornTailIsDroppedAndABadHeaderRefused) {
  Fixture f;
  EngineOptions o = Fixture::Small(32);
  o.threads = 1;
  WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  Pipeline p;
  StopAtStage plain(f.extent, 0);
  p.branches = {&plain};
  const std::string ref = f.dir / "ref.tif", out = f.dir / "out.tif";
  ASSERT_TRUE(f.MakeEngine(o)->RunToFile(p, f.grid, ref, wo).ok());
  StopAtStage stopping(f.extent, 21);  // 1 thread: exactly the first 20 tiles finish
  p.branches = {&stopping};
  ASSERT_FALSE(f.MakeEngine(o)->RunToFile(p, f.grid, out, wo).ok());
  // A kill in the middle of the last record: 3 bytes of it lost.
  const std::string journal = TileJournal::PathFor(out);
  std::filesystem::resize_file(journal, std::filesystem::file_size(journal) - 3);
  o.resume = true;
  StopAtStage rest(f.extent, 0);
  p.branches = {&rest};
  core::Result<RunReport> r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles_skipped, 19);  // 20 finished, the torn 20th recomputed
  EXPECT_EQ(rest.count(), 99 - 19);
  EXPECT_TRUE(testing::PixelBits(out) == testing::PixelBits(ref));
  // A journal whose header is not one: refused (never silently recomputed from scratch).
  core::WriteFileAtomic(journal, "garbage\n").ThrowIfError();
  r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  EXPECT_EQ(r.message(), journal +
                             ": not a readable resume journal (bad header); delete it, or "
                             "run without --resume to start afresh");
  // Without --resume the leftover is replaced.
  o.resume = false;
  r = f.MakeEngine(o)->RunToFile(p, f.grid, out, wo);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->tiles_skipped, 0);
  EXPECT_FALSE(std::filesystem::exists(journal));
}

TEST(Engine, BudgetTooSmallForOneTileIsAClearError) {
  Fixture f;
  EngineOptions o;
  o.memory_budget = size_t{64} << 20;
  o.tile_size = 4096;
  o.min_tile_size = 4096;  // never lowered
  o.progress = false;
  Engine engine(o);
  engine.AddSource(std::move(RasterSource::Open(f.image)).value());
  Pipeline p;
  p.branches = {&f.warp};
  OutputGrid big = f.grid;
  big.width = big.height = 4096;
  core::Result<RunReport> r = engine.Run(p, big, [](const auto&) { return core::Status::Ok(); });
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.message().find("--memory-budget 64.0 MiB is too small: one tile needs"),
            std::string::npos)
      << r.message();
}

// A tile the budget cannot hold is halved until one fits; the output equals a run at a tile size
// that fits from the start, bit for bit; below min_tile_size the budget is refused.
TEST(Engine, TileTooLargeForTheBudgetIsHalvedWithTheSameOutput) {
  Fixture f;
  OutputGrid big = f.grid;
  big.width = big.height = 2048;
  const auto run = [&](const EngineOptions& o, const auto& sink) {
    Engine engine(o);
    engine.AddSource(std::move(RasterSource::Open(f.image, 1, o.block_size)).value());
    Pipeline p;
    p.branches = {&f.warp};
    p.post = {&f.box};
    return engine.Run(p, big, sink);
  };
  EngineOptions o = Fixture::Small(4096);
  o.memory_budget = size_t{64} << 20;
  const auto lowered = testing::RunIntoRaster(run, o, big.full_window());
  ASSERT_TRUE(lowered.ok()) << lowered.message();
  // Measured: 4096 and 2048 px (one tile of the whole grid: 48.5 MiB + 19 MiB of caches) are
  // refused, 1024 px (12.4 MiB) fits.
  EXPECT_EQ(lowered->second.tile_size, 1024);
  const auto reference = testing::RunIntoRaster(run, Fixture::Small(256), big.full_window());
  ASSERT_TRUE(reference.ok()) << reference.message();
  const testing::SeamComparison c = testing::CompareRasters(reference->first, lowered->first);
  EXPECT_EQ(c.differing, 0);
  o.min_tile_size = 2048;
  const auto refused = testing::RunIntoRaster(run, o, big.full_window());
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("--memory-budget 64.0 MiB is too small: one tile needs"),
            std::string::npos)
      << refused.message();
  EXPECT_NE(refused.message().find("(tiles down to 2048 px do not fit either)"), std::string::npos)
      << refused.message();
}

TEST(TileGrid, CoresPartitionTheGrid) {
  const TileGrid tg(333, 270, 97);
  EXPECT_EQ(tg.tiles_x(), 4);
  EXPECT_EQ(tg.tiles_y(), 3);
  std::vector<int> hits(333 * 270, 0);
  for (const Tile& t : tg.All())
    for (int64_t y = t.core.y0; y < t.core.y1(); ++y)
      for (int64_t x = t.core.x0; x < t.core.x1(); ++x) ++hits[static_cast<size_t>(y * 333 + x)];
  for (int h : hits) ASSERT_EQ(h, 1);
  EXPECT_EQ(tg.At(11).core, (core::Window{291, 194, 42, 76}));
}

TEST(TileGrid, BandOrderWalksBandsOfBoundedWidth) {
  const TileGrid tg(333, 270, 64);  // 6 x 5 tiles
  const std::vector<int64_t> o = tg.BandOrder(4);
  // Band 1: columns 0-3 row by row; band 2: columns 4-5.
  const std::vector<int64_t> head = {0, 1, 2, 3, 6, 7, 8, 9, 12};
  EXPECT_EQ(std::vector<int64_t>(o.begin(), o.begin() + 9), head);
  const std::vector<int64_t> band2 = {4, 5, 10, 11, 16, 17, 22, 23, 28, 29};
  EXPECT_EQ(std::vector<int64_t>(o.end() - 10, o.end()), band2);
  std::vector<int64_t> sorted = o;
  std::sort(sorted.begin(), sorted.end());
  for (int64_t i = 0; i < 30; ++i) ASSERT_EQ(sorted[static_cast<size_t>(i)], i);
  std::vector<int64_t> row_major(30);
  std::iota(row_major.begin(), row_major.end(), 0);
  EXPECT_EQ(tg.BandOrder(0), row_major);
  EXPECT_EQ(tg.BandOrder(6), row_major);
}

TEST(TileGrid, AoiGridIsExactlyTheAoi) {
  // 360.3 x 369.9 m at 0.5 m: 720.6 -> 721 and 739.8 -> 740 cells from the AOI's origin.
  core::Result<OutputGrid> g = GridFromAoi(359746.3, 7651553.2, 360106.6, 7651923.1, 0.5, 32740);
  ASSERT_TRUE(g.ok()) << g.message();
  EXPECT_DOUBLE_EQ(g->transform.c[0], 359746.3);
  EXPECT_DOUBLE_EQ(g->transform.c[3], 7651923.1);
  EXPECT_EQ(g->width, 721);
  EXPECT_EQ(g->height, 740);
  // The case: a 256 m AOI at 0.5 m is 512 cells (decimal sides do not gain a cell).
  g = GridFromAoi(500000.1, 4000000.3, 500256.1, 4000256.3, 0.5, 32611);
  ASSERT_TRUE(g.ok()) << g.message();
  EXPECT_EQ(g->width, 512);
  EXPECT_EQ(g->height, 512);
  EXPECT_EQ(UtmEpsgForLonLat(55.65, -21.23), 32740);
  EXPECT_EQ(UtmEpsgForLonLat(5.445, 43.26), 32631);
  EXPECT_EQ(GridFromAoi(0, 0, 10, 10, 1, 4326).message(),
            "--epsg 4326: not a projected CRS in metres (use the UTM zone, e.g. 326xx)");
  EXPECT_EQ(GridFromAoi(10, 0, 0, 10, 1, 32631).message(),
            "--aoi-utm XMIN YMIN XMAX YMAX: need XMAX > XMIN and YMAX > YMIN (metres)");
}

TEST(Memory, ByteSizesAndPlan) {
  EXPECT_EQ(*ParseByteSize("4G", "--memory-budget"), size_t{4} << 30);
  EXPECT_EQ(*ParseByteSize("512M", "--memory-budget"), size_t{512} << 20);
  EXPECT_EQ(*ParseByteSize("1.5GiB", "--memory-budget"), size_t{3} << 29);
  EXPECT_EQ(*ParseByteSize("1000", "--memory-budget"), 1000u);
  EXPECT_EQ(ParseByteSize("lots", "--memory-budget").message(),
            "--memory-budget 'lots': expected a size such as 4G, 512M or 1073741824 (bytes)");
  EXPECT_EQ(ParseByteSize("-1G", "--memory-budget").message(),
            "--memory-budget '-1G': expected a size such as 4G, 512M or 1073741824 (bytes)");
  core::Result<MemoryPlan> p = PlanMemory(size_t{4} << 30, size_t{20} << 20, 0, 1 << 20, 2);
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->tokens, 5);
  EXPECT_EQ(p->gdal_cache + p->block_cache + p->tokens * p->tile_bytes, size_t{4} << 30);
  // A budget that fits two tiles only (after the caches) gets fewer tokens, never zero.
  core::Result<MemoryPlan> q = PlanMemory(size_t{200} << 20, size_t{60} << 20, 0, 1 << 20, 2);
  ASSERT_TRUE(q.ok());
  EXPECT_EQ(q->tokens, 1);
  EXPECT_LE(q->gdal_cache + q->block_cache + q->tokens * q->tile_bytes, size_t{200} << 20);
}

// A shifted copy for the block cache's tests: each 64-px tile of a 6 x 5 tile grid reads its
// window + 64 px, plus the bilinear 1-px halo, from a 512 x 448 image in 64-px blocks, so it
// touches 3 x 3 blocks.
struct ShiftedCopy {
  testing::TempDir dir;
  std::string path = dir / "shifted.tif";
  testing_stages::AffineWarp copy{"copy", 0, {0, 0, 512, 448}, {1, 0, 64, 0, 1, 64}};
  static constexpr size_t kBlockBytes = 64 * 64 * sizeof(float) + BlockCache::kEntryOverhead;

  ShiftedCopy() {
    core::Raster<float> img(512, 448);
    for (int64_t y = 0; y < img.height(); ++y)
      for (int64_t x = 0; x < img.width(); ++x) img(x, y) = static_cast<float>(x + 3 * y);
    core::GeoTiffOptions g;
    g.block_size = 64;
    EXPECT_TRUE(core::WriteGeoTiff(path, img, g).ok());
  }
  // One run in bands of `band_width` px on `threads` threads.
  core::Result<RunReport> Run(int64_t band_width, int threads) {
    EngineOptions o = Fixture::Small(64);
    o.block_size = 64;
    o.band_width = band_width;
    o.threads = threads;
    Engine engine(o);
    engine.AddSource(std::move(RasterSource::Open(path, 1, o.block_size)).value());
    Pipeline p;
    p.branches = {&copy};
    OutputGrid grid = testing_stages::TestGrid();
    grid.width = 6 * 64;
    grid.height = 5 * 64;
    return engine.Run(p, grid, [](const core::Raster<float>&) { return core::Status::Ok(); });
  }
};

// The block cache's cap is the largest union of blocks that three consecutive rows of one band
// read. On the shifted copy three rows of a 2-tile band touch 5 block rows x 4 block columns =
// 20 blocks, and three rows of the whole 6-tile width 5 x 8 = 40. Taking the last row of a band
// with the first two of the next would give 3 x 4 + 4 x 4 = 28 blocks of which the first 12 are
// dead: the cap must not count them. (On the 13.5 km2 benchmark scene the largest union lies
// within a band, so its cap did not change: bench/RESULTS.md, stop 29.)
TEST(Memory, CacheCapCountsThreeRowsOfOneBand) {
  ShiftedCopy scene;
  for (const auto& [band_width, blocks] : {std::pair<int64_t, size_t>{128, 20}, {6 * 64, 40}}) {
    core::Result<RunReport> r = scene.Run(band_width, 2);
    ASSERT_TRUE(r.ok()) << r.message();
    EXPECT_EQ(r->memory.working_set / ShiftedCopy::kBlockBytes, blocks) << band_width;
  }
}

// A block that no tile within the next three rows of its band reads leaves the cache when its
// last read is done, instead of waiting for the LRU end: the cache then holds the live blocks,
// not its cap, and a run ends with it empty (every block loaded was dropped, none evicted). On
// the shifted copy in 2-tile bands, with one thread (3 tiles in flight) the cache peaks at 15
// blocks, under the 20-block cap it filled before; with two threads (5 tiles in flight over a
// 2-tile band, 2.5 rows) the live blocks reach the cap.
TEST(Memory, CacheDropsTheBlocksNoTileToComeReads) {
  ShiftedCopy scene;
  for (const int threads : {1, 2}) {
    SCOPED_TRACE(threads);
    core::Result<RunReport> r = scene.Run(128, threads);
    ASSERT_TRUE(r.ok()) << r.message();
    EXPECT_EQ(r->memory.block_cache, 20 * ShiftedCopy::kBlockBytes);
    EXPECT_EQ(r->cache.bytes, 0u);
    EXPECT_EQ(r->cache.discards, r->cache.misses);
    EXPECT_EQ(r->cache.evictions, 0u);
    if (threads == 1) EXPECT_LE(r->cache.peak_bytes, 15 * ShiftedCopy::kBlockBytes);
  }
}

// The bug this guards against: a whole-raster scan (ortho's DEM min/max) before the run filled
// GDAL's default cache (5% of RAM), 467 MiB peak RSS at --memory-budget 4G on a 10000 px view.
TEST(Memory, EngineHoldsGdalCacheWithinThePlanFromConstruction) {
  core::InitGdal();
  testing::TempDir dir;
  const std::string path = dir / "big.tif";
  core::Raster<float> r(3000, 3000);  // 34.3 MiB decoded
  for (int64_t y = 0; y < r.height(); ++y)
    for (int64_t x = 0; x < r.width(); ++x) r(x, y) = static_cast<float>(x + 2 * y);
  ASSERT_TRUE(core::WriteGeoTiff(path, r, {}).ok());
  // Scans the whole raster through GDAL's cache; returns the cache bytes in use at the end.
  auto scan = [&](double* minmax) {
    GDALDataset* ds = GDALDataset::Open(path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY);
    EXPECT_EQ(ds->GetRasterBand(1)->ComputeRasterMinMax(FALSE, minmax), CE_None);
    const GIntBig used = GDALGetCacheUsed64();
    GDALClose(ds);
    return used;
  };
  const GIntBig before = GDALGetCacheMax64();
  const GIntBig big = GIntBig{1} << 30;
  GDALSetCacheMax64(big);
  double mm[2] = {0, 0};
  // Negative control: without an engine the scan keeps the whole raster in GDAL's cache.
  EXPECT_GT(scan(mm), GIntBig{30} << 20);
  {
    Engine engine(EngineOptions{});
    EXPECT_EQ(GDALGetCacheMax64(), static_cast<GIntBig>(kMinGdalCacheBytes));
    EXPECT_LE(scan(mm), static_cast<GIntBig>(kMinGdalCacheBytes + (1 << 20)));
    EXPECT_EQ(mm[0], 0.0);
    EXPECT_EQ(mm[1], 2999.0 + 2 * 2999.0);
  }
  EXPECT_EQ(GDALGetCacheMax64(), big);  // restored when the engine goes
  GDALSetCacheMax64(before);
}

TEST(Memory, OverlappingGdalCacheLimitsHoldTheLargestAndRestoreTheFirstOnesLimit) {
  // Two runs side by side (the learned ranking's sample DSMs) each hold a limit and end in
  // either order: the limit is the larger of those alive, and the one from before both comes
  // back when the last ends (a save-and-restore per run would leave the first run's limit).
  const GIntBig before = GDALGetCacheMax64();
  const GIntBig start = GIntBig{3} << 30;
  GDALSetCacheMax64(start);
  constexpr size_t kMiB = size_t{1} << 20;
  for (const bool larger_first : {true, false}) {
    auto a = std::make_unique<GdalCacheLimit>(larger_first ? 64 * kMiB : 32 * kMiB);
    EXPECT_EQ(GDALGetCacheMax64(), static_cast<GIntBig>(larger_first ? 64 * kMiB : 32 * kMiB));
    auto b = std::make_unique<GdalCacheLimit>(larger_first ? 32 * kMiB : 64 * kMiB);
    EXPECT_EQ(GDALGetCacheMax64(), static_cast<GIntBig>(64 * kMiB));
    a.reset();  // the first ends first
    EXPECT_EQ(GDALGetCacheMax64(), static_cast<GIntBig>(larger_first ? 32 * kMiB : 64 * kMiB));
    b.reset();
    EXPECT_EQ(GDALGetCacheMax64(), start);
  }
  GDALSetCacheMax64(before);
}

}  // namespace
}  // namespace sat2dsm::tiling

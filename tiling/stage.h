// The stage interfaces every windowed stage implements to run through the tiling engine
// (libvips-style demand-driven regions, Halide-style halos derived from footprints).
//
// A stage never sees the whole scene. For an output window it declares, in a pure Footprint
// function, which input windows it needs; the engine fetches exactly those (through the block
// cache) and calls Process, which fills exactly its output window. The footprint is the only place
// that knows the stage's support: the tile halo and the image windows are computed from it.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <ctime>
#include <deque>
#include <memory>
#include <span>
#include <string>
#include <typeindex>
#include <unordered_map>
#include <vector>

#include "core/raster.h"
#include "core/status.h"
#include "core/window.h"

namespace sat2dsm::tiling {

// One input window a stage needs. `core` is the support of the stage's sample points (e.g. the
// bounding box of the projected output pixel centres); `halo` is the kernel radius around it in
// the same pixels. The two are kept apart so the engine can derive halos (and so the negative
// control of the seam suite can drop the halo and prove the suite notices).
struct SourceRequest {
  int source = 0;       // index into the engine's sources (see Engine::AddSource)
  core::Window core;    // pixels of that source; empty when the source does not see the window
  int64_t halo = 0;     // pixels added on every side of `core`
  core::Window bounds;  // the source's extent; the request is clipped to it (empty = no clip)

  // The window actually read: core grown by the halo (or not, for the negative control), clipped
  // to `bounds`. Empty when the source does not see the output window at all.
  core::Window window(bool drop_halo = false) const {
    if (core.empty()) return {};
    const core::Window w = core.Expanded(drop_halo ? 0 : halo);
    return bounds.empty() ? w : w.Intersect(bounds);
  }
};

// CPU time of the calling thread, nanoseconds (what per-stage CPU figures are summed from).
inline int64_t ThreadCpuNs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

// Adds the calling thread's CPU time over its lifetime to `sink` (nanoseconds).
class CpuTimer {
 public:
  explicit CpuTimer(std::atomic<int64_t>& sink) : sink_(sink), t0_(ThreadCpuNs()) {}
  ~CpuTimer() { sink_ += ThreadCpuNs() - t0_; }
  CpuTimer(const CpuTimer&) = delete;
  CpuTimer& operator=(const CpuTimer&) = delete;

 private:
  std::atomic<int64_t>& sink_;
  int64_t t0_;
};

// Per-thread scratch memory. A stage keeps buffers and thread-unsafe helpers (e.g. a PROJ
// coordinate transformation) here; one Scratch exists per worker thread and lives for the run,
// so allocations are made once (libvips start/generate/stop).
class Scratch {
 public:
  // A buffer of doubles reused across calls; `slot` distinguishes buffers of one stage. The
  // reference stays valid for the life of the Scratch.
  std::vector<double>& Doubles(int slot) {
    if (static_cast<size_t>(slot) >= doubles_.size()) doubles_.resize(slot + 1);
    return doubles_[slot];
  }
  // A per-thread object of type T made by `make()` on first use on this thread.
  template <typename T, typename Make>
  T& Object(const void* owner, Make make) {
    auto& slot = objects_[{owner, std::type_index(typeid(T))}];
    if (!slot)
      slot = std::shared_ptr<void>(make().release(), [](void* p) { delete static_cast<T*>(p); });
    return *static_cast<T*>(slot.get());
  }

 private:
  struct Key {
    const void* owner;
    std::type_index type;
    bool operator==(const Key&) const = default;
  };
  struct KeyHash {
    size_t operator()(const Key& k) const {
      return std::hash<const void*>()(k.owner) ^ (k.type.hash_code() << 1);
    }
  };
  std::deque<std::vector<double>> doubles_;  // deque: references stay valid as slots are added
  std::unordered_map<Key, std::shared_ptr<void>, KeyHash> objects_;
};

// What a stage computed in steps hands from one step to the next for one output window (e.g.
// the epipolar images, then the disparities). Each stage derives its own.
struct StepState {
  virtual ~StepState() = default;
};

// One output window on its way through a stage's steps (SourceStage::Step).
struct StepData {
  std::span<const core::Raster<float>> inputs;  // Footprint's windows; step 0 only (then empty)
  core::Raster<float>* out = nullptr;           // the output window, NaN-filled; the last step
                                                // fills it, earlier steps read its window only
  std::unique_ptr<StepState> state;             // made by step 0, handed along to the last
};

// A stage that reads sources (images, DEMs) and writes the output grid: ortho resampling,
// triangulation of a pair, ... Implementations must be thread-safe for concurrent calls with
// different windows and scratch objects; they keep no mutable state of their own.
class SourceStage {
 public:
  virtual ~SourceStage() = default;
  virtual std::string name() const = 0;
  // Pure: the same output window always gives the same requests.
  virtual std::vector<SourceRequest> Footprint(const core::Window& out) const = 0;
  // `inputs[i]` holds the window of request i (pixels outside the source are NaN; a request with
  // an empty window gives an empty raster). Fills every pixel of `out` (out.window() is the output
  // window in output grid pixels); NaN marks "no value".
  virtual void Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
                       Scratch& scratch) const = 0;
  // Bytes of scratch memory Process needs for an output window (for the memory plan); for a
  // stage in steps, including the state a window holds between its steps. Held per tile in
  // flight.
  virtual size_t ScratchBytes(const core::Window& out) const { return 0; }
  // Bytes of per-thread Scratch objects the stage keeps after processing `out` (buffers that are
  // grown and never shrunk, e.g. a matcher's volumes): held for the whole run by every worker
  // thread, whatever the number of tiles in flight. Stages of one name() share them (one object
  // per thread for all branches of that stage), so the memory plan reserves, per stage name, the
  // threads times the largest value over the tiles and branches.
  virtual size_t ThreadScratchBytes(const core::Window& out) const { return 0; }

  // A stage may be computed in steps (e.g. epipolar resampling -> matching -> triangulation):
  // the engine runs each step as its own flow-graph node, so the branches of a tile can be at
  // different steps at once and every step has its own CPU time in the report
  // ("<name>/<step name>"). Step k runs on `data` after step k - 1 (on any thread, with that
  // thread's scratch); Process must equal the steps run in order (RunSteps). Default: one step,
  // Process.
  virtual int steps() const { return 1; }
  virtual std::string step_name(int k) const { return name(); }
  virtual void Step(int k, StepData& data, Scratch& scratch) const {
    Process(data.inputs, *data.out, scratch);
  }
  // Every step of `inputs` -> `out` in order on one thread: a stepped stage's Process.
  void RunSteps(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
                Scratch& scratch) const {
    StepData data{inputs, &out, nullptr};
    for (int k = 0; k < steps(); ++k) {
      Step(k, data, scratch);
      data.inputs = {};
    }
  }
};

// A stage from the output grid to the output grid (a filter, a fusion clean-up, ...). Its
// footprint is a window of the same grid; chaining grid stages is what gives tiles a halo.
class GridStage {
 public:
  virtual ~GridStage() = default;
  virtual std::string name() const = 0;
  // Pure. The returned request's `source` is ignored (the input is the previous stage's output).
  virtual SourceRequest Footprint(const core::Window& out) const = 0;
  // `input` covers Footprint(out).window() exactly (NaN where the previous stage had no value).
  virtual void Process(const core::Raster<float>& input, core::Raster<float>& out,
                       Scratch& scratch) const = 0;
};

// The stage that combines the branches of a tile (e.g. the fusion of per-pair height layers).
// Its support is declared like any stage's: for an output window it needs the branch outputs over
// a larger window (its filter window: BranchFootprint, whose halo the engine adds to every
// branch window) and may read sources of its own (Footprint: e.g. image windows for an
// orthophoto guide). It can also produce extra output layers (e.g. a count map) over the same
// window, which the engine crops and hands to the sink beside the main output.
class FusionStage {
 public:
  virtual ~FusionStage() = default;
  virtual std::string name() const = 0;
  // Pure. The window of every branch output that `out` needs; `source` is ignored.
  virtual SourceRequest BranchFootprint(const core::Window& out) const = 0;
  // Pure. Source windows Process reads besides the branch outputs (none by default).
  virtual std::vector<SourceRequest> Footprint(const core::Window& out) const { return {}; }
  // Extra output layers Process fills (0 = the main output only).
  virtual int extra_layers() const { return 0; }
  // `branches[b]` covers BranchFootprint(out.window()).window() exactly (NaN = no value);
  // `inputs[i]` holds Footprint's request i; `extra` holds extra_layers() rasters over out's
  // window, NaN-filled. Fills every cell of `out` and of each extra layer.
  virtual void Process(std::span<const core::Raster<float>> branches,
                       std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
                       std::span<core::Raster<float>> extra, Scratch& scratch) const = 0;
  // Bytes of scratch memory Process needs for an output window (for the memory plan).
  virtual size_t ScratchBytes(const core::Window& out) const { return 0; }
};

}  // namespace sat2dsm::tiling

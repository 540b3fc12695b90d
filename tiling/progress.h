// Progress of a tiled run: a redrawn bar on a terminal (tiles done, tiles/s, ETA), plain log
// lines (every 10% or 30 s) otherwise, so batch logs stay readable.
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace sat2dsm::tiling {

class Progress {
 public:
  // `tty`: draw a bar on stderr (callers pass isatty(2)); `enabled` false prints nothing.
  // `unit` names what is counted (a run's phases count pairs, not tiles).
  Progress(std::string label, int64_t total, bool tty, bool enabled = true,
           std::string unit = "tiles");
  // One more tile done (thread-safe).
  void Tick();
  // Final line (always printed when enabled).
  void Finish();

 private:
  void Print(bool final);
  std::string label_, unit_;
  int64_t total_, done_ = 0;
  bool tty_, enabled_;
  std::chrono::steady_clock::time_point start_, last_print_;
  int last_decile_ = 0;
  std::mutex mutex_;
};

}  // namespace sat2dsm::tiling

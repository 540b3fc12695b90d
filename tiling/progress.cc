// Terminal progress bar / log-line progress.
#include "tiling/progress.h"

#include <fmt/format.h>

#include <cstdio>

#include "core/log.h"

namespace sat2dsm::tiling {

Progress::Progress(std::string label, int64_t total, bool tty, bool enabled, std::string unit)
    : label_(std::move(label)),
      unit_(std::move(unit)),
      total_(total),
      tty_(tty),
      enabled_(enabled) {
  start_ = last_print_ = std::chrono::steady_clock::now();
}

void Progress::Tick() {
  std::lock_guard<std::mutex> lock(mutex_);
  ++done_;
  if (!enabled_) return;
  const auto now = std::chrono::steady_clock::now();
  const double since = std::chrono::duration<double>(now - last_print_).count();
  const int decile = total_ ? static_cast<int>(10 * done_ / total_) : 10;
  if (tty_ ? since >= 0.1 : (decile > last_decile_ || since >= 30.0)) {
    last_decile_ = decile;
    last_print_ = now;
    Print(false);
  }
}

void Progress::Finish() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (enabled_) Print(true);
}

void Progress::Print(bool final) {
  const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const double rate = secs > 0 ? static_cast<double>(done_) / secs : 0.0;
  const double eta = rate > 0 ? static_cast<double>(total_ - done_) / rate : 0.0;
  const std::string text =
      fmt::format("{}/{} {}, {:.1f} {}/s, {}", done_, total_, unit_, rate, unit_,
                  final ? fmt::format("done in {:.1f} s", secs) : fmt::format("ETA {:.0f} s", eta));
  if (tty_) {
    constexpr int kWidth = 30;
    const int filled = total_ ? static_cast<int>(kWidth * done_ / total_) : kWidth;
    std::fprintf(stderr, "\r%s [%s%s] %s\033[K%s", label_.c_str(), std::string(filled, '#').c_str(),
                 std::string(kWidth - filled, ' ').c_str(), text.c_str(), final ? "\n" : "");
    std::fflush(stderr);
  } else {
    core::LogInfo(label_, "{}", text);
  }
}

}  // namespace sat2dsm::tiling

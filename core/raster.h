// Raster<T>: a dense row-major image buffer that knows which window of a larger grid it covers.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "core/status.h"
#include "core/window.h"

namespace sat2dsm::core {

template <typename T>
class Raster {
 public:
  Raster() = default;
  Raster(int64_t width, int64_t height, T fill = T{})
      : window_{0, 0, width, height}, data_(Checked(width, height), fill) {}
  Raster(const Window& window, T fill = T{})
      : window_(window), data_(Checked(window.width, window.height), fill) {}

  int64_t width() const { return window_.width; }
  int64_t height() const { return window_.height; }
  // Where this buffer sits in the full grid (image or DSM) it was cut from.
  const Window& window() const { return window_; }
  void set_origin(int64_t x0, int64_t y0) {
    window_.x0 = x0;
    window_.y0 = y0;
  }
  size_t size() const { return data_.size(); }
  bool empty() const { return data_.empty(); }

  T& operator()(int64_t x, int64_t y) { return data_[static_cast<size_t>(y * width() + x)]; }
  const T& operator()(int64_t x, int64_t y) const {
    return data_[static_cast<size_t>(y * width() + x)];
  }
  T* row(int64_t y) { return data_.data() + y * width(); }
  const T* row(int64_t y) const { return data_.data() + y * width(); }
  T* data() { return data_.data(); }
  const T* data() const { return data_.data(); }
  std::vector<T>& values() { return data_; }
  const std::vector<T>& values() const { return data_; }
  size_t bytes() const { return data_.size() * sizeof(T); }

 private:
  static size_t Checked(int64_t w, int64_t h) {
    if (w < 0 || h < 0) throw Error("internal: raster with negative size");
    return static_cast<size_t>(w) * static_cast<size_t>(h);
  }
  Window window_;
  std::vector<T> data_;
};

}  // namespace sat2dsm::core

// Window: an axis-aligned rectangle of whole pixels (x0, y0 = top-left pixel, half-open).
#pragma once

#include <algorithm>
#include <cstdint>
#include <ostream>

namespace sat2dsm::core {

struct Window {
  int64_t x0 = 0;  // first column
  int64_t y0 = 0;  // first row
  int64_t width = 0;
  int64_t height = 0;

  int64_t x1() const { return x0 + width; }   // one past the last column
  int64_t y1() const { return y0 + height; }  // one past the last row
  bool empty() const { return width <= 0 || height <= 0; }
  int64_t area() const { return empty() ? 0 : width * height; }
  bool Contains(int64_t x, int64_t y) const { return x >= x0 && x < x1() && y >= y0 && y < y1(); }
  bool Contains(const Window& w) const {
    return w.empty() || (w.x0 >= x0 && w.y0 >= y0 && w.x1() <= x1() && w.y1() <= y1());
  }

  // Grown by `margin` pixels on every side (negative shrinks).
  Window Expanded(int64_t margin) const {
    return {x0 - margin, y0 - margin, width + 2 * margin, height + 2 * margin};
  }
  Window Intersect(const Window& o) const {
    const int64_t ax = std::max(x0, o.x0), ay = std::max(y0, o.y0);
    const int64_t bx = std::min(x1(), o.x1()), by = std::min(y1(), o.y1());
    if (bx <= ax || by <= ay) return {ax, ay, 0, 0};
    return {ax, ay, bx - ax, by - ay};
  }
  Window Union(const Window& o) const {
    if (empty()) return o;
    if (o.empty()) return *this;
    const int64_t ax = std::min(x0, o.x0), ay = std::min(y0, o.y0);
    const int64_t bx = std::max(x1(), o.x1()), by = std::max(y1(), o.y1());
    return {ax, ay, bx - ax, by - ay};
  }
  bool operator==(const Window&) const = default;
};

inline std::ostream& operator<<(std::ostream& os, const Window& w) {
  return os << "[" << w.x0 << "," << w.y0 << " " << w.width << "x" << w.height << "]";
}

}  // namespace sat2dsm::core

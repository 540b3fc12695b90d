// A real browser for the HTML reports' tests: Debian's headless Chromium renders a page to a
// screenshot and dumps the DOM it built; the screenshot's figures tell a drawn page from a blank
// one.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include "core/gdal_io.h"

namespace sat2dsm::testing {

inline constexpr char kChromium[] = "/usr/bin/chromium";

// Output (stdout and stderr) of a shell command.
inline std::string Shell(const std::string& cmd) {
  std::string out;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) out.append(buf.data(), n);
  pclose(p);
  return out;
}

struct RenderedPage {
  std::string log;  // the browser's stderr: console messages are "CONSOLE(line)" lines
  std::string dom;  // the DOM after the page's scripts ran
  bool screenshot = false;
  int64_t width = 0, height = 0;
  double grey_stddev = 0;  // of the screenshot's grey values (a blank page: 0)
  size_t colours = 0;      // distinct colours at 5 bits a channel (text alone: grey shades only)
};

// Renders `html` (a file) at `width` x `height` px; `work` holds the browser profile and the
// screenshot (work/page.png).
inline RenderedPage RenderInChromium(const std::string& html, const std::filesystem::path& work,
                                     int width = 1280, int height = 2400) {
  RenderedPage r;
  const std::string shot = (work / "page.png").string();
  const std::string browser =
      "timeout 120 " + std::string(kChromium) +
      " --headless --no-sandbox --disable-gpu --user-data-dir=" + (work / "profile").string() +
      " --enable-logging=stderr --v=0 ";
  r.log = Shell(browser + "--screenshot=" + shot + " --window-size=" + std::to_string(width) + "," +
                std::to_string(height) + " file://" + html);
  r.dom = Shell(browser + "--dump-dom file://" + html);
  if (!std::filesystem::exists(shot)) return r;
  const core::Dataset png = core::Dataset::Open(shot).value();
  if (png.bands() < 3) return r;
  r.screenshot = true;
  r.width = png.width();
  r.height = png.height();
  std::vector<core::Raster<float>> bands;
  for (int b = 1; b <= 3; ++b) bands.push_back(png.ReadFloat(png.full_window(), b));
  double sum = 0, sum2 = 0;
  std::set<int> colours;
  const size_t n = bands[0].size();
  for (size_t i = 0; i < n; ++i) {
    const double g = (bands[0].data()[i] + bands[1].data()[i] + bands[2].data()[i]) / 3;
    sum += g, sum2 += g * g;
    colours.insert(static_cast<int>(bands[0].data()[i]) / 8 * 1024 +
                   static_cast<int>(bands[1].data()[i]) / 8 * 32 +
                   static_cast<int>(bands[2].data()[i]) / 8);
  }
  const double mean = sum / static_cast<double>(n);
  r.grey_stddev = std::sqrt(sum2 / static_cast<double>(n) - mean * mean);
  r.colours = colours.size();
  std::printf("screenshot %lld x %lld: grey stddev %.1f, %zu colours (5 bits a channel)\n",
              static_cast<long long>(r.width), static_cast<long long>(r.height), r.grey_stddev,
              r.colours);
  return r;
}

// Occurrences of `part` in `text`.
inline int CountOf(const std::string& text, const std::string& part) {
  int n = 0;
  for (size_t at = text.find(part); at != std::string::npos; at = text.find(part, at + 1)) ++n;
  return n;
}

}  // namespace sat2dsm::testing

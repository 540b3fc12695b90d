// core::SampledPercentiles: the scene-wide grey range from a sample, against the exact
// percentiles of every pixel.
#include "core/gdal_io.h"

#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <vector>

#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

// Pixel (x, y) of the test image: the left half dark (300..799), the right half bright
// (1500..1999), uniform within each half (a hash of the position).
uint16_t Value(int64_t x, int64_t y, int64_t width) {
  uint64_t h = static_cast<uint64_t>(x) * 0x9E3779B97F4A7C15ull ^
               static_cast<uint64_t>(y) * 0xC2B2AE3D27D4EB4Full;
  h ^= h >> 31;
  h *= 0xBF58476D1CE4E5B9ull;
  h ^= h >> 29;
  return static_cast<uint16_t>((x < width / 2 ? 300 : 1500) + h % 500);
}

// The exact percentile of a window's pixels as SampledPercentiles defines it (element
// floor(q (n - 1)) of the sorted values), from the histogram of every pixel.
double ExactPercentile(const std::array<uint64_t, 65536>& hist, double q) {
  uint64_t n = 0;
  for (uint64_t c : hist) n += c;
  const uint64_t k = static_cast<uint64_t>(q * static_cast<double>(n - 1));
  uint64_t seen = 0;
  for (size_t v = 0; v < hist.size(); ++v) {
    seen += hist[v];
    if (seen > k) return static_cast<double>(v);
  }
  return -1;
}

// A window above 8192 x 8192 pixels is sampled by patches (a decimated read would decode every
// block): the percentiles stay within a few grey levels of the exact ones; a smaller part of the
// image, read decimated, gets its own.
TEST(SampledPercentiles, LargeWindowsSampledByPatchesMatchTheExactPercentiles) {
  InitGdal();
  testing::TempDir dir;
  const std::string path = dir / "large.tif";
  constexpr int64_t kSize = 8300;  // 68.9 Mpx, above the 67.1 Mpx of a decimated read
  std::array<uint64_t, 65536> all{}, left{};
  const core::Window part{1000, 2000, 3000, 3000};  // in the dark half only
  {
    const char* co[] = {"TILED=YES", "COMPRESS=DEFLATE", "ZLEVEL=1", nullptr};
    GDALDataset* ds = GetGDALDriverManager()->GetDriverByName("GTiff")->Create(
        path.c_str(), kSize, kSize, 1, GDT_UInt16, const_cast<char**>(co));
    ASSERT_NE(ds, nullptr);
    std::vector<uint16_t> row(kSize);
    for (int64_t y = 0; y < kSize; ++y) {
      for (int64_t x = 0; x < kSize; ++x) {
        row[x] = Value(x, y, kSize);
        ++all[row[x]];
        if (part.Contains(x, y)) ++left[row[x]];
      }
      ASSERT_EQ(ds->GetRasterBand(1)->RasterIO(GF_Write, 0, static_cast<int>(y), kSize, 1,
                                               row.data(), kSize, 1, GDT_UInt16, 0, 0, nullptr),
                CE_None);
    }
    GDALClose(ds);
  }
  const Window whole{0, 0, kSize, kSize};
  double lo = 0, hi = 0;
  ASSERT_TRUE(SampledPercentiles({{path, 1, whole}}, 0.005, 0.995, &lo, &hi).ok());
  const double exact_lo = ExactPercentile(all, 0.005), exact_hi = ExactPercentile(all, 0.995);
  std::printf("whole: sampled %.0f .. %.0f, exact %.0f .. %.0f\n", lo, hi, exact_lo, exact_hi);
  // Exact: 305 .. 1994 (uniform halves: 0.5% of the pixels is 1% of the dark half, 5 levels).
  // A 1 M-sample estimate of them is within about 1 level; 3 levels allowed.
  EXPECT_NEAR(lo, exact_lo, 3);
  EXPECT_NEAR(hi, exact_hi, 3);
  ASSERT_TRUE(SampledPercentiles({{path, 1, part}}, 0.005, 0.995, &lo, &hi).ok());
  const double part_lo = ExactPercentile(left, 0.005), part_hi = ExactPercentile(left, 0.995);
  std::printf("part: sampled %.0f .. %.0f, exact %.0f .. %.0f\n", lo, hi, part_lo, part_hi);
  // The part is 9 Mpx (a decimated read) and dark only: 302 .. 797.
  EXPECT_NEAR(lo, part_lo, 3);
  EXPECT_NEAR(hi, part_hi, 3);
  EXPECT_LT(hi, 800);
}

}  // namespace
}  // namespace sat2dsm::core

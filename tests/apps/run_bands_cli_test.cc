// `sat2dsm run` on 3-band images: the simulated grey views written as RGB with known band gains
// whose Rec. 601 luminance is the grey value (to the rounding of UInt16), so the run matched on
// the luminance must equal the grey run within that rounding, and the orthophoto keeps the bands.
#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/evaluation/evaluate.h"
#include "tests/apps/run_scene.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

namespace fs = std::filesystem;

// Band gains: 0.299 * 1.2 + 0.587 * 0.9 + 0.114 * kBlue = 1, so the luminance of (1.2 g, 0.9 g,
// kBlue g) is g.
constexpr double kGain[3] = {1.2, 0.9, (1.0 - 0.299 * 1.2 - 0.587 * 0.9) / 0.114};

// `grey` (UInt16, one band) written as a 3-band UInt16 RGB image at `rgb`, band k = round(gain_k
// * grey); its RPB and IMD sidecars copied along.
void WriteRgb(const std::string& grey, const std::string& rgb) {
  const core::Dataset g = core::Dataset::Open(grey).value();
  const core::Raster<float> v = g.ReadFloat(g.full_window());
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  GDALDataset* out = drv->Create(rgb.c_str(), static_cast<int>(v.width()),
                                 static_cast<int>(v.height()), 3, GDT_UInt16, nullptr);
  ASSERT_NE(out, nullptr);
  std::vector<uint16_t> band(v.size());
  for (int b = 0; b < 3; ++b) {
    for (size_t i = 0; i < v.size(); ++i)
      band[i] = static_cast<uint16_t>(std::clamp(std::lround(kGain[b] * v.data()[i]), 0L, 65535L));
    ASSERT_EQ(
        out->GetRasterBand(b + 1)->RasterIO(
            GF_Write, 0, 0, static_cast<int>(v.width()), static_cast<int>(v.height()), band.data(),
            static_cast<int>(v.width()), static_cast<int>(v.height()), GDT_UInt16, 0, 0, nullptr),
        CE_None);
  }
  GDALClose(out);
  for (const std::string ext : {".RPB", ".IMD"})
    fs::copy_file(fs::path(grey).replace_extension(ext), fs::path(rgb).replace_extension(ext));
}

struct Diff {
  double median = 0, p99 = 0;
  int64_t common = 0, only_one = 0;
};
// |a - gain * b| over the cells valid in both of band `band_a` of `a` and band `band_b` of `b`.
Diff Compare(const std::string& a, int band_a, const std::string& b, int band_b, double gain) {
  const core::Dataset da = core::Dataset::Open(a).value(), db = core::Dataset::Open(b).value();
  const core::Raster<float> x = da.ReadFloat(da.full_window(), band_a, NAN);
  const core::Raster<float> y = db.ReadFloat(db.full_window(), band_b, NAN);
  Diff d;
  std::vector<double> e;
  for (size_t i = 0; i < x.size(); ++i) {
    const bool fx = std::isfinite(x.data()[i]), fy = std::isfinite(y.data()[i]);
    if (fx && fy) e.push_back(std::abs(x.data()[i] - gain * y.data()[i]));
    d.only_one += fx != fy ? 1 : 0;
  }
  d.common = static_cast<int64_t>(e.size());
  if (e.empty()) return d;
  std::sort(e.begin(), e.end());
  d.median = e[e.size() / 2];
  d.p99 = e[e.size() * 99 / 100];
  return d;
}

TEST(RunBandsCli, RgbMatchedOnItsLuminanceEqualsTheGreyRun) {
  const testing::RunScene& s = testing::Seed2();
  testing::TempDir dir;
  fs::create_directories(dir / "rgb");
  std::string rgb_images;
  for (int i = 1; i <= 4; ++i) {
    const std::string name = "img_0" + std::to_string(i) + ".tif";
    WriteRgb(s.path(name), dir / ("rgb/" + name));
    rgb_images += dir / ("rgb/" + name) + " ";
  }
  const std::string common = "--resolution 0.5 --lidar-sample " + s.path("truth_sample.tif") +
                             " --no-progress --memory-budget 1G --threads 2 --out ";
  const std::string grey = dir / "grey", rgb = dir / "rgbrun";
  const testing::CommandResult gr = testing::RunCli("run " + s.images() + common + grey);
  ASSERT_EQ(gr.exit_code, 0) << gr.out;
  const testing::CommandResult r = testing::RunCli("run " + rgb_images + common + rgb);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // The same two pairs are chosen (their sample RMSEs are close, so the order may swap; the
  // fusion of two does not depend on it). Measured: img_02-img_03 and img_02-img_04.
  auto fused_pairs = [](const std::string& out) {
    const size_t at = out.find("2 pairs fused (");
    if (at == std::string::npos) return std::set<std::string>{};
    const size_t from = at + 15, to = out.find(')', from);
    std::set<std::string> names;
    std::stringstream list(out.substr(from, to - from));
    for (std::string name; std::getline(list, name, ',');)
      names.insert(name.substr(name.find_first_not_of(' ')));
    return names;
  };
  const std::set<std::string> grey_pairs = fused_pairs(gr.out);
  EXPECT_EQ(grey_pairs.size(), 2u) << gr.out;
  EXPECT_EQ(fused_pairs(r.out), grey_pairs) << r.out;

  const Diff z = Compare(rgb + "/dsm.tif", 1, grey + "/dsm.tif", 1, 1.0);
  const evaluation::EvaluateOptions eo;
  auto acc = [&](const std::string& dsm) {
    return evaluation::Evaluate(evaluation::LoadDem(dsm).value(),
                                evaluation::LoadDem(s.path("truth_dsm.tif")).value(), eo)
        .value()
        .accuracy.all;
  };
  const evaluation::ErrorStats ag = acc(grey + "/dsm.tif"), ac = acc(rgb + "/dsm.tif");
  std::printf(
      "rgb vs grey DSM: %lld common cells, %lld valid in one only, |dz| median %.4f m, p99 "
      "%.3f m; rmse %.3f / %.3f m, nmad %.3f / %.3f m\n",
      static_cast<long long>(z.common), static_cast<long long>(z.only_one), z.median, z.p99,
      ac.rmse, ag.rmse, ac.nmad, ag.nmad);
  // The luminance is the grey value to within 0.5 DN (the UInt16 rounding of the bands), which
  // moves tie points and the registration slightly: the two DSMs are not identical but equally
  // accurate. Measured: |dz| median 0.054 m, p99 0.58 m (building edges), 4.7% of the cells valid
  // in one only (which raised cells lack a second height differs); rmse 0.956 vs 0.906 m, nmad
  // 0.290 vs 0.296 m (before the raised-cell rule and the step guard: p99 0.72 m, 3.5%, rmse
  // 1.045 vs 1.029 m; before the fill was decided on the median surface: p99 0.66 m, rmse 1.067
  // vs 1.041 m; with the fill across steps:
  // 0.056 m, 1.40 m, 2.4%, 1.160 vs 1.161 m; before run's confidence filter near steps: 0.080
  // m, 2.42 m, 1.7%, 1.467 vs 1.433 m). Margins: 0.04 m, 1 m, 1 point, 0.04 m, 0.01 m.
  EXPECT_LT(z.median, 0.094);
  EXPECT_LT(z.p99, 1.66);
  EXPECT_LT(static_cast<double>(z.only_one), 0.057 * static_cast<double>(z.common));
  EXPECT_LT(ac.rmse, ag.rmse + 0.09);
  EXPECT_NEAR(ac.nmad, ag.nmad, 0.01);

  // The orthophoto keeps the three bands: on one DSM and one geometry, band k is gain_k / gain_1
  // times band 1 up to the bands' UInt16 rounding (0.5 DN each, bilinear keeps it).
  const core::Dataset o = core::Dataset::Open(rgb + "/ortho.tif").value();
  ASSERT_EQ(o.bands(), 3);
  EXPECT_EQ(o.metadata("IMAGE_STRUCTURE")["LAYOUT"], "COG");
  for (int b = 1; b < 3; ++b) {
    const Diff d = Compare(rgb + "/ortho.tif", b + 1, rgb + "/ortho.tif", 1, kGain[b] / kGain[0]);
    std::printf("ortho band %d vs %.3f x band 1: median %.3f DN, p99 %.3f DN, max allowed %.3f\n",
                b + 1, kGain[b] / kGain[0], d.median, d.p99, 0.5 + 0.5 * kGain[b] / kGain[0]);
    EXPECT_EQ(d.only_one, 0) << b;
    EXPECT_LE(d.p99, 0.5 + 0.5 * kGain[b] / kGain[0] + 1e-3) << b;
  }
  // Against the grey run's orthophoto (printed only: its DSM differs slightly, see above).
  const Diff g = Compare(rgb + "/ortho.tif", 1, grey + "/ortho.tif", 1, kGain[0]);
  std::printf("ortho band 1 vs 1.2 x grey: median %.3f DN\n", g.median);
}

}  // namespace
}  // namespace sat2dsm

// Orthorectification: agreement with GDAL's own RPC warper on real Pleiades crops, and the
// halo-seam suite (with its negative control) through the tiling engine.
#include "stages/ortho/ortho.h"

#include <fmt/format.h>
#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "core/gdal_io.h"
#include "tests/test_support.h"
#include "tests/tiling/seam_suite.h"

namespace sat2dsm::stages::ortho {
namespace {

const std::string kPair = "pleiades-s2p/pair/";

// A DEM on the grid of `like` grown by `pad` cells on every side: `like`'s heights (holes filled
// with `fill`) or, when `flat`, `fill` everywhere (metres above the ellipsoid). The margin keeps
// GDAL's warper from failing whole chunks where its sampling of chunk edges leaves the DEM.
std::string PaddedDem(const testing::TempDir& dir, const std::string& like, int64_t pad, float fill,
                      bool flat) {
  core::Dataset ref = std::move(core::Dataset::Open(like)).value();
  const core::Raster<float> src = ref.ReadFloat(ref.full_window(), 1, fill);
  core::Raster<float> r(ref.width() + 2 * pad, ref.height() + 2 * pad, fill);
  if (!flat)
    for (int64_t y = 0; y < src.height(); ++y)
      for (int64_t x = 0; x < src.width(); ++x)
        if (std::isfinite(src(x, y))) r(x + pad, y + pad) = src(x, y);
  core::GeoTransform gt = ref.geotransform();
  gt.c[0] -= pad * gt.c[1];
  gt.c[3] -= pad * gt.c[5];
  core::GeoTiffOptions o;
  o.transform = gt;
  o.wkt = ref.projection_wkt();
  const std::string path = dir / (flat ? "flat_dem.tif" : "filled_dem.tif");
  core::WriteGeoTiff(path, r, o).ThrowIfError();
  return path;
}

// Options for the output grid of `like` (its extent, EPSG and resolution) given as an AOI.
void GridOf(const std::string& like, OrthoOptions& o) {
  core::Dataset ref = std::move(core::Dataset::Open(like)).value();
  const core::GeoTransform gt = ref.geotransform();
  double x0, y0, x1, y1;
  gt.PixelToGeo(0, 0, x0, y1);
  gt.PixelToGeo(static_cast<double>(ref.width()), static_cast<double>(ref.height()), x1, y0);
  o.aoi = std::array<double, 4>{x0, y0, x1, y1};
  o.epsg = ref.epsg();
  o.resolution = gt.PixelSizeX();
}

struct Agreement {
  int64_t compared = 0;
  int64_t only_ours = 0, only_gdal = 0;
  double mean_abs = 0, max_abs = 0, mean_dn = 0;
};

// Runs gdalwarp -rpc with the DEM and compares with our COG over the pixels both have, away from
// the image border (where GDAL's partial-kernel rules and ours may differ).
Agreement CompareWithGdalwarp(const std::string& ours, const std::string& image,
                              const std::string& dem, const testing::TempDir& dir) {
  core::Dataset o = std::move(core::Dataset::Open(ours)).value();
  const core::GeoTransform gt = o.geotransform();
  double x0, y0, x1, y1;
  gt.PixelToGeo(0, 0, x0, y1);
  gt.PixelToGeo(static_cast<double>(o.width()), static_cast<double>(o.height()), x1, y0);
  const std::string ref = dir / "gdalwarp.tif";
  const std::string cmd = fmt::format(
      "gdalwarp -q -overwrite -rpc -to RPC_DEM={} -to RPC_DEMINTERPOLATION=bilinear -t_srs "
      "EPSG:{} -te {:.6f} {:.6f} {:.6f} {:.6f} -tr {} {} -r bilinear -et 0 -ot Float32 "
      "-dstnodata nan {} {}",
      dem, o.epsg(), x0, y0, x1, y1, gt.PixelSizeX(), gt.PixelSizeY(), image, ref);
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
  core::Dataset g = std::move(core::Dataset::Open(ref)).value();
  EXPECT_EQ(g.width(), o.width());
  EXPECT_EQ(g.height(), o.height());
  const core::Raster<float> a = o.ReadFloat(o.full_window());
  const core::Raster<float> b = g.ReadFloat(g.full_window());
  // Pixels whose neighbourhood touches the image border are left out (3 output pixels).
  auto valid3 = [](const core::Raster<float>& r, int64_t x, int64_t y) {
    for (int64_t dy = -3; dy <= 3; ++dy)
      for (int64_t dx = -3; dx <= 3; ++dx) {
        const int64_t xx = x + dx, yy = y + dy;
        if (xx < 0 || yy < 0 || xx >= r.width() || yy >= r.height() || std::isnan(r(xx, yy)))
          return false;
      }
    return true;
  };
  Agreement s;
  for (int64_t y = 0; y < a.height(); ++y)
    for (int64_t x = 0; x < a.width(); ++x) {
      const bool va = !std::isnan(a(x, y)), vb = !std::isnan(b(x, y));
      s.only_ours += va && !vb;
      s.only_gdal += vb && !va;
      if (!valid3(a, x, y) || !valid3(b, x, y)) continue;
      const double d = std::fabs(static_cast<double>(a(x, y)) - b(x, y));
      s.mean_abs += d;
      s.mean_dn += b(x, y);
      s.max_abs = std::max(s.max_abs, d);
      ++s.compared;
    }
  if (s.compared) {
    s.mean_abs /= static_cast<double>(s.compared);
    s.mean_dn /= static_cast<double>(s.compared);
  }
  return s;
}

tiling::EngineOptions Quiet() {
  tiling::EngineOptions e;
  e.memory_budget = size_t{512} << 20;
  e.threads = 2;
  e.tile_size = 256;
  e.progress = false;
  return e;
}

// Orthorectifies img_01 onto the s2p DSM grid with `dem_path` (grown by 50 cells) and compares
// with gdalwarp; prints the measured agreement.
Agreement RunAndCompare(const testing::TempDir& dir, const std::string& label, bool flat) {
  const std::string image = testing::DataPath(kPair + "img_01.tif");
  const std::string like = testing::DataPath(kPair + "s2p_dsm.tif");
  OrthoOptions o;
  o.image = image;
  o.dem = PaddedDem(dir, like, 50, 2320.0f, flat);
  o.out = dir / "ortho.tif";
  GridOf(like, o);
  core::Result<tiling::RunReport> r = RunOrtho(o, Quiet());
  EXPECT_TRUE(r.ok()) << r.message();
  if (!r.ok()) return {};
  const Agreement s = CompareWithGdalwarp(o.out, image, o.dem, dir);
  std::printf(
      "%s: %lld px compared, mean |ours - gdalwarp| %.3g DN (max %.3g) on a mean of %.1f DN; "
      "valid only in ours %lld, only in gdalwarp %lld\n",
      label.c_str(), static_cast<long long>(s.compared), s.mean_abs, s.max_abs, s.mean_dn,
      static_cast<long long>(s.only_ours), static_cast<long long>(s.only_gdal));
  return s;
}

TEST(Ortho, AgreesWithGdalwarpOnTheS2pDsm) {
  SAT2DSM_REQUIRE_FILE(testing::DataPath(kPair + "img_01.tif"));
  SAT2DSM_REQUIRE_FILE(testing::DataPath(kPair + "s2p_dsm.tif"));
  testing::TempDir dir;
  const Agreement s = RunAndCompare(dir, "s2p DSM (holes filled with 2320 m)", /*flat=*/false);
  EXPECT_GT(s.compared, 500000);
  EXPECT_LT(s.mean_abs, 0.01);  // DN
  EXPECT_LT(s.max_abs, 0.5);
  EXPECT_EQ(s.only_ours + s.only_gdal, 0);
  // The report next to the output.
  std::ifstream rep(dir / "ortho.report.json");
  const nlohmann::json j = nlohmann::json::parse(rep);
  EXPECT_EQ(j["command"], "ortho");
  EXPECT_EQ(j["grid"]["width"], 721);
  EXPECT_EQ(j["grid"]["height"], 739);
  EXPECT_EQ(j["tiles"], 9);
  EXPECT_EQ(j["memory"]["budget_bytes"], size_t{512} << 20);
}

TEST(Ortho, AgreesWithGdalwarpOnAFlatDem) {
  SAT2DSM_REQUIRE_FILE(testing::DataPath(kPair + "img_01.tif"));
  SAT2DSM_REQUIRE_FILE(testing::DataPath(kPair + "s2p_dsm.tif"));
  testing::TempDir dir;
  const Agreement s = RunAndCompare(dir, "flat DEM 2320 m", /*flat=*/true);
  EXPECT_GT(s.compared, 500000);
  EXPECT_LT(s.mean_abs, 0.01);  // DN
  EXPECT_LT(s.max_abs, 0.5);
  EXPECT_EQ(s.only_ours + s.only_gdal, 0);
}

// The seam suite through the real stage: same setup, run into memory.
testing::SeamRunner OrthoRunner(const OrthoOptions& o) {
  return [o](const tiling::EngineOptions& e, const auto& sink) -> core::Result<tiling::RunReport> {
    core::Result<OrthoSetup> setup = PrepareOrtho(o, e);
    if (!setup.ok()) return setup.status();
    tiling::Pipeline p;
    p.branches = {setup->stage.get()};
    return setup->engine->Run(p, setup->grid, sink);
  };
}

TEST(OrthoSeams, TiledEqualsOneTileBitForBit) {
  const std::string image = testing::DataPath(kPair + "img_01.tif");
  const std::string dem = testing::DataPath(kPair + "s2p_dsm.tif");
  SAT2DSM_REQUIRE_FILE(image);
  OrthoOptions o;
  o.image = image;
  o.dem = dem;
  o.out = "unused.tif";
  const auto results = testing::RunSeamSuite(OrthoRunner(o), core::Window{0, 0, 721, 739}, Quiet());
  testing::ExpectSeamless(results);
}

TEST(OrthoSeams, NegativeControlZeroHaloFails) {
  const std::string image = testing::DataPath(kPair + "img_01.tif");
  SAT2DSM_REQUIRE_FILE(image);
  testing::TempDir dir;
  OrthoOptions o;
  o.image = image;
  // Flat: the projected tile corners are the extremes of the footprint, so dropping the kernel
  // halo must starve the bilinear kernel along tile edges.
  o.dem = PaddedDem(dir, testing::DataPath(kPair + "s2p_dsm.tif"), 0, 2320.0f, /*flat=*/true);
  o.out = "unused.tif";
  tiling::EngineOptions e = Quiet();
  testing::ExpectSeamless(testing::RunSeamSuite(OrthoRunner(o), core::Window{0, 0, 721, 739}, e));
  e.drop_halo = true;
  const auto results = testing::RunSeamSuite(OrthoRunner(o), core::Window{0, 0, 721, 739}, e);
  EXPECT_EQ(testing::CountDiffering(results), 12);
}

TEST(Ortho, ClearErrors) {
  OrthoOptions o;
  o.image = "a.tif";
  o.dem = "dem.tif";
  o.out = "o.tif";
  o.aoi = std::array<double, 4>{0, 0, 1, 1};
  EXPECT_EQ(o.Validate().message(),
            "--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32740)");
  o.aoi.reset();
  EXPECT_EQ(RunOrtho(o, Quiet()).message(), "a.tif: no such file (check the path)");
  EXPECT_EQ(ParseResampling("cubic").message(), "--resampling 'cubic': use bilinear or nearest");
}

}  // namespace
}  // namespace sat2dsm::stages::ortho

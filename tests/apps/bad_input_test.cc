// Bad input through the CLI: every case exits non-zero with an error line that says what, which
// file or option, and what to do, and leaves no output that looks finished (issue 17). Inputs are
// made here from the tiny simulated scene (tests/apps/tiny_scene.h) with GDAL.
#include <gdal_priv.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/gdal_io.h"
#include "core/rpc_io.h"
#include "tests/apps/tiny_scene.h"
#include "tests/test_support.h"
#include "tiling/footprint.h"
#include "tiling/tile_grid.h"

namespace sat2dsm {
namespace {

namespace fs = std::filesystem;

// The 100 m x 100 m AOI of the dsm CLI tests (UTM 11N), 200 x 200 cells at 0.5 m.
constexpr double kX0 = 361950, kY0 = 3796350, kX1 = 362050, kY1 = 3796450, kRes = 0.5;
const std::string kAoi =
    " --aoi-utm 361950 3796350 362050 3796450 --epsg 32611 --resolution 0.5 --no-progress";

std::string ReadText(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

void WriteText(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

// The value `f(col, row, v)` gives each pixel of band 1 of `src` (v its value) written to `dst`
// as `bands` copies in `type`, with the RPC of `src` in the TIFF tags, NBITS `nbits` (0: none) and
// `nodata` when given.
using PixelFn = std::function<double(int64_t col, int64_t row, double v)>;
void WriteLike(const std::string& src, const std::string& dst, const PixelFn& f, int bands = 1,
               GDALDataType type = GDT_UInt16, int nbits = 11,
               std::optional<double> nodata = std::nullopt) {
  core::Dataset s = std::move(core::Dataset::Open(src)).value();
  const core::Raster<float> in = s.ReadFloat(s.full_window());
  CPLStringList co;
  if (nbits > 0) co.SetNameValue("NBITS", std::to_string(nbits).c_str());
  GDALDataset* d = GetGDALDriverManager()->GetDriverByName("GTiff")->Create(
      dst.c_str(), static_cast<int>(s.width()), static_cast<int>(s.height()), bands, type,
      co.List());
  ASSERT_NE(d, nullptr) << dst;
  d->SetMetadata(s.get()->GetMetadata("RPC"), "RPC");
  std::vector<double> px(static_cast<size_t>(in.size()));
  for (int64_t y = 0; y < in.height(); ++y)
    for (int64_t x = 0; x < in.width(); ++x)
      px[static_cast<size_t>(y * in.width() + x)] = f(x, y, in(x, y));
  for (int b = 1; b <= bands; ++b) {
    if (nodata) d->GetRasterBand(b)->SetNoDataValue(*nodata);
    ASSERT_EQ(d->GetRasterBand(b)->RasterIO(
                  GF_Write, 0, 0, static_cast<int>(in.width()), static_cast<int>(in.height()),
                  px.data(), static_cast<int>(in.width()), static_cast<int>(in.height()),
                  GDT_Float64, 0, 0, nullptr),
              CE_None);
  }
  GDALClose(d);
}

// An orientation folder holding img_02's true RPC and img_03's RPB text after `edit`.
std::string OrientationWith(const testing::TempDir& dir, const std::string& name,
                            const std::function<std::string(std::string)>& edit) {
  const testing::TinyScene& s = testing::Tiny();
  const std::string d = dir / name;
  fs::create_directories(d);
  fs::copy_file(s.orientation() + "/img_02.RPB", d + "/img_02.RPB");
  WriteText(d + "/img_03.RPB", edit(ReadText(s.orientation() + "/img_03.RPB")));
  return d;
}

// Replaces the `index`-th (0-based) value of the RPB list `key` = ( ... ) with `value`.
std::string SetRpbValue(std::string rpb, const std::string& key, int index,
                        const std::string& value) {
  size_t at = rpb.find(key + " = (");
  EXPECT_NE(at, std::string::npos) << key;
  for (int i = 0; i <= index; ++i) at = rpb.find('\n', at) + 1;
  while (rpb[at] == '\t' || rpb[at] == ' ') ++at;
  const size_t end = rpb.find_first_of(",)", at);
  return rpb.replace(at, end - at, value);
}

TEST(BadInput, FileThatIsNotARaster) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string notes = d / "notes.tif";
  WriteText(notes, "not a raster\n");
  const std::string msg = notes +
                          ": cannot open as a raster (not a raster format GDAL can read); give a "
                          "GeoTIFF or another image GDAL reads (check it with gdalinfo)";
  const std::string out = d / "out/x.tif";
  fs::create_directories(d / "out");
  testing::ExpectCliError("info " + notes, msg);
  testing::ExpectCliError("dsm " + notes + " " + s.img(3) + " --out " + out + kAoi, msg);
  testing::ExpectCliError("ortho " + notes + " --dem " + s.truth() + " --out " + out, msg);
  testing::ExpectCliError("fuse " + notes + " " + s.truth() + " --out " + out, msg);
  testing::ExpectCliError("eval " + notes + " " + s.truth() + " --json " + (d / "out/e.json"), msg);
  testing::ExpectCliError("orient " + notes + " " + s.img(3) + " --out " + (d / "out/or"), msg);
  testing::ExpectNoOutput(out);
  EXPECT_FALSE(fs::exists(d / "out/e.json"));
  EXPECT_FALSE(fs::exists(d / "out/or"));
}

// A tiled GeoTIFF cut at 60% of its bytes: GDAL opens it (the header is intact) and fails on the
// first tile past the cut.
TEST(BadInput, GeoTiffTruncatedInItsTiles) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string full = d / "full.tif", cut = d / "cut.tif";
  {
    core::InitGdal();
    GDALDataset* src = static_cast<GDALDataset*>(GDALOpen(s.img(3).c_str(), GA_ReadOnly));
    ASSERT_NE(src, nullptr);
    CPLStringList co;
    co.SetNameValue("TILED", "YES");
    co.SetNameValue("BLOCKXSIZE", "64");
    co.SetNameValue("BLOCKYSIZE", "64");
    co.SetNameValue("COMPRESS", "DEFLATE");
    GDALDataset* dst = GetGDALDriverManager()->GetDriverByName("GTiff")->CreateCopy(
        full.c_str(), src, FALSE, co.List(), nullptr, nullptr);
    ASSERT_NE(dst, nullptr);
    GDALClose(dst);
    GDALClose(src);
  }
  const std::string bytes = ReadText(full);
  WriteText(cut, bytes.substr(0, bytes.size() * 6 / 10));
  ASSERT_TRUE(core::Dataset::Open(cut).ok());  // opens: the failure comes on read
  const std::string read_failed = cut + ": read failed (";
  const std::string advice =
      "); the file is truncated or corrupt: check it with gdalinfo -checksum and copy it again";
  const std::string out = d / "x.tif";
  testing::CommandResult r =
      testing::ExpectCliError("dsm " + s.img(2) + " " + cut + " --out " + out + kAoi, read_failed);
  EXPECT_NE(r.out.find(advice), std::string::npos) << r.out;
  testing::ExpectNoOutput(out);
  r = testing::ExpectCliError(
      "ortho " + cut + " --dem " + s.truth() + " --out " + out + " --no-progress",
      "tile 0 [0,0 200x200] in stage ortho: " + read_failed);
  EXPECT_NE(r.out.find(advice), std::string::npos) << r.out;
  testing::ExpectNoOutput(out);
}

TEST(BadInput, ImageWithoutAnRpc) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string plain = d / "plain.tif";
  ASSERT_TRUE(
      core::WriteGeoTiff(plain, core::Raster<float>(core::Window{0, 0, 64, 64}, 1.0f), {}).ok());
  const std::string msg = plain +
                          ": no RPC found (looked for GeoTIFF RPC tags, .RPB, _RPC.TXT, "
                          "DigitalGlobe .XML and RPC_*.XML sidecars, NITF RPC00B and DIMAP "
                          "metadata); give an image with an RPC or its RPC file";
  const std::string out = d / "x.tif";
  testing::ExpectCliError("dsm " + s.img(2) + " " + plain + " --out " + out + kAoi, msg);
  testing::ExpectCliError("ortho " + plain + " --dem " + s.truth() + " --out " + out, msg);
  testing::ExpectCliError("orient " + s.img(2) + " " + plain + " --out " + (d / "or"),
                          "orient: " + msg);
  testing::ExpectNoOutput(out);
  EXPECT_FALSE(fs::exists(d / "or"));
}

// One image where a pair or more is needed.
TEST(BadInput, OneImage) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  testing::ExpectCliError("orient " + s.img(2) + " --out " + (d / "or"),
                          "orient: needs at least 2 images, got 1; give two or more images of the "
                          "same area");
  EXPECT_FALSE(fs::exists(d / "or"));
  testing::ExpectCliError("fuse " + s.truth() + " --out " + (d / "f.tif"),
                          "fuse: give at least 2 input DSMs (got 1)");
  testing::ExpectNoOutput(d / "f.tif");
  // dsm takes exactly two: a usage error (exit 2) from the argument parser.
  const testing::CommandResult r = testing::RunCli("dsm " + s.img(2) + " --out " + (d / "x.tif"));
  EXPECT_EQ(r.exit_code, 2) << r.out;
  EXPECT_NE(r.out.find("img2 is required"), std::string::npos) << r.out;
}

// NaN in LINE_NUM_COEFF, an all-zero LINE_DEN_COEFF, a zero scale: refused when the RPC is
// loaded, naming the file and the coefficient.
TEST(BadInput, RpcWithNanOrAbsurdCoefficients) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string corrupt = ": the RPC is corrupt; use the image provider's RPC file";
  const std::string nan = OrientationWith(
      d, "nan", [](std::string t) { return SetRpbValue(t, "lineNumCoef", 2, "nan"); });
  const std::string zero = OrientationWith(d, "zero", [](std::string t) {
    for (int i = 0; i < 20; ++i) t = SetRpbValue(t, "lineDenCoef", i, "0");
    return t;
  });
  const std::string scale = OrientationWith(d, "scale", [](std::string t) {
    const size_t at = t.find("heightScale = ");
    return t.replace(at, t.find(';', at) - at, "heightScale = 0");
  });
  const std::string out = d / "x.tif";
  const std::string pair = "dsm " + s.img(2) + " " + s.img(3) + " --out " + out + kAoi;
  testing::ExpectCliError(
      pair + " --orientation " + nan,
      nan + "/img_03.RPB: RPC LINE_NUM_COEFF coefficient 3 of 20 is nan" + corrupt);
  testing::ExpectCliError(pair + " --orientation " + zero,
                          zero +
                              "/img_03.RPB: RPC LINE_DEN_COEFF is all zero (every projection "
                              "divides by zero)" +
                              corrupt);
  testing::ExpectCliError(pair + " --orientation " + scale,
                          scale + "/img_03.RPB: RPC HEIGHT_SCALE is missing, zero or not finite");
  testing::ExpectCliError(
      "ortho " + s.img(3) + " --orientation " + nan + " --dem " + s.truth() + " --out " + out,
      nan + "/img_03.RPB: RPC LINE_NUM_COEFF coefficient 3 of 20 is nan");
  testing::ExpectNoOutput(out);
}

// Decision (README, Reliability): a --height-range outside either RPC's validity (height offset
// +- scale, [297, 376] m here) is an error; one reaching beyond it is a warning.
TEST(BadInput, HeightRangeOutsideTheRpcValidity) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string out = d / "x.tif";
  const std::string pair = "dsm " + s.img(2) + " " + s.img(3) + " --orientation " +
                           s.orientation() + " --out " + out + kAoi;
  testing::ExpectCliError(pair + " --height-range 5000 6000",
                          "--height-range 5000 6000: outside the heights where the RPC of img_02 "
                          "is valid ([297, 376] m, height offset +- scale; heights are above the "
                          "WGS84 ellipsoid); give a range that overlaps it, or drop "
                          "--height-range");
  testing::ExpectNoOutput(out);
  const testing::CommandResult r = testing::RunCli(pair + " --height-range 290 380");
  EXPECT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("--height-range 290 380 extends beyond the heights where the RPC of img_02 "
                       "is valid ([297, 376] m): heights there are extrapolated"),
            std::string::npos)
      << r.out;
}

TEST(BadInput, ImagesThatDoNotOverlapAndAnAoiOutside) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  // img_03's RPC moved 0.05 degrees (4.6 km) east: a valid RPC of another place.
  const std::string far = d / "far";
  fs::create_directories(far);
  fs::copy_file(s.orientation() + "/img_02.RPB", far + "/img_02.RPB");
  core::RpcCoefficients moved = s.plan.views[2].rpc_true;
  moved.lon_off += 0.05;
  ASSERT_TRUE(core::WriteRpb(far + "/img_03.RPB", moved).ok());
  const std::string out = d / "x.tif";
  testing::ExpectCliError("dsm " + s.img(2) + " " + s.img(3) + " --orientation " + far + " --out " +
                              out + " --no-progress",
                          "pair img_02 / img_03: the images do not overlap on the ground");
  const testing::CommandResult r = testing::RunCli("dsm " + s.img(2) + " " + s.img(3) +
                                                   " --orientation " + far + " --out " + out);
  EXPECT_NE(r.out.find("EPSG:32611); choose two images of the same area"), std::string::npos)
      << r.out;
  const std::string pair = "dsm " + s.img(2) + " " + s.img(3) + " --orientation " +
                           s.orientation() + " --out " + out + " --no-progress";
  testing::CommandResult a = testing::ExpectCliError(
      pair + " --aoi-utm 100000 100000 100100 100100 --epsg 32611",
      "--aoi-utm 100000 100000 100100 100100 (EPSG:32611) lies outside the pair's common "
      "footprint");
  EXPECT_NE(a.out.find("; give an AOI that overlaps it, or drop --aoi-utm for all of it"),
            std::string::npos)
      << a.out;
  testing::ExpectCliError("ortho " + s.img(3) + " --dem " + s.truth() + " --out " + out +
                              " --aoi-utm 100000 100000 100100 100100 --epsg 32611 "
                              "--resolution 0.5 --no-progress",
                          "--aoi-utm 100000 100000 100100 100100 (EPSG:32611) lies outside the "
                          "image " +
                              s.img(3) +
                              " (no output pixel projects into it through its RPC at the DEM's "
                              "heights); give an area the image covers");
  testing::ExpectNoOutput(out);
}

// Decision (README): the pair is stretched with one grey mapping, so mixed sample types (bit
// depths) are refused; a different band count is fine (--band picks the band of each image): a
// 3-band copy of img_03 gives the very same DSM.
TEST(BadInput, MixedSampleTypeIsRefusedMixedBandCountIsFine) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string byte = d / "img_03.tif";
  WriteLike(
      s.img(3), byte, [](int64_t, int64_t, double v) { return std::floor(v / 8); }, 1, GDT_Byte, 0);
  const std::string out = d / "x.tif";
  testing::ExpectCliError(
      "dsm " + s.img(2) + " " + byte + " --orientation " + s.orientation() + " --out " + out + kAoi,
      s.img(2) + " has 11-bit UInt16 samples but " + byte +
          " has 8-bit Byte: dsm stretches the pair with one grey mapping, so "
          "both need the same sample type; convert one (e.g. gdal_translate "
          "-ot UInt16 -scale)");
  testing::ExpectNoOutput(out);

  testing::TempDir d3;
  const std::string rgb = d3 / "img_03.tif";
  WriteLike(
      s.img(3), rgb, [](int64_t, int64_t, double v) { return v; }, 3);
  const std::string one = d / "one.tif", three = d3 / "three.tif";
  const std::string args = " --orientation " + s.orientation() + kAoi;
  ASSERT_EQ(testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --out " + one + args).exit_code,
            0);
  const testing::CommandResult r =
      testing::RunCli("dsm " + s.img(2) + " " + rgb + " --out " + three + args);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const core::Dataset a = std::move(core::Dataset::Open(one)).value();
  const core::Dataset b = std::move(core::Dataset::Open(three)).value();
  const core::Raster<float> ra = a.ReadFloat(a.full_window()), rb = b.ReadFloat(b.full_window());
  ASSERT_EQ(ra.size(), rb.size());
  int64_t differ = 0;
  for (size_t i = 0; i < ra.size(); ++i) {
    const float x = ra.data()[i], y = rb.data()[i];
    differ += (std::isnan(x) != std::isnan(y) || (!std::isnan(x) && x != y)) ? 1 : 0;
  }
  EXPECT_EQ(differ, 0);
}

// The image window (GDAL pixels) where `camera` sees the UTM 11N rectangle [x0, x1] x [y0, y1] of
// the scene's true surface (`truth`, its DSM), grown by 2 pixels.
core::Window SeenWindow(const core::RpcCamera& camera, const core::Dataset& truth, double x0,
                        double y0, double x1, double y1) {
  const tiling::CrsTransform to_lonlat(truth.projection_wkt());
  const core::GeoTransform gt = truth.geotransform();
  const core::Raster<float> h = truth.ReadFloat(truth.full_window());
  std::vector<double> col, row;
  for (double gy = y0; gy <= y1; gy += 0.5)
    for (double gx = x0; gx <= x1; gx += 0.5) {
      const int64_t c = static_cast<int64_t>((gx - gt.c[0]) / gt.c[1]);
      const int64_t r = static_cast<int64_t>((gy - gt.c[3]) / gt.c[5]);
      if (c < 0 || r < 0 || c >= h.width() || r >= h.height()) continue;
      double x = gx, y = gy;
      to_lonlat.Transform(1, &x, &y);
      const Eigen::Vector2d p = camera.Project(x, y, h(c, r));
      col.push_back(p.x());
      row.push_back(p.y());
    }
  return tiling::BoundingWindow(col, row).Expanded(2);
}

// Regions of the pair where nothing can be matched: nodata, saturated (2047) and flat (700) in
// both images over the same 24 m squares of the AOI; a fourth square is left as it is (control).
// No crash, no height where nothing matches, the rest of the DSM as usual.
TEST(BadInput, NodataSaturatedAndTexturelessRegions) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  struct Region {
    const char* what;
    double x0, y0;  // lower-left corner, UTM 11N metres; 24 m squares
    double value;   // written into both images (< 0: left as it is)
  };
  const Region regions[] = {{"nodata", 361960, 3796420, 0},
                            {"saturated", 362016, 3796420, 2047},
                            {"textureless", 361960, 3796364, 700},
                            {"control", 362016, 3796364, -1}};
  constexpr double kSide = 24;
  const core::Dataset truth = std::move(core::Dataset::Open(s.truth())).value();
  for (const int view : {2, 3}) {
    const core::RpcCamera cam =
        core::LoadRpcCamera(s.orientation() + "/img_0" + std::to_string(view) + ".RPB").value();
    std::vector<core::Window> windows;
    for (const Region& g : regions)
      windows.push_back(SeenWindow(cam, truth, g.x0, g.y0, g.x0 + kSide, g.y0 + kSide));
    WriteLike(
        s.img(view), d / ("img_0" + std::to_string(view) + ".tif"),
        [&](int64_t x, int64_t y, double v) {
          for (size_t k = 0; k < windows.size(); ++k)
            if (regions[k].value >= 0 && windows[k].Contains(x, y)) return regions[k].value;
          return std::max(v, 1.0);  // 0 is the nodata value
        },
        1, GDT_UInt16, 11, 0.0);
  }
  // The DSM of the altered pair and, as the reference, of the pair as it is.
  const std::string out = d / "x.tif", as_is = d / "as_is.tif";
  const std::string args = " --orientation " + s.orientation() + kAoi;
  testing::CommandResult r = testing::RunCli("dsm " + (d / "img_02.tif") + " " +
                                             (d / "img_03.tif") + " --out " + out + args);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  r = testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --out " + as_is + args);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  // Share of cells with a height inside a square, 3 m (6 cells) away from its edges: the matcher's
  // windows and the hole fill reach that far from the textured surroundings.
  auto valid_fraction = [&](const std::string& path, const Region& g) {
    const core::Dataset dsm = std::move(core::Dataset::Open(path)).value();
    const core::Raster<float> h = dsm.ReadFloat(dsm.full_window());
    const int64_t c0 = static_cast<int64_t>((g.x0 + 3 - kX0) / kRes);
    const int64_t c1 = static_cast<int64_t>((g.x0 + kSide - 3 - kX0) / kRes);
    const int64_t r0 = static_cast<int64_t>((kY1 - (g.y0 + kSide - 3)) / kRes);
    const int64_t r1 = static_cast<int64_t>((kY1 - (g.y0 + 3)) / kRes);
    int64_t valid = 0, n = 0;
    for (int64_t y = r0; y < r1; ++y)
      for (int64_t x = c0; x < c1; ++x, ++n) valid += std::isfinite(h(x, y)) ? 1 : 0;
    return static_cast<double>(valid) / static_cast<double>(n);
  };
  for (const Region& g : regions) {
    const double altered = valid_fraction(out, g), before = valid_fraction(as_is, g);
    std::printf("[measured] %s square: %.3f of its cells hold a height (%.3f as it is)\n", g.what,
                altered, before);
    EXPECT_GT(before, 0.5) << g.what;  // the squares are matched when left as they are
    if (g.value < 0) {
      EXPECT_NEAR(altered, before, 0.05) << g.what;
    } else {
      EXPECT_LT(altered, 0.02) << g.what;
    }
  }
}

// The output folder cannot be written: its parent is a regular file (works as root, where a
// read-only folder would not stop anything).
TEST(BadInput, OutputFolderThatCannotBeWritten) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string file = d / "file";
  WriteText(file, "x");
  const std::string engine = "; check that the folder exists and is writable";
  for (const std::string& cmd :
       {"dsm " + s.img(2) + " " + s.img(3) + " --orientation " + s.orientation() + kAoi,
        "ortho " + s.img(3) + " --dem " + s.truth() + " --no-progress",
        "fuse " + s.truth() + " " + s.truth() + " --no-progress"}) {
    const std::string out = file + "/x.tif";
    testing::ExpectCliError(cmd + " --out " + out,
                            out + ": cannot create the output (Attempt to create new tiff file `" +
                                out + ".partial.tif' failed: Not a directory)" + engine);
  }
  testing::ExpectCliError("eval " + s.truth() + " " + s.truth() + " --json " + file + "/e.json",
                          file +
                              "/e.json: cannot create the file (Not a directory); check that the "
                              "folder exists, is writable and has free space");
  testing::ExpectCliError("orient " + s.img(2) + " " + s.img(3) + " --out " + file + "/or",
                          "orient: --out " + file +
                              "/or: cannot create the folder (Not a directory); give a folder "
                              "that can be created and written");
  testing::ExpectCliError("simulate --preset tiny --out " + file + "/sim",
                          "simulate: cannot create --out folder " + file +
                              "/sim: Not a directory; give a folder that can be created and "
                              "written");
}

// A full disk, as a file size limit (ulimit -f): the write fails with EFBIG (SIGXFSZ is ignored),
// the error names the file, and the partial files are removed.
TEST(BadInput, FullDisk) {
  const testing::TinyScene& s = testing::Tiny();
  testing::TempDir d;
  const std::string out = d / "x.tif";
  // 32 KiB: less than the DSM (about 100 KiB), more than anything read.
  testing::CommandResult r =
      testing::RunCli("dsm " + s.img(2) + " " + s.img(3) + " --orientation " + s.orientation() +
                          " --out " + out + kAoi,
                      "", 32);
  testing::ExpectCliError(r, out + ": write failed (");
  EXPECT_NE(r.out.find("); check that the disk has free space"), std::string::npos) << r.out;
  testing::ExpectNoOutput(out);
  // 1 KiB: less than the JSON report and than an .RPB.
  const std::string json = d / "e.json";
  testing::ExpectCliError(
      testing::RunCli("eval " + s.truth() + " " + s.truth() + " --json " + json, "", 1),
      json +
          ": cannot write (File too large); check that the folder exists, is writable and has "
          "free space");
  testing::ExpectNoOutput(json);
  const std::string dir = d / "or";
  testing::ExpectCliError(
      testing::RunCli("orient " + s.img(2) + " " + s.img(3) + " --out " + dir, "", 1),
      dir + "/img_02.RPB: cannot write (File too large)");
  EXPECT_FALSE(fs::exists(dir + "/orientation.json"));
  for (const auto& e : fs::directory_iterator(dir))
    EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos) << e.path();
}

}  // namespace
}  // namespace sat2dsm

// The report's pieces with numbers: Figure 5's points at their pixel coordinates, the histogram of
// a planted error raster, decimated reads, the PNG/base64 encoding, and a whole report.html of a
// synthetic run whose planted blunders show up in its histogram.
#include "stages/report/report.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <regex>

#include "core/gdal_io.h"
#include "stages/evaluation/render.h"
#include "stages/report/preview.h"
#include "tests/test_support.h"

namespace sat2dsm::stages::report {
namespace {

std::vector<std::string> Polylines(const std::string& svg) {
  std::vector<std::string> out;
  const std::regex re("<polyline class=\"series\" data-series=\"[^\"]*\" points=\"([^\"]*)\"");
  for (std::sregex_iterator it(svg.begin(), svg.end(), re), end; it != end; ++it)
    out.push_back((*it)[1]);
  return out;
}

StudyRow MakeRow(int k, const std::string& fusion, const std::string& selection, double rmse) {
  StudyRow r;
  r.k = k, r.fusion = fusion, r.selection = selection, r.rmse = rmse;
  return r;
}

TEST(Figure5Svg, PointsLandAtTheirPixelCoordinates) {
  // Frame 640 x 360, margins left 64, right 170, top 40, bottom 52: the plot is 406 x 268 px.
  // K 1..3 spans x 64..470; RMSE max 2.0 gives the axis 0..2 m (ticks of 0.5), so y = 40 + (1 -
  // rmse / 2) * 268.
  std::vector<StudyRow> rows = {MakeRow(1, "median", "", 2.0), MakeRow(2, "median", "", 1.6),
                                MakeRow(3, "median", "", 1.4)};
  const std::string svg = Figure5Svg(rows, "Figure 5");
  const std::vector<std::string> lines = Polylines(svg);
  ASSERT_EQ(lines.size(), 1u) << svg;
  EXPECT_EQ(lines[0], "64.0,40.0 267.0,93.6 470.0,120.4");
  EXPECT_NE(svg.find(">RMSE (m)</text>"), std::string::npos);
  EXPECT_NE(svg.find(">K (images fused)</text>"), std::string::npos);
  EXPECT_NE(svg.find(">2.0</text>"), std::string::npos);  // the top tick

  // A second series (rows out of order) gets its own line, sorted by K, on the same axes.
  rows.push_back(MakeRow(3, "adaptive", "learned", 1.0));
  rows.push_back(MakeRow(1, "adaptive", "learned", 1.5));
  const std::vector<std::string> two = Polylines(Figure5Svg(rows, "two"));
  ASSERT_EQ(two.size(), 2u);
  EXPECT_EQ(two[0], lines[0]);
  EXPECT_EQ(two[1], "64.0,107.0 470.0,174.0");
}

TEST(NiceAxis, StepsOfOneTwoFive) {
  // The smallest 1/2/5 step of at least (hi - lo) / ticks: 2.7 / 5 = 0.54 -> 1.
  const Axis a = NiceAxis(0, 2.7);
  EXPECT_DOUBLE_EQ(a.step, 1);
  EXPECT_DOUBLE_EQ(a.hi, 3.0);
  const Axis b = NiceAxis(0, 1234);
  EXPECT_DOUBLE_EQ(b.step, 500);
  EXPECT_DOUBLE_EQ(b.hi, 1500);
  const Axis c = NiceAxis(-5, 5, 10);
  EXPECT_DOUBLE_EQ(c.step, 1);
  EXPECT_DOUBLE_EQ(c.lo, -5);
}

TEST(ErrorHistogram, CountsOfAPlantedErrorRaster) {
  // 100 cells: 50 at +0.1 m, 20 at -1.3 m, 10 at exactly +5 m (the last bin), 5 at +7 m, 5 at
  // -6 m and 10 without a value. Bins of 0.25 m from -5 m: +0.1 -> bin 20, -1.3 -> bin 14.
  core::Raster<float> e(10, 10, NAN);
  float* v = e.data();
  int i = 0;
  for (; i < 50; ++i) v[i] = 0.1f;
  for (; i < 70; ++i) v[i] = -1.3f;
  for (; i < 80; ++i) v[i] = 5.0f;
  for (; i < 85; ++i) v[i] = 7.0f;
  for (; i < 90; ++i) v[i] = -6.0f;
  const Histogram h = ErrorHistogram(e, 5, 0.25);
  ASSERT_EQ(h.counts.size(), 40u);
  EXPECT_EQ(h.counts[20], 50);
  EXPECT_EQ(h.counts[14], 20);
  EXPECT_EQ(h.counts[39], 10);
  EXPECT_EQ(h.above, 5);
  EXPECT_EQ(h.below, 5);
  EXPECT_EQ(h.total(), 90);
  int64_t others = 0;
  for (size_t b = 0; b < h.counts.size(); ++b)
    if (b != 14 && b != 20 && b != 39) others += h.counts[b];
  EXPECT_EQ(others, 0);
  // The SVG's bars carry the counts: 40 bars of 552 / 40 = 13.8 px, bin 20 from x = 64 + 20 *
  // 13.8; the tallest (50) fills the 0..50 axis: 268 px high.
  const std::string svg = HistogramSvg(h);
  EXPECT_NE(svg.find("data-count=\"50\" x=\"340.0\" y=\"40.0\" width=\"13.8\" height=\"268.0\""),
            std::string::npos)
      << svg;
  EXPECT_NE(svg.find("90 cells; 5 below -5 m, 5 above +5 m"), std::string::npos);
}

TEST(ReadPreview, DecimatesByAWholeFactorAndKeepsTheExtent) {
  testing::TempDir dir;
  // 2500 x 1000 cells of 0.5 m, z = column index, nodata -9999 in rows 0-2.
  core::Raster<float> z(2500, 1000);
  for (int64_t r = 0; r < z.height(); ++r)
    for (int64_t c = 0; c < z.width(); ++c) z(c, r) = r < 3 ? -9999.0f : static_cast<float>(c);
  core::GeoTiffOptions go;
  go.transform = core::GeoTransform::NorthUp(500000, 4000000, 0.5);
  go.nodata = -9999;
  go.wkt = "EPSG:32611";
  ASSERT_TRUE(core::WriteGeoTiff(dir / "z.tif", z, go).ok());
  const Preview p = ReadPreview(dir / "z.tif", 1200).value();
  // ceil(2500 / 1200) = 3: 833 x 333 cells of 1.5 m from the same corner.
  EXPECT_EQ(p.factor, 3);
  EXPECT_EQ(p.grid.width(), 833);
  EXPECT_EQ(p.grid.height(), 333);
  EXPECT_EQ(p.full_width, 2500);
  EXPECT_DOUBLE_EQ(p.grid.transform.c[0], 500000);
  EXPECT_DOUBLE_EQ(p.grid.transform.c[1], 1.5);
  EXPECT_DOUBLE_EQ(p.grid.transform.c[5], -1.5);
  EXPECT_TRUE(std::isnan(p.grid.z(10, 0)));  // rows 0-2 of the file: nodata
  // Nearest neighbour: preview cell c holds a full-resolution cell inside its 3 x 3 block.
  for (const int64_t c : {0, 1, 400, 832}) {
    EXPECT_GE(p.grid.z(c, 5), 3 * c);
    EXPECT_LE(p.grid.z(c, 5), 3 * c + 2);
  }
}

TEST(Encoding, Base64AndPngRoundTrip) {
  EXPECT_EQ(Base64("Man"), "TWFu");
  EXPECT_EQ(Base64("Ma"), "TWE=");
  EXPECT_EQ(Base64("M"), "TQ==");
  EXPECT_EQ(Base64(""), "");
  // A 3 x 2 RGB picture through the PNG encoder, decoded back by GDAL.
  const std::vector<uint8_t> rgb = {255, 0,  0,  0,  255, 0,  0,  0,  255,
                                    10,  20, 30, 40, 50,  60, 70, 80, 90};
  const std::string png = evaluation::EncodePng(3, 2, 3, rgb).value();
  EXPECT_EQ(png.substr(1, 3), "PNG");
  testing::TempDir dir;
  {
    std::ofstream f(dir / "p.png", std::ios::binary);
    f << png;
  }
  const core::Dataset d = core::Dataset::Open(dir / "p.png").value();
  ASSERT_EQ(d.bands(), 3);
  EXPECT_EQ(d.ReadFloat(d.full_window(), 1)(0, 0), 255);
  EXPECT_EQ(d.ReadFloat(d.full_window(), 2)(1, 1), 50);
  EXPECT_EQ(d.ReadFloat(d.full_window(), 3)(2, 1), 90);
  EXPECT_FALSE(evaluation::EncodePng(3, 2, 3, {1, 2, 3}).ok());  // wrong size
  EXPECT_EQ(PngDataUri("M"), "data:image/png;base64,TQ==");
}

TEST(CountRgb, LighterForFewerPairs) {
  EXPECT_EQ(CountColour(1, 3), "#c6dbef");  // the light end
  EXPECT_EQ(CountColour(2, 3), "#6786ad");  // halfway: (198 + 8) / 2 = 103, 133.5 -> 134, 173
  EXPECT_EQ(CountColour(3, 3), "#08306b");  // the dark end
  core::Raster<float> c(3, 1);
  c(0, 0) = NAN, c(1, 0) = 0, c(2, 0) = 3;
  const std::vector<uint8_t> rgb = CountRgb(c, 3);
  EXPECT_EQ(std::vector<uint8_t>(rgb.begin(), rgb.begin() + 3), (std::vector<uint8_t>{0, 0, 0}));
  EXPECT_EQ(rgb[3], 150);
  EXPECT_EQ(rgb[6], 0x08);
}

// A synthetic run: a smooth surface as the truth, the DSM equal to it but for a 10 x 10 block
// 8 m too high (a blunder beyond the alignment's 6 m threshold), a count map and an orthophoto.
TEST(WriteRunReportHtml, PlantedBlundersInTheHistogramAndEverythingEmbedded) {
  testing::TempDir dir;
  const int64_t n = 120;
  core::Raster<float> truth(n, n), dsm(n, n), count(n, n), ortho(n, n);
  for (int64_t r = 0; r < n; ++r)
    for (int64_t c = 0; c < n; ++c) {
      truth(c, r) = static_cast<float>(300 + 0.05 * c + 3 * std::sin(c / 7.0) * std::cos(r / 5.0));
      const bool blunder = c >= 50 && c < 60 && r >= 50 && r < 60;
      dsm(c, r) = truth(c, r) + (blunder ? 8.0f : 0.0f);
      count(c, r) = static_cast<float>((c / 40) % 3);
      ortho(c, r) = static_cast<float>((c * 7 + r * 3) % 256);
    }
  core::GeoTiffOptions go;
  go.transform = core::GeoTransform::NorthUp(500000, 4000000, 0.5);
  go.wkt = "EPSG:32611";
  go.nodata = NAN;
  for (const auto& [name, raster] : std::vector<std::pair<std::string, core::Raster<float>*>>{
           {"truth.tif", &truth}, {"dsm.tif", &dsm}, {"count.tif", &count}, {"ortho.tif", &ortho}})
    ASSERT_TRUE(core::WriteGeoTiff(dir / name, *raster, go).ok());
  RunReportInputs in{dir / "dsm.tif", dir / "ortho.tif", dir / "count.tif", dir / "truth.tif", {}};
  in.report["area_km2"] = 0.0036;
  in.report["km2_per_hour"] = 12.5;
  in.report["peak_rss_bytes"] = 3LL << 29;  // 1.50 GiB
  in.report["phase_wall_seconds"] = {{"plan", 0.5}, {"dense", 4.0}};
  in.report["pairs"] = {
      {"views",
       {{{"stem", "a"}, {"satellite", {{"azimuth_deg", 0}, {"incidence_deg", 10}}}},
        {{"stem", "b"}, {"satellite", {{"azimuth_deg", 180}, {"incidence_deg", 10}}}}}},
      {"pairs",
       {{{"view1", 0},
         {"view2", 1},
         {"used", true},
         {"rank", 0},
         {"intersection_deg", 20.0},
         {"sample_rmse_m", 1.25}}}}};
  const std::string out = dir / "report.html";
  ASSERT_TRUE(WriteRunReportHtml(in, out).ok());
  std::ifstream f(out);
  const std::string html((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  // Four pictures (hillshade, orthophoto, count, error map), all embedded; nothing fetched.
  size_t imgs = 0;
  for (size_t at = html.find("<img "); at != std::string::npos; at = html.find("<img ", at + 1))
    ++imgs;
  EXPECT_EQ(imgs, 4u);
  size_t uris = 0;
  for (size_t at = html.find("src=\"data:image/png;base64,"); at != std::string::npos;
       at = html.find("src=\"data:image/png;base64,", at + 1))
    ++uris;
  EXPECT_EQ(uris, 4u);
  EXPECT_EQ(html.find("src=\"http"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);
  // The 100 blunder cells are the only ones above +5 m; none is missing or below.
  EXPECT_NE(html.find("14400 cells; 0 below -5 m, 100 above +5 m"), std::string::npos);
  EXPECT_NE(html.find("1.50 GiB"), std::string::npos);
  EXPECT_NE(html.find("12.50 km²/h"), std::string::npos);
  EXPECT_NE(html.find("20.0 deg, 1.25 m"), std::string::npos);  // the pair edge's label
  EXPECT_NE(html.find("<tr><th class=\"l\">|error| &lt; 1 m</th><td>99.3 %</td></tr>"),
            std::string::npos);  // 14300 of 14400 cells
  // With the run's accuracy in report.json its shift is applied as measured (no new fit): dz = -1
  // m moves the 14300 exact cells into the bin [-1, -0.75) (bin 16, x = 64 + 16 * 13.8).
  in.report["accuracy"] = {{"dx", 0.0}, {"dy", 0.0}, {"dz", -1.0}, {"rmse", 0.5}};
  ASSERT_TRUE(WriteRunReportHtml(in, out).ok());
  std::ifstream g(out);
  const std::string shifted((std::istreambuf_iterator<char>(g)), std::istreambuf_iterator<char>());
  EXPECT_NE(shifted.find("data-count=\"14300\" x=\"284.8\""), std::string::npos);
  EXPECT_NE(shifted.find("14400 cells; 0 below -5 m, 100 above +5 m"), std::string::npos);
  EXPECT_NE(shifted.find("<td>0.500 m</td>"), std::string::npos);
  EXPECT_NE(shifted.find("Figures from report.json (full resolution)"), std::string::npos);
  // A raster that cannot be read: the error names it.
  in.ortho = dir / "missing.tif";
  const core::Status s = WriteRunReportHtml(in, dir / "again.html");
  EXPECT_FALSE(s.ok());
  EXPECT_NE(s.message().find(dir / "missing.tif"), std::string::npos) << s.message();
  EXPECT_FALSE(std::filesystem::exists(dir / "again.html"));
}

TEST(WriteStudyReportHtml, FigureAndTable) {
  testing::TempDir dir;
  std::vector<StudyRow> rows = {MakeRow(1, "median", "", 2.5), MakeRow(2, "median", "", 2.25)};
  rows[0].within_1 = 0.8, rows[0].pairs = {"a-b"};
  rows[1].within_1 = 0.85, rows[1].pairs = {"a-b", "a-c"};
  ASSERT_TRUE(WriteStudyReportHtml(rows, "Study", nullptr, dir / "s.html").ok());
  std::ifstream f(dir / "s.html");
  const std::string html((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_EQ(Polylines(html).size(), 1u);
  EXPECT_NE(html.find("<td>2</td><td class=\"l\">median</td><td class=\"l\"></td><td>2.250</td>"),
            std::string::npos);
  EXPECT_NE(html.find("<td>85.0</td>"), std::string::npos);
  EXPECT_NE(html.find("a-b, a-c"), std::string::npos);
}

}  // namespace
}  // namespace sat2dsm::stages::report

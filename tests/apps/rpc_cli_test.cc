// CLI `sat2dsm rpc project|localize` and `sat2dsm info` on the bundled Pleiades images, against
// GDAL's oracle rows (rpc-formats/gdal-vectors) and the core library.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/rpc_io.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

using sat2dsm::testing::DataPath;
using sat2dsm::testing::RunCli;

struct OracleRows {
  std::string ground_in, pixel_in;  // stdin texts
  std::vector<std::array<double, 2>> pixels, lonlat;
};

// ground_to_image rows -> "lon lat h" stdin and expected (col, row); image_to_ground rows ->
// "col row h" stdin and expected (lon, lat).
OracleRows ReadOracle(const std::string& csv) {
  OracleRows o;
  std::ifstream in(csv);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#' || line.rfind("direction", 0) == 0) continue;
    std::replace(line.begin(), line.end(), ',', ' ');
    std::istringstream is(line);
    std::string dir, lon, lat, h, col, row;
    is >> dir >> lon >> lat >> h >> col >> row;
    if (dir == "ground_to_image") {
      o.ground_in += lon + " " + lat + " " + h + "\n";
      o.pixels.push_back({std::stod(col), std::stod(row)});
    } else {
      o.pixel_in += col + " " + row + " " + h + "\n";
      o.lonlat.push_back({std::stod(lon), std::stod(lat)});
    }
  }
  return o;
}

std::vector<std::array<double, 2>> ParsePairs(const std::string& out) {
  std::vector<std::array<double, 2>> v;
  std::istringstream is(out);
  std::string line;
  while (std::getline(is, line)) {
    std::istringstream ls(line);
    std::array<double, 2> p;
    if (ls >> p[0] >> p[1]) v.push_back(p);
  }
  return v;
}

class RpcCliOracle : public ::testing::TestWithParam<std::string> {};

TEST_P(RpcCliOracle, ProjectAndLocalizeReproduceGdalRows) {
  const std::string name = GetParam();  // e.g. "pair/img_01"
  const std::string image = DataPath("pleiades-s2p/" + name + ".tif");
  std::string csv_name = "s2p_input_" + name + ".csv";
  std::replace(csv_name.begin(), csv_name.end(), '/', '_');
  const std::string csv = DataPath("rpc-formats/gdal-vectors/" + csv_name);
  SAT2DSM_REQUIRE_FILE(image);
  SAT2DSM_REQUIRE_FILE(csv);
  const OracleRows o = ReadOracle(csv);
  ASSERT_EQ(o.pixels.size(), 72u);
  ASSERT_EQ(o.lonlat.size(), 75u);

  const testing::CommandResult p = RunCli("rpc project " + image, o.ground_in);
  ASSERT_EQ(p.exit_code, 0) << p.out;
  const auto pixels = ParsePairs(p.out);
  ASSERT_EQ(pixels.size(), o.pixels.size());
  for (size_t i = 0; i < pixels.size(); ++i) {
    EXPECT_NEAR(pixels[i][0], o.pixels[i][0], 1e-6) << i;
    EXPECT_NEAR(pixels[i][1], o.pixels[i][1], 1e-6) << i;
  }
  const testing::CommandResult l = RunCli("rpc localize " + image, o.pixel_in);
  ASSERT_EQ(l.exit_code, 0) << l.out;
  const auto lonlat = ParsePairs(l.out);
  ASSERT_EQ(lonlat.size(), o.lonlat.size());
  for (size_t i = 0; i < lonlat.size(); ++i) {
    EXPECT_NEAR(lonlat[i][0], o.lonlat[i][0], 1e-8) << i;
    EXPECT_NEAR(lonlat[i][1], o.lonlat[i][1], 1e-8) << i;
  }
}

INSTANTIATE_TEST_SUITE_P(Pleiades, RpcCliOracle,
                         ::testing::Values("pair/img_01", "pair/img_02", "triplet/img_01",
                                           "triplet/img_02", "triplet/img_03"),
                         [](const auto& info) {
                           std::string s = info.param;
                           std::replace(s.begin(), s.end(), '/', '_');
                           return s;
                         });

TEST(RpcCli, BadInputLinesAreClearErrors) {
  const std::string image = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(image);
  const testing::CommandResult r =
      RunCli("rpc project " + image, "# lon lat h\n55.64 -21.23 900\n\n55.64 -21.23\n");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.out,
              ::testing::HasSubstr(
                  "error: stdin line 4: expected 'lon lat h' (3 numbers), got '55.64 -21.23'"));
  // The valid line before the bad one was answered.
  EXPECT_EQ(ParsePairs(r.out).size(), 1u);
  const testing::CommandResult l = RunCli("rpc localize " + image, "10 20 900 7\n");
  EXPECT_EQ(l.exit_code, 1);
  EXPECT_THAT(l.out,
              ::testing::HasSubstr(
                  "error: stdin line 1: expected 'col row h' (3 numbers), got '10 20 900 7'"));
}

TEST(RpcCli, NonConvergingPointIsReportedNotReturned) {
  const std::string image = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(image);
  const core::RpcCoefficients c = core::LoadRpc(image).value().coefficients;
  std::ostringstream in;
  in.precision(17);
  in << c.samp_off << " " << c.line_off << " " << c.height_off << "\n";
  in << c.samp_off + 1000 * c.samp_scale << " " << c.line_off - 1000 * c.line_scale << " "
     << c.height_off << "\n";
  const testing::CommandResult r = RunCli("rpc localize " + image, in.str());
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.out, ::testing::HasSubstr("nan nan"));
  EXPECT_THAT(r.out, ::testing::HasSubstr(
                         "error: 1 of 2 points could not be localised (first at stdin line 2)"));
}

TEST(RpcCli, HelpStatesThePixelConvention) {
  const testing::CommandResult r = RunCli("rpc project --help");
  EXPECT_EQ(r.exit_code, 0);
  EXPECT_THAT(r.out, ::testing::HasSubstr("(0,0) = top-left CORNER of the first pixel"));
}

TEST(RpcCli, ShiftIsAddedToProjections) {
  const std::string image = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(image);
  const core::RpcCamera cam = core::LoadRpcCamera(image).value();
  const core::RpcCoefficients& c = cam.coefficients();
  std::ostringstream in;
  in.precision(17);
  in << c.lon_off << " " << c.lat_off << " " << c.height_off << "\n";
  const testing::CommandResult r =
      RunCli("rpc project " + image + " --shift-col 2.5 --shift-row -1.25", in.str());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const auto px = ParsePairs(r.out);
  ASSERT_EQ(px.size(), 1u);
  const Eigen::Vector2d ref = cam.Project(c.lon_off, c.lat_off, c.height_off);
  EXPECT_NEAR(px[0][0], ref.x() + 2.5, 1e-8);
  EXPECT_NEAR(px[0][1], ref.y() - 1.25, 1e-8);
}

TEST(RpcCli, ExportWritesAShiftedRpbAndRpcTxtThatGdalReads) {
  const std::string image = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(image);
  testing::TempDir tmp;
  const core::RpcCamera cam = core::LoadRpcCamera(image).value();
  const core::RpcCoefficients& c = cam.coefficients();
  std::ostringstream in;
  in.precision(17);
  in << c.lon_off << " " << c.lat_off << " " << c.height_off << "\n";
  const Eigen::Vector2d ref = cam.Project(c.lon_off, c.lat_off, c.height_off);
  for (const std::string suffix : {".RPB", "_RPC.TXT"}) {
    // A plain GeoTIFF without an RPC, plus the exported sidecar beside it.
    const std::string copy = tmp / (suffix == ".RPB" ? "plain_rpb.tif" : "plain_txt.tif");
    ASSERT_TRUE(
        core::WriteGeoTiff(copy, core::Raster<float>(core::Window{0, 0, 8, 8}, 0.0f), {}).ok());
    const std::string stem = copy.substr(0, copy.size() - 4);
    const testing::CommandResult e = RunCli("rpc export " + image +
                                            " --shift-col 2.5 --shift-row "
                                            "-1.25 --out " +
                                            stem + suffix);
    ASSERT_EQ(e.exit_code, 0) << e.out;
    const testing::CommandResult p = RunCli("rpc project " + copy, in.str());
    ASSERT_EQ(p.exit_code, 0) << p.out;
    const auto px = ParsePairs(p.out);
    ASSERT_EQ(px.size(), 1u);
    EXPECT_NEAR(px[0][0], ref.x() + 2.5, 1e-8) << suffix;
    EXPECT_NEAR(px[0][1], ref.y() - 1.25, 1e-8) << suffix;
    EXPECT_EQ(core::LoadRpc(copy).value().source,
              suffix == ".RPB" ? ".RPB sidecar" : "_RPC.TXT sidecar");
  }
  const testing::CommandResult bad = RunCli("rpc export " + image + " --out " + tmp / "x.txt");
  EXPECT_EQ(bad.exit_code, 1);
  EXPECT_THAT(bad.out, ::testing::HasSubstr("error: --out " + tmp / "x.txt" +
                                            ": name it <image>.RPB or <image>_RPC.TXT"));
}

TEST(InfoCli, TripletJsonMatchesTheLibrary) {
  const std::string a = DataPath("pleiades-s2p/triplet/img_01.tif");
  const std::string b = DataPath("pleiades-s2p/triplet/img_02.tif");
  const std::string c = DataPath("pleiades-s2p/triplet/img_03.tif");
  SAT2DSM_REQUIRE_FILE(a);
  const testing::CommandResult r = RunCli("info --json " + a + " " + b + " " + c);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["images"].size(), 3u);
  ASSERT_EQ(j["pairs"].size(), 3u);
  const std::string paths[] = {a, b, c};
  std::vector<core::RpcCamera> cams;
  for (int i = 0; i < 3; ++i) {
    const nlohmann::json& im = j["images"][i];
    cams.push_back(core::LoadRpcCamera(paths[i]).value());
    EXPECT_EQ(im["data_type"], "UInt16");
    EXPECT_EQ(im["rpc"]["source"], "GeoTIFF RPC tags");
    const core::RpcCoefficients& k = cams.back().coefficients();
    EXPECT_DOUBLE_EQ(im["rpc"]["height_range_m"][0].get<double>(), k.height_off - k.height_scale);
    // Footprint corners are localisations of the image corners: they project back onto them.
    const nlohmann::json& ring = im["footprint"]["at_max_height"];
    ASSERT_EQ(ring.size(), 5u);
    EXPECT_EQ(ring[0], ring[4]);
    const double h = im["footprint"]["heights_m"][1];
    const Eigen::Vector2d lr = cams.back().Project(ring[2][0], ring[2][1], h);
    EXPECT_NEAR(lr.x(), im["width"].get<double>(), 1e-6);
    EXPECT_NEAR(lr.y(), im["height"].get<double>(), 1e-6);
    const double el = im["satellite"]["elevation_deg"];
    EXPECT_GT(el, 45.0);
    EXPECT_LE(el, 90.0);
    EXPECT_NEAR(im["gsd_m"]["col"].get<double>(), 0.5, 0.25);  // Pleiades pan: ~0.7 m native
  }
  // The angles info printed at main 3235ff8, before it took its pair figures from stages/pairs.
  const double earlier_deg[] = {6.475456751095686, 12.843247906511795, 6.367722948017341};
  for (int k = 0; k < 3; ++k)
    EXPECT_NEAR(j["pairs"][k]["intersection_angle_deg"].get<double>(), earlier_deg[k], 1e-12);
  for (const nlohmann::json& p : j["pairs"]) {
    const int ia = p["a"], ib = p["b"];
    const double lon = p["at"]["lon"], lat = p["at"]["lat"], h = p["at"]["h"];
    EXPECT_NEAR(p["intersection_angle_deg"].get<double>(),
                core::IntersectionAngleDeg(cams[ia], cams[ib], lon, lat, h), 1e-9);
    EXPECT_TRUE(p["inside_both"].get<bool>());
  }
  // Text form lists the same three pairs.
  const testing::CommandResult t = RunCli("info " + a + " " + b + " " + c);
  ASSERT_EQ(t.exit_code, 0) << t.out;
  EXPECT_THAT(t.out, ::testing::HasSubstr("[0]-[1]"));
  EXPECT_THAT(t.out, ::testing::HasSubstr("[1]-[2]"));
  EXPECT_THAT(t.out, ::testing::HasSubstr("GeoTIFF RPC tags"));
}

TEST(InfoCli, StandaloneRpcFileAndUnsupportedFile) {
  const std::string wv = DataPath("rpc-formats/rpcm/rpc_WV1.xml");
  SAT2DSM_REQUIRE_FILE(wv);
  const testing::CommandResult r = RunCli("info --json " + wv);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["images"][0]["width"], 35180);
  EXPECT_EQ(j["images"][0]["size_from"], "rpc file");
  EXPECT_EQ(j["images"][0]["rpc"]["source"], "DigitalGlobe XML");
  // The file's own IMD says MEANSATEL 64.9 deg and MEANSATAZ 78.6 deg.
  EXPECT_NEAR(j["images"][0]["satellite"]["elevation_deg"].get<double>(), 64.9, 0.5);
  EXPECT_NEAR(j["images"][0]["satellite"]["azimuth_deg"].get<double>(), 78.6, 1.0);
  // Images on two continents: no overlap, so no angle (null), and the text says so.
  const std::string pl = DataPath("pleiades-s2p/pair/img_01.tif");
  const testing::CommandResult far = RunCli("info --json " + wv + " " + pl);
  ASSERT_EQ(far.exit_code, 0) << far.out;
  EXPECT_TRUE(nlohmann::json::parse(far.out)["pairs"][0]["intersection_angle_deg"].is_null());
  EXPECT_THAT(RunCli("info " + wv + " " + pl).out,
              ::testing::HasSubstr("[0]-[1]  no overlap: the footprints do not intersect"));
  const std::string bad = DataPath("rpc-formats/rpcm/rpc_unsupported.xml");
  // GDAL opens it as a raster (a VRT), so info describes the raster and says why there is no RPC;
  // rpc project refuses it.
  const testing::CommandResult u = RunCli("info " + bad);
  EXPECT_EQ(u.exit_code, 0) << u.out;
  EXPECT_THAT(u.out, ::testing::HasSubstr("size:       3199 x 1349 pixels"));
  EXPECT_THAT(u.out, ::testing::HasSubstr("RPC:        none (" + bad +
                                          ": unsupported RPC XML format (root element "
                                          "<VRTDataset>)"));
  const testing::CommandResult p = RunCli("rpc project " + bad, "0 0 0\n");
  EXPECT_EQ(p.exit_code, 1);
  EXPECT_THAT(p.out, ::testing::HasSubstr("error: " + bad + ": unsupported RPC XML format"));
}

}  // namespace
}  // namespace sat2dsm

// RPC formats against independent truth: GDAL 3.6.2's RPC transformer results for 10 vendor RPCs
// (rpc-formats/gdal-vectors), the shareloc peer's published vectors, .geom versus DIMAP XML of the
// same image, every bundled RPC file, clear errors, and .RPB / _RPC.TXT written and read back by
// GDAL's own transformer.
#include "core/rpc_io.h"

#include <cpl_conv.h>
#include <cpl_minixml.h>
#include <fmt/format.h>
#include <gdal_alg.h>
#include <gdal_priv.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <random>
#include <sstream>

#include "core/gdal_io.h"
#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

namespace fs = std::filesystem;
using sat2dsm::testing::DataPath;
using sat2dsm::testing::TempDir;

struct VectorRow {
  bool ground_to_image;
  double lon, lat, h, col, row;
};

std::vector<VectorRow> ReadVectors(const std::string& path) {
  std::vector<VectorRow> rows;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#' || line.rfind("direction", 0) == 0) continue;
    std::replace(line.begin(), line.end(), ',', ' ');
    std::istringstream is(line);
    std::string dir;
    VectorRow r;
    is >> dir >> r.lon >> r.lat >> r.h >> r.col >> r.row;
    r.ground_to_image = dir == "ground_to_image";
    rows.push_back(r);
  }
  return rows;
}

// Which RPC each CSV of gdal-vectors was computed from (per its header line); sidecars are given
// standalone, the way the CSV says GDAL read them (as the sidecar of a dummy GeoTIFF).
const std::map<std::string, std::string>& VectorSources() {
  static const std::map<std::string, std::string> m = {
      {"gdal_md_dg_RPB.csv", "rpc-formats/gdal/md_dg.RPB"},
      {"gdal_rpc_vrt.csv", "rpc-formats/gdal/rpc.vrt"},
      {"rpcm_rpc_IKONOS.csv", "rpc-formats/rpcm/rpc_IKONOS.txt"},
      {"s2p_input_pair_img_01.csv", "pleiades-s2p/pair/img_01.tif"},
      {"s2p_input_pair_img_02.csv", "pleiades-s2p/pair/img_02.tif"},
      {"s2p_input_triplet_img_01.csv", "pleiades-s2p/triplet/img_01.tif"},
      {"s2p_input_triplet_img_02.csv", "pleiades-s2p/triplet/img_02.tif"},
      {"s2p_input_triplet_img_03.csv", "pleiades-s2p/triplet/img_03.tif"},
      {"shareloc_PHR1B_178609-001_tif.csv",
       "rpc-formats/shareloc/PHR1B_P_201709281038393_SEN_PRG_FC_178609-001.tif"},
      {"shareloc_wv3_20_NTF.csv", "rpc-formats/shareloc/wv3_20.NTF"},
  };
  return m;
}

TEST(RpcIo, EveryGdalVectorFileHasAKnownSource) {
  const std::string dir = DataPath("rpc-formats/gdal-vectors");
  SAT2DSM_REQUIRE_FILE(dir);
  int n = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() != ".csv") continue;
    ++n;
    EXPECT_TRUE(VectorSources().count(e.path().filename().string()))
        << "new vector file without a source in this test: " << e.path();
  }
  EXPECT_EQ(n, 10);
}

class GdalVectors : public ::testing::TestWithParam<std::string> {};

TEST_P(GdalVectors, ProjectionAndLocalizationMatchGdal) {
  const std::string csv = DataPath("rpc-formats/gdal-vectors/" + GetParam());
  const std::string src = DataPath(VectorSources().at(GetParam()));
  SAT2DSM_REQUIRE_FILE(csv);
  SAT2DSM_REQUIRE_FILE(src);
  Result<RpcCamera> cam = LoadRpcCamera(src);
  ASSERT_TRUE(cam.ok()) << cam.message();
  const auto rows = ReadVectors(csv);
  int n_proj = 0, n_loc = 0;
  double max_px = 0, max_deg = 0;
  for (const VectorRow& r : rows) {
    if (r.ground_to_image) {
      const Eigen::Vector2d p = cam->Project(r.lon, r.lat, r.h);
      max_px = std::max({max_px, std::abs(p.x() - r.col), std::abs(p.y() - r.row)});
      ++n_proj;
    } else {
      const LocalizeResult g = cam->Localize(r.col, r.row, r.h);
      ASSERT_TRUE(g.converged) << "col " << r.col << " row " << r.row << " h " << r.h;
      max_deg = std::max({max_deg, std::abs(g.lon - r.lon), std::abs(g.lat - r.lat)});
      ++n_loc;
    }
  }
  EXPECT_EQ(n_proj, 72);
  EXPECT_EQ(n_loc, 75);
  // The CSV prints pixels with 6 decimals: rounding alone is up to 5e-7 px.
  EXPECT_LT(max_px, 1e-6) << GetParam();
  EXPECT_LT(max_deg, 1e-8) << GetParam();
  RecordProperty("max_projection_error_px", fmt::format("{:.3g}", max_px));
  RecordProperty("max_localization_error_deg", fmt::format("{:.3g}", max_deg));
}

INSTANTIATE_TEST_SUITE_P(AllCsv, GdalVectors, ::testing::ValuesIn([] {
                           std::vector<std::string> v;
                           for (const auto& [k, _] : VectorSources()) v.push_back(k);
                           return v;
                         }()),
                         [](const auto& info) {
                           std::string s = info.param.substr(0, info.param.size() - 4);
                           for (char& c : s)
                             if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
                           return s;
                         });

const std::string kShareloc = "rpc-formats/shareloc/";
const std::string k608 = "PHR1B_P_201709281038045_SEN_PRG_FC_178608-001";
const std::string k609 = "PHR1B_P_201709281038393_SEN_PRG_FC_178609-001";

// shareloc's own published vectors (README of the data), GDAL pixel convention.
TEST(RpcIo, SharelocPublishedVectors) {
  for (const std::string& f : {k608 + ".geom", "RPC_" + k608 + ".XML"}) {
    const std::string path = DataPath(kShareloc + f);
    SAT2DSM_REQUIRE_FILE(path);
    RpcCamera cam = LoadRpcCamera(path).value();
    const Eigen::Vector2d p = cam.Project(7.11526088296757, 43.6842811793136, 850);
    EXPECT_NEAR(p.x(), 10121.5657, 1e-3) << f;
    EXPECT_NEAR(p.y(), 10236.4310, 1e-3) << f;
  }
  for (const std::string& f : {k609 + ".geom", "RPC_" + k609 + ".XML", k609 + ".tif"}) {
    const std::string path = DataPath(kShareloc + f);
    SAT2DSM_REQUIRE_FILE(path);
    RpcCamera cam = LoadRpcCamera(path).value();
    const Eigen::Vector2d p = cam.Project(7.048662660737770, 43.727748394435, 0);
    EXPECT_NEAR(p.x(), 100.5, 1e-3) << f;
    EXPECT_NEAR(p.y(), 200.5, 1e-3) << f;
  }
}

// Max |difference| in pixels between two cameras over a 9x9x5 grid of the first one's volume.
double MaxProjectionDifference(const RpcCamera& a, const RpcCamera& b) {
  const RpcCoefficients& c = a.coefficients();
  double worst = 0;
  for (int i = 0; i < 9; ++i)
    for (int j = 0; j < 9; ++j)
      for (int k = 0; k < 5; ++k) {
        const double lon = c.lon_off + c.lon_scale * (i / 4.0 - 1);
        const double lat = c.lat_off + c.lat_scale * (j / 4.0 - 1);
        const double h = c.height_off + c.height_scale * (k / 2.0 - 1);
        worst = std::max(worst,
                         (a.Project(lon, lat, h) - b.Project(lon, lat, h)).cwiseAbs().maxCoeff());
      }
  return worst;
}

TEST(RpcIo, DimapXmlAndGeomOfTheSameImageAgree) {
  const std::pair<std::string, std::string> pairs[] = {
      {kShareloc + "RPC_" + k608 + ".XML", kShareloc + k608 + ".geom"},
      {kShareloc + "RPC_" + k609 + ".XML", kShareloc + k609 + ".geom"},
      {kShareloc + "phr_ventoux/RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML",
       kShareloc + "phr_ventoux/left_image.geom"}};
  for (const auto& [xml, geom] : pairs) {
    SAT2DSM_REQUIRE_FILE(DataPath(xml));
    const RpcCamera a = LoadRpcCamera(DataPath(xml)).value();
    const RpcCamera b = LoadRpcCamera(DataPath(geom)).value();
    // The .geom carries the same coefficients printed with 15 digits and 0-based offsets; without
    // the 1-based conversion of the XML the difference would be exactly 1 px.
    EXPECT_LT(MaxProjectionDifference(a, b), 1e-6) << xml;
    EXPECT_NEAR(a.coefficients().line_off, b.coefficients().line_off, 1e-9);
    EXPECT_NEAR(a.coefficients().samp_off, b.coefficients().samp_off, 1e-9);
  }
}

// Evaluates a DIMAP direct (image -> ground) model: 20 numerator + 20 denominator terms in
// (col, row, alt) normalised by the validity offsets/scales.
double Poly20(const std::vector<double>& c, double x, double y, double z) {
  const double t[20] = {1,         x,         y,         z,         x * y,     x * z,     y * z,
                        x * x,     y * y,     z * z,     x * y * z, x * x * x, x * y * y, x * z * z,
                        x * x * y, y * y * y, y * z * z, x * x * z, y * y * z, z * z * z};
  double s = 0;
  for (int i = 0; i < 20; ++i) s += c[i] * t[i];
  return s;
}

// The vendor's own direct model, an independent fit of the same sensor, agrees with our Newton
// inversion of the inverse model: checks the coefficient order and offsets of hand-parsed DIMAP v1.
TEST(RpcIo, DimapV1InverseModelAgreesWithItsDirectModel) {
  const std::string path = DataPath(kShareloc + "PHRDIMAP_P1BP--2018122638935449CP.XML");
  SAT2DSM_REQUIRE_FILE(path);
  Result<LoadedRpc> r = LoadRpc(path);
  ASSERT_TRUE(r.ok()) << r.message();
  EXPECT_EQ(r->source, "DIMAP v1 XML");
  EXPECT_EQ(r->width, 40000);
  EXPECT_EQ(r->height, 38248);
  const RpcCamera cam(r->coefficients, path);
  CPLXMLNode* root = CPLParseXMLFile(path.c_str());
  ASSERT_NE(root, nullptr);
  const CPLXMLNode* rfm =
      CPLGetXMLNode(root, "=PHR_Dimap_Document.Geoposition.Rational_Sensor_Model.Global_RFM");
  ASSERT_NE(rfm, nullptr);
  auto list = [&](const char* key) {
    std::vector<double> v;
    std::istringstream is(CPLGetXMLValue(rfm, key, ""));
    double d;
    while (is >> d) v.push_back(d);
    return v;
  };
  const std::vector<double> flon = list("Direct_Model.F_LON"), flat = list("Direct_Model.F_LAT");
  ASSERT_EQ(flon.size(), 40u);
  auto val = [&](const char* key) { return CPLAtof(CPLGetXMLValue(rfm, key, "nan")); };
  const double lon_a = val("RFM_Validity.Lon.A"), lon_b = val("RFM_Validity.Lon.B");
  const double lat_a = val("RFM_Validity.Lat.A"), lat_b = val("RFM_Validity.Lat.B");
  const double alt_a = val("RFM_Validity.Alt.A"), alt_b = val("RFM_Validity.Alt.B");
  const double col_a = val("RFM_Validity.Col.A"), col_b = val("RFM_Validity.Col.B");
  const double row_a = val("RFM_Validity.Row.A"), row_b = val("RFM_Validity.Row.B");
  CPLDestroyXMLNode(root);
  double worst_m = 0;
  for (int i = 0; i <= 4; ++i)
    for (int j = 0; j <= 4; ++j) {
      // 1-based DIMAP pixel centre (col1, row1) = GDAL corner convention + 0.5.
      const double col1 = 1 + (r->width - 1) * i / 4.0, row1 = 1 + (r->height - 1) * j / 4.0;
      const double h = alt_b + alt_a * (j / 2.0 - 1) * 0.5;
      const double x = (col1 - col_b) / col_a, y = (row1 - row_b) / row_a, z = (h - alt_b) / alt_a;
      const std::vector<double> ln(flon.begin(), flon.begin() + 20),
          ld(flon.begin() + 20, flon.end());
      const std::vector<double> tn(flat.begin(), flat.begin() + 20),
          td(flat.begin() + 20, flat.end());
      const double lon = Poly20(ln, x, y, z) / Poly20(ld, x, y, z) * lon_a + lon_b;
      const double lat = Poly20(tn, x, y, z) / Poly20(td, x, y, z) * lat_a + lat_b;
      const LocalizeResult g = cam.Localize(col1 - 0.5, row1 - 0.5, h);
      ASSERT_TRUE(g.converged);
      const Eigen::Vector2d mpd = MetresPerDegree(lat);
      worst_m = std::max(worst_m, std::hypot((g.lon - lon) * mpd.x(), (g.lat - lat) * mpd.y()));
    }
  // Direct and inverse fits agree to the vendor's model precision (~1e-3 px, 0.7 m GSD): a wrong
  // term order or a 1-pixel offset error would show as metres.
  EXPECT_LT(worst_m, 0.05);
}

struct FormatCase {
  std::string file;
  std::string source;
  double line_off, samp_off;  // RPC00B convention (centre of the first pixel = 0)
};

// Every RPC file bundled under rpc-formats/ is listed, with the source label and the offsets we
// expect (the 1-based DIMAP ones minus 1).
const std::vector<FormatCase>& FormatCases() {
  static const std::vector<FormatCase> v = {
      {"gdal/md_dg.RPB", ".RPB file", 812, 850},
      {"gdal/rpc.vrt", "VRT RPC metadata", 16201, 15184},
      {"rpcm/20191015_073816_ssc1d3_0011_basic_l1a_panchromatic_dn_RPC.TXT", "_RPC.TXT file",
       539.48675, 1293.51565},
      {"rpcm/JAX_068_001_RGB.json", "DFC2019 JSON", 405.51806724276, 371.692595898949},
      {"rpcm/rpc_IKONOS.txt", "_RPC.TXT file", 5124, 6334},
      {"rpcm/rpc_PLANET_L1A.txt", "_RPC.TXT file", 540.400296515938, 1280.40012503907},
      {"rpcm/rpc_PLANET_L1B.txt", "_RPC.TXT file", 675, 1600},
      {"rpcm/rpc_PLEIADES.xml", "DIMAP v2 RPC XML", 18087.5, 19999.5},
      {"rpcm/rpc_SPOT6.xml", "DIMAP v2 RPC XML", 12387.5, 10975.5},
      {"rpcm/rpc_WV1.xml", "DigitalGlobe XML", 13413, 17589},
      {"rpcm/rpc_WV2.xml", "DigitalGlobe XML", 10108, 14104},
      {"rpcm/rpc_WV3.xml", "DigitalGlobe XML", 11984, 17589},
      {"shareloc/" + k608 + ".geom", "OSSIM .geom", 11469.5, 19999.5},
      {"shareloc/" + k609 + ".geom", "OSSIM .geom", 11469.5, 19999.5},
      {"shareloc/" + k609 + ".tif", "GeoTIFF RPC tags", 11469.5, 19999.5},
      {"shareloc/PHRDIMAP_P1BP--2018122638935449CP.XML", "DIMAP v1 XML", 19123.5, 19999.5},
      {"shareloc/RPC_P1BP--2017092838284574CP.XML", "DIMAP v2 RPC XML", 11469.5, 19999.5},
      {"shareloc/RPC_P1BP--2017092838319324CP.XML", "DIMAP v2 RPC XML", 11469.5, 19999.5},
      {"shareloc/RPC_" + k608 + ".XML", "DIMAP v2 RPC XML", 11469.5, 19999.5},
      {"shareloc/RPC_" + k609 + ".XML", "DIMAP v2 RPC XML", 11469.5, 19999.5},
      {"shareloc/phr_oise/RPC_PHR1A_P_202503191043438_SEN_7342362101-1.XML", "DIMAP v2 RPC XML",
       67655.5, 16626},
      {"shareloc/phr_ventoux/RPC_PHR1B_P_201308051042194_SEN_690908101-001.XML", "DIMAP v2 RPC XML",
       21109.49999999999, 19207.5},
      {"shareloc/phr_ventoux/left_image.geom", "OSSIM .geom", 21109.5, 19207.5},
      {"shareloc/phr_ventoux/right_image.geom", "OSSIM .geom", 20417.5, 19185.5},
      {"shareloc/wv3_20.NTF", "NITF RPC00B", -1, -1},
      {"shareloc/wv3_30.NTF", "NITF RPC00B", -1, -1},
  };
  return v;
}

TEST(RpcIo, EveryBundledRpcFileParsesAndRoundTrips) {
  const std::string root = DataPath("rpc-formats");
  SAT2DSM_REQUIRE_FILE(root);
  // Every file in the folders is covered by the table (or is the unsupported case / a licence).
  std::set<std::string> listed;
  for (const FormatCase& f : FormatCases()) listed.insert(f.file);
  for (const auto& e : fs::recursive_directory_iterator(root)) {
    if (!e.is_regular_file()) continue;
    const std::string rel = fs::relative(e.path(), root).string();
    if (rel.rfind("gdal-vectors/", 0) == 0 || e.path().filename() == "SOURCE_LICENSE" ||
        rel == "rpcm/rpc_unsupported.xml")
      continue;
    EXPECT_TRUE(listed.count(rel)) << "RPC file not covered by the test: " << rel;
  }
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  for (const FormatCase& f : FormatCases()) {
    const std::string path = root + "/" + f.file;
    Result<LoadedRpc> r = LoadRpc(path);
    ASSERT_TRUE(r.ok()) << r.message();
    EXPECT_EQ(r->source, f.source) << f.file;
    if (f.line_off >= 0) {
      EXPECT_DOUBLE_EQ(r->coefficients.line_off, f.line_off) << f.file;
      EXPECT_DOUBLE_EQ(r->coefficients.samp_off, f.samp_off) << f.file;
    }
    // Random round trip over the RPC's image box and height range.
    const RpcCamera cam(r->coefficients, path);
    const RpcCoefficients& c = r->coefficients;
    double worst = 0;
    for (int i = 0; i < 200; ++i) {
      const double col = c.samp_off + 0.5 + 0.9 * c.samp_scale * u(rng);
      const double row = c.line_off + 0.5 + 0.9 * c.line_scale * u(rng);
      const double h = c.height_off + 0.9 * c.height_scale * u(rng);
      const LocalizeResult g = cam.Localize(col, row, h);
      ASSERT_TRUE(g.converged) << f.file << " col " << col << " row " << row << " h " << h;
      const Eigen::Vector2d p = cam.Project(g.lon, g.lat, h);
      worst = std::max({worst, std::abs(p.x() - col), std::abs(p.y() - row)});
    }
    EXPECT_LT(worst, 1e-6) << f.file;
  }
}

TEST(RpcIo, ValidityRectangleAndImageSize) {
  const std::string wv1 = DataPath("rpc-formats/rpcm/rpc_WV1.xml");
  SAT2DSM_REQUIRE_FILE(wv1);
  LoadedRpc r = LoadRpc(wv1).value();
  EXPECT_EQ(r.width, 35180);
  EXPECT_EQ(r.height, 26828);
  EXPECT_DOUBLE_EQ(r.coefficients.err_bias, 3.29);
  LoadedRpc p = LoadRpc(DataPath("rpc-formats/rpcm/rpc_PLEIADES.xml")).value();
  EXPECT_DOUBLE_EQ(p.coefficients.min_lon, -56.28888075471173);
  EXPECT_DOUBLE_EQ(p.coefficients.max_lat, -34.77387315319408);
  EXPECT_EQ(p.width, 40000);
  EXPECT_EQ(p.height, 36176);
  // SPOT6's rectangle has its lon/lat labels swapped (FIRST_LON 18.39 with LONG_OFF -72.27): it
  // does not contain the RPC centre and is dropped rather than trusted.
  LoadedRpc s = LoadRpc(DataPath("rpc-formats/rpcm/rpc_SPOT6.xml")).value();
  EXPECT_TRUE(std::isnan(s.coefficients.min_lon));
  LoadedRpc j = LoadRpc(DataPath("rpc-formats/rpcm/JAX_068_001_RGB.json")).value();
  EXPECT_EQ(j.width, 746);
  EXPECT_EQ(j.height, 815);
}

std::string WriteText(const std::string& path, const std::string& text) {
  std::ofstream(path) << text;
  return path;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// `text` with the line starting with `prefix` replaced by `replacement`, or removed.
std::string EditLine(const std::string& text, const std::string& prefix,
                     const std::optional<std::string>& replacement) {
  std::istringstream is(text);
  std::string line, out;
  while (std::getline(is, line)) {
    if (line.rfind(prefix, 0) != 0)
      out += line + "\n";
    else if (replacement)
      out += *replacement + "\n";
  }
  return out;
}

TEST(RpcIo, ClearErrors) {
  const std::string unsupported = DataPath("rpc-formats/rpcm/rpc_unsupported.xml");
  SAT2DSM_REQUIRE_FILE(unsupported);
  EXPECT_EQ(LoadRpc(unsupported).message(),
            unsupported +
                ": unsupported RPC XML format (root element <VRTDataset>); supported XML: DIMAP v2 "
                "RPC_*.XML <Dimap_Document>, DIMAP v1 <PHR_Dimap_Document>, DigitalGlobe <isd>; "
                "it is a GDAL VRT: give it a .vrt extension to read it as an image");
  TempDir tmp;
  EXPECT_EQ(LoadRpc(tmp / "none.tif").message(),
            tmp / "none.tif" + ": no such file (check the path)");

  // An image without an RPC.
  Raster<float> r(Window{0, 0, 4, 4}, 1.0f);
  ASSERT_TRUE(WriteGeoTiff(tmp / "plain.tif", r, {}).ok());
  EXPECT_THAT(LoadRpc(tmp / "plain.tif").message(),
              ::testing::StartsWith(tmp / "plain.tif" + ": no RPC found"));

  // _RPC.TXT with a coefficient removed, and with a non-finite one.
  const std::string ikonos = ReadAll(DataPath("rpc-formats/rpcm/rpc_IKONOS.txt"));
  const std::string m =
      WriteText(tmp / "missing_RPC.TXT", EditLine(ikonos, "SAMP_DEN_COEFF_7:", std::nullopt));
  EXPECT_EQ(LoadRpc(m).message(),
            m + ": _RPC.TXT RPC file has no SAMP_DEN_COEFF_7 (the RPC is incomplete)");
  const std::string n = WriteText(tmp / "nan_RPC.TXT",
                                  EditLine(ikonos, "LINE_NUM_COEFF_3:", "LINE_NUM_COEFF_3: nan"));
  EXPECT_EQ(LoadRpc(n).message(),
            n + ": RPC LINE_NUM_COEFF coefficient 3 of 20 is nan: the RPC is corrupt; use the "
                "image provider's RPC file");

  // OSSIM .geom without a key, and with an infinite scale.
  const std::string geom = ReadAll(DataPath(kShareloc + k608 + ".geom"));
  const std::string gm =
      WriteText(tmp / "missing.geom", EditLine(geom, "samp_num_coeff_13:", std::nullopt));
  EXPECT_EQ(LoadRpc(gm).message(), gm + ": OSSIM .geom has no 'samp_num_coeff_13'");
  const std::string gi =
      WriteText(tmp / "inf.geom", EditLine(geom, "height_scale:", "height_scale:  inf"));
  EXPECT_EQ(LoadRpc(gi).message(), gi + ": RPC HEIGHT_SCALE is missing, zero or not finite");

  // DIMAP v3 (Pleiades Neo convention) is refused, not read with the v2 offsets.
  std::string v3 = ReadAll(DataPath("rpc-formats/rpcm/rpc_PLEIADES.xml"));
  v3.replace(v3.find("version=\"2.0\""), 13, "version=\"3.0\"");
  const std::string d3 = WriteText(tmp / "RPC_neo.XML", v3);
  EXPECT_EQ(LoadRpc(d3).message(),
            d3 + ": DIMAP v3.0 RPC XML is not supported (only DIMAP v2, e.g. Pleiades 1A/1B, SPOT "
                 "6/7); convert it to .RPB or give the image with its RPC");

  // JSON without the rpc object.
  const std::string j = WriteText(tmp / "x.json", "{\"img\": \"a.tif\"}");
  EXPECT_EQ(LoadRpc(j).message(), j + ": JSON without an \"rpc\" object: no RPC in it");
}

// Projects with GDAL's own RPC transformer from the RPC GDAL reads beside `image`.
std::vector<Eigen::Vector2d> GdalProject(const std::string& image,
                                         const std::vector<Eigen::Vector3d>& ground) {
  Dataset ds = Dataset::Open(image).value();
  char** md = ds.get()->GetMetadata("RPC");
  EXPECT_NE(md, nullptr) << image << ": GDAL found no RPC";
  GDALRPCInfoV2 info;
  EXPECT_TRUE(GDALExtractRPCInfoV2(md, &info));
  void* t = GDALCreateRPCTransformerV2(&info, FALSE, 0.0, nullptr);
  std::vector<Eigen::Vector2d> out;
  for (const Eigen::Vector3d& g : ground) {
    double x = g.x(), y = g.y(), z = g.z();
    int ok = 0;
    GDALRPCTransform(t, TRUE, 1, &x, &y, &z, &ok);
    out.emplace_back(ok ? x : kNaN, ok ? y : kNaN);
  }
  GDALDestroyRPCTransformer(t);
  return out;
}

TEST(RpcIo, CorrectedRpcWrittenAsRpbAndRpcTxtProjectsIdenticallyInGdal) {
  const std::string img = DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(img);
  RpcCamera cam = LoadRpcCamera(img).value();
  const RpcCoefficients& c = cam.coefficients();
  std::vector<Eigen::Vector3d> ground;
  for (int i = 0; i < 7; ++i)
    for (int j = 0; j < 7; ++j)
      for (int k = 0; k < 3; ++k) {
        const double col = c.samp_off + c.samp_scale * (i / 3.0 - 1) * 0.8;
        const double row = c.line_off + c.line_scale * (j / 3.0 - 1) * 0.8;
        const double h = c.height_off + c.height_scale * (k - 1) * 0.8;
        const LocalizeResult g = cam.Localize(col, row, h);
        ASSERT_TRUE(g.converged);
        ground.emplace_back(g.lon, g.lat, h);
      }
  struct Case {
    std::string name;
    ImageCorrection correction;
    double tolerance_px;
  };
  Eigen::Matrix<double, 2, 3> affine;
  affine << 1.0002, 0.0003, 1.7, -0.0001, 0.9997, -2.3;
  const Case cases[] = {{"identity", ImageCorrection{}, 1e-9},
                        {"shift", ImageCorrection::Shift(3.25, -1.5), 1e-9},
                        {"affine", ImageCorrection::Affine(affine), 0}};
  TempDir tmp;
  for (const Case& cs : cases) {
    cam.set_correction(cs.correction);
    double refit_px = 0;
    const RpcCoefficients corrected = cam.CorrectedCoefficients(&refit_px);
    const double tol = cs.tolerance_px > 0 ? cs.tolerance_px : refit_px + 1e-6;
    if (cs.name == "affine") EXPECT_LT(refit_px, 1e-3);
    for (const std::string kind : {"rpb", "txt"}) {
      const std::string image = tmp / (cs.name + "_" + kind + ".tif");
      Raster<float> r(Window{0, 0, 8, 8}, 0.0f);
      ASSERT_TRUE(WriteGeoTiff(image, r, {}).ok());
      const std::string stem = image.substr(0, image.size() - 4);
      const Status s = kind == "rpb" ? WriteRpb(stem + ".RPB", corrected)
                                     : WriteRpcTxt(stem + "_RPC.TXT", corrected);
      ASSERT_TRUE(s.ok()) << s.message();
      const std::vector<Eigen::Vector2d> gdal = GdalProject(image, ground);
      double worst = 0;
      for (size_t i = 0; i < ground.size(); ++i) {
        const Eigen::Vector2d ours = cam.Project(ground[i].x(), ground[i].y(), ground[i].z());
        worst = std::max(worst, (ours - gdal[i]).cwiseAbs().maxCoeff());
      }
      EXPECT_LT(worst, tol) << cs.name << " " << kind;
      // Our reader finds the sidecar too and gets the coefficients back exactly.
      LoadedRpc back = LoadRpc(image).value();
      EXPECT_EQ(back.source, kind == "rpb" ? ".RPB sidecar" : "_RPC.TXT sidecar");
      EXPECT_EQ(back.coefficients.line_num, corrected.line_num);
      EXPECT_EQ(back.coefficients.samp_den, corrected.samp_den);
      EXPECT_EQ(back.coefficients.samp_off, corrected.samp_off);
      EXPECT_EQ(back.coefficients.line_scale, corrected.line_scale);
    }
  }
}

TEST(RpcIo, WriteRejectsInvalidCoefficients) {
  TempDir tmp;
  RpcCoefficients c;  // all-zero denominators
  EXPECT_EQ(WriteRpb(tmp / "x.RPB", c).message(),
            tmp / "x.RPB" +
                ": RPC LINE_DEN_COEFF is all zero (every projection divides by zero): the RPC is "
                "corrupt; use the image provider's RPC file");
  EXPECT_FALSE(fs::exists(tmp / "x.RPB"));
}

}  // namespace
}  // namespace sat2dsm::core

// The fuzz targets' inputs through the gcc build (tests/fuzz/): every seed of the corpus parses
// with core::ParseRpcText as LoadRpc reads its file, the NITF seed's RPC00B gives the .RPB it was
// written from, and every crasher the fuzzers found (tests/fuzz/regressions/) now parses to a
// usable RPC.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "core/rpc_io.h"
#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

namespace fs = std::filesystem;

void ExpectSameCoefficients(const RpcCoefficients& a, const RpcCoefficients& b,
                            const std::string& what) {
  const std::pair<double, double> scalars[] = {
      {a.line_off, b.line_off},        {a.samp_off, b.samp_off},     {a.lat_off, b.lat_off},
      {a.lon_off, b.lon_off},          {a.height_off, b.height_off}, {a.line_scale, b.line_scale},
      {a.samp_scale, b.samp_scale},    {a.lat_scale, b.lat_scale},   {a.lon_scale, b.lon_scale},
      {a.height_scale, b.height_scale}};
  for (const auto& [x, y] : scalars) EXPECT_EQ(x, y) << what;
  EXPECT_EQ(a.line_num, b.line_num) << what;
  EXPECT_EQ(a.line_den, b.line_den) << what;
  EXPECT_EQ(a.samp_num, b.samp_num) << what;
  EXPECT_EQ(a.samp_den, b.samp_den) << what;
}

// Each text seed: ParseRpcText on its bytes equals LoadRpc on its file (one parser), except the
// one XML that no reader supports.
TEST(RpcFuzzCorpus, TextSeedsParseLikeTheirFiles) {
  int seeds = 0;
  for (const char* f : {"rpb", "rpc_txt", "geom", "xml", "json"})
    for (const fs::path& p : testing::SourceFilesUnder(std::string("tests/fuzz/corpus/") + f)) {
      const std::optional<RpcTextFormat> format = RpcTextFormatOf(p.string());
      ASSERT_TRUE(format.has_value()) << p;
      const Result<LoadedRpc> parsed = ParseRpcText(*format, testing::ReadFileBytes(p), p.string());
      const Result<LoadedRpc> loaded = LoadRpc(p.string());
      ++seeds;
      if (p.filename() == "rpc_unsupported.xml") {
        EXPECT_FALSE(parsed.ok());
        EXPECT_EQ(parsed.message(), loaded.message());
        continue;
      }
      ASSERT_TRUE(parsed.ok()) << p << ": " << parsed.message();
      ASSERT_TRUE(loaded.ok()) << p << ": " << loaded.message();
      ExpectSameCoefficients(parsed->coefficients, loaded->coefficients, p.string());
      EXPECT_EQ(parsed->source, loaded->source) << p;
      EXPECT_EQ(parsed->width, loaded->width) << p;
      EXPECT_EQ(parsed->height, loaded->height) << p;
    }
  EXPECT_EQ(seeds, 12);
}

// GDAL's NITF writer put md_dg.RPB's coefficients into the seed's RPC00B TRE; LoadRpc reads them
// back from the TRE (RPC00B keeps 7 significant digits of each coefficient, so within 1e-6
// relative).
TEST(RpcFuzzCorpus, NitfSeedCarriesTheRpbItWasWrittenFrom) {
  SAT2DSM_REQUIRE_FILE(testing::DataPath("rpc-formats/gdal/md_dg.RPB"));
  const LoadedRpc nitf =
      LoadRpc(testing::SourcePath("tests/fuzz/corpus/nitf/md_dg_8x8.ntf")).value();
  const LoadedRpc rpb = LoadRpc(testing::DataPath("rpc-formats/gdal/md_dg.RPB")).value();
  EXPECT_EQ(nitf.source, "NITF RPC00B");
  EXPECT_EQ(nitf.width, 8);
  const RpcCoefficients &a = nitf.coefficients, &b = rpb.coefficients;
  auto near = [](double x, double y) {
    return std::abs(x - y) <= 1e-6 * std::max(1.0, std::abs(y));
  };
  EXPECT_TRUE(near(a.line_off, b.line_off) && near(a.samp_off, b.samp_off) &&
              near(a.lat_off, b.lat_off) && near(a.lon_off, b.lon_off) &&
              near(a.height_off, b.height_off) && near(a.line_scale, b.line_scale) &&
              near(a.samp_scale, b.samp_scale) && near(a.lat_scale, b.lat_scale) &&
              near(a.lon_scale, b.lon_scale) && near(a.height_scale, b.height_scale));
  for (int i = 0; i < 20; ++i) {
    EXPECT_TRUE(near(a.line_num[i], b.line_num[i])) << i;
    EXPECT_TRUE(near(a.line_den[i], b.line_den[i])) << i;
    EXPECT_TRUE(near(a.samp_num[i], b.samp_num[i])) << i;
    EXPECT_TRUE(near(a.samp_den[i], b.samp_den[i])) << i;
  }
}

// The crashers (undefined casts of an image size of 1e300, negative sizes): each file is its
// seed with the width field broken, so it parses, the width is "not stated" (0) and the height
// is the seed's.
TEST(RpcFuzzRegressions, BrokenImageSizesAreNotStated) {
  int n = 0;
  for (const char* f : {"geom", "json", "xml"})
    for (const fs::path& p :
         testing::SourceFilesUnder(std::string("tests/fuzz/regressions/") + f)) {
      const Result<LoadedRpc> r =
          ParseRpcText(*RpcTextFormatOf(p.string()), testing::ReadFileBytes(p), p.string());
      ASSERT_TRUE(r.ok()) << p << ": " << r.message();
      EXPECT_TRUE(r->coefficients.Validate("").ok()) << p;
      EXPECT_EQ(r->width, 0) << p;
      EXPECT_GT(r->height, 0) << p;
      ++n;
    }
  EXPECT_EQ(n, 7);
}

}  // namespace
}  // namespace sat2dsm::core

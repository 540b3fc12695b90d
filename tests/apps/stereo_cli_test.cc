// `sat2dsm stereo`: end-to-end on Middlebury Cones (accuracy of the written GeoTIFF against the
// truth), the OpenCV peer, the confidence output, and the exact messages for bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "core/gdal_io.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

using testing::DataPath;
using testing::RunCli;
using testing::TempDir;

core::Raster<float> ReadBand(const std::string& path) {
  auto ds = core::Dataset::Open(path);
  EXPECT_TRUE(ds.ok()) << ds.message();
  return ds->ReadFloat(ds->full_window());
}

// Fraction of non-occluded pixels with known truth whose error exceeds 2 px (NaN counts).
double Bad2(const core::Raster<float>& d) {
  const auto truth = ReadBand(DataPath("middlebury-cones/Cones_LEFT_GT.tif"));
  const auto nonocc = ReadBand(DataPath("middlebury-cones/Occlusion_LEFT.png"));
  int64_t n = 0, bad = 0;
  for (size_t i = 0; i < d.size(); ++i) {
    if (nonocc.data()[i] <= 0 || !(truth.data()[i] > 0)) continue;
    ++n;
    bad += !std::isfinite(d.data()[i]) || std::abs(d.data()[i] - truth.data()[i]) > 2 ? 1 : 0;
  }
  return static_cast<double>(bad) / n;
}

TEST(StereoCommand, ConesDisparityAndConfidence) {
  const std::string l = DataPath("middlebury-cones/Cones_LEFT.tif");
  const std::string r = DataPath("middlebury-cones/Cones_RIGHT.tif");
  SAT2DSM_REQUIRE_FILE(l);
  TempDir tmp;
  const auto res = RunCli("stereo " + l + " " + r + " --dmin 0 --dmax 63 --tile 200 --out " +
                          (tmp / "d.tif") + " --confidence " + (tmp / "c.tif"));
  ASSERT_EQ(res.exit_code, 0) << res.out;
  auto ds = core::Dataset::Open(tmp / "d.tif");
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ(ds->data_type(), "Float32");
  EXPECT_EQ(ds->width(), 450);
  EXPECT_EQ(ds->height(), 375);
  const auto d = ReadBand(tmp / "d.tif");
  const double bad2 = Bad2(d);
  std::printf("stereo CLI, 200-px tiles: bad2 %.4f\n", bad2);
  EXPECT_LT(bad2, 0.08);
  const auto c = ReadBand(tmp / "c.tif");
  int64_t inside = 0;
  for (size_t i = 0; i < c.size(); ++i) {
    inside += c.data()[i] >= 0 && c.data()[i] <= 1 ? 1 : 0;
    if (!std::isfinite(d.data()[i])) EXPECT_EQ(c.data()[i], 0.0f);
  }
  EXPECT_EQ(inside, static_cast<int64_t>(c.size()));

  const auto peer = RunCli("stereo " + l + " " + r +
                           " --dmin 0 --dmax 63 --matcher opencv-sgbm "
                           "--out " +
                           (tmp / "o.tif"));
  ASSERT_EQ(peer.exit_code, 0) << peer.out;
  EXPECT_GT(Bad2(ReadBand(tmp / "o.tif")), bad2);  // OpenCV MODE_HH is the weaker matcher here
}

TEST(StereoCommand, BadInputsFailWithClearMessages) {
  const std::string l = DataPath("middlebury-cones/Cones_LEFT.tif");
  SAT2DSM_REQUIRE_FILE(l);
  TempDir tmp;
  core::InitGdal();
  const std::string small = tmp / "small.tif", flat = tmp / "flat.tif";
  ASSERT_TRUE(core::WriteGeoTiff(small, core::Raster<float>(100, 80, 3.0f), {}).ok());
  ASSERT_TRUE(core::WriteGeoTiff(flat, core::Raster<float>(450, 375, 9.0f), {}).ok());
  const std::string out = " --out " + (tmp / "d.tif");

  auto r = RunCli("stereo " + l + " " + l + " --dmin 10 --dmax 5" + out);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out,
            "error: sgm options: dmin (10) is larger than dmax (5); give a range with dmin <= "
            "dmax\n");
  r = RunCli("stereo " + l + " " + small + " --dmin 0 --dmax 5" + out);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: left image '" + l + "' is 450x375 but right image '" + small +
                       "' is 100x80: a rectified pair must have the same size; resample both "
                       "onto one epipolar grid\n");
  r = RunCli("stereo " + l + " " + flat + " --dmin 0 --dmax 5" + out);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: right image '" + flat +
                       "' is flat (every pixel is 9.000000): there is no texture to match\n");
  r = RunCli("stereo " + l + " " + l + " --dmin 500 --dmax 600" + out);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out, "error: disparity range [500, 600] leaves no overlap between '" + l + "' and '" +
                       l + "' (450 px wide; right x = left x - d); check --dmin/--dmax\n");
  r = RunCli("stereo " + l + " " + l + " --dmin 0 --dmax 5 --matcher opencv-sgbm --confidence " +
             (tmp / "c.tif") + out);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(r.out,
            "error: --confidence is only available with --matcher sgm (OpenCV StereoSGBM gives "
            "no confidence)\n");
  EXPECT_FALSE(std::filesystem::exists(tmp / "d.tif"));
}

}  // namespace
}  // namespace sat2dsm

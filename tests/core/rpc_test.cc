// RPC camera against GDAL's own results on real vendor RPCs.
#include "core/rpc.h"

#include <gtest/gtest.h>

#include <fstream>
#include <random>
#include <sstream>

#include "core/rpc_io.h"
#include "tests/test_support.h"

namespace sat2dsm::core {
namespace {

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

TEST(Rpc, PleiadesPairMatchesGdalVectors) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/pair/img_01.tif");
  SAT2DSM_REQUIRE_FILE(img);
  Result<RpcCamera> cam = LoadRpcCamera(img);
  ASSERT_TRUE(cam.ok()) << cam.message();
  const auto rows =
      ReadVectors(sat2dsm::testing::DataPath("rpc-formats/gdal-vectors/s2p_input_pair_img_01.csv"));
  ASSERT_GT(rows.size(), 100u);
  for (const VectorRow& r : rows) {
    if (r.ground_to_image) {
      const Eigen::Vector2d p = cam->Project(r.lon, r.lat, r.h);
      EXPECT_NEAR(p.x(), r.col, 1e-6);
      EXPECT_NEAR(p.y(), r.row, 1e-6);
    } else {
      const LocalizeResult g = cam->Localize(r.col, r.row, r.h);
      ASSERT_TRUE(g.converged);
      EXPECT_NEAR(g.lon, r.lon, 1e-8);
      EXPECT_NEAR(g.lat, r.lat, 1e-8);
    }
  }
}

TEST(Rpc, RoundTripAndVectorisedProjectionAgree) {
  const std::string img = sat2dsm::testing::DataPath("pleiades-s2p/triplet/img_02.tif");
  SAT2DSM_REQUIRE_FILE(img);
  RpcCamera cam = LoadRpcCamera(img).value();
  cam.set_correction(ImageCorrection::Shift(2.5, -1.25));
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  const auto& c = cam.coefficients();
  const int n = 1000;
  std::vector<double> col(n), row(n), h(n), lon(n), lat(n), pc(n), pr(n);
  std::vector<uint8_t> ok(n);
  for (int i = 0; i < n; ++i) {
    col[i] = c.samp_off + c.samp_scale * (2 * u(rng) - 1);
    row[i] = c.line_off + c.line_scale * (2 * u(rng) - 1);
    h[i] = c.height_off + c.height_scale * (2 * u(rng) - 1) * 0.5;
  }
  ASSERT_EQ(cam.Localize(col.data(), row.data(), h.data(), n, lon.data(), lat.data(), ok.data()),
            0u);
  cam.Project(lon.data(), lat.data(), h.data(), n, pc.data(), pr.data());
  for (int i = 0; i < n; ++i) {
    EXPECT_NEAR(pc[i], col[i], 1e-6);
    EXPECT_NEAR(pr[i], row[i], 1e-6);
    const Eigen::Vector2d s = cam.Project(lon[i], lat[i], h[i]);
    // Same maths, different instruction order (SIMD, FMA): equal to far below a pixel.
    EXPECT_NEAR(s.x(), pc[i], 1e-9);
    EXPECT_NEAR(s.y(), pr[i], 1e-9);
  }
}

}  // namespace
}  // namespace sat2dsm::core

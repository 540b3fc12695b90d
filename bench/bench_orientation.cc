// Orientation timings: tie points per image pair (SIFT and ORB, default 4 x 4 windows) and the
// bias bundle adjustment (shift and affine) on the real Pleiades pair and triplet.
// Run: build-orient/bin/bench_orientation   (plain main; one line per measurement)
#include <chrono>
#include <cstdio>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_io.h"
#include "stages/orientation/bundle_adjustment.h"
#include "stages/orientation/tie_points.h"

namespace {

using namespace sat2dsm;
using orientation::FeatureType;

std::string Data(const std::string& rel) {
  const char* env = std::getenv("SAT2DSM_TEST_DATA");
  return (env ? std::string(env) : std::string(SAT2DSM_TEST_DATA_DEFAULT)) + "/" + rel;
}

double Cpu() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

void RunScene(const std::string& label, const std::vector<std::string>& rel) {
  std::vector<core::Dataset> ds;
  std::vector<core::RpcCamera> cams;
  for (const std::string& r : rel) {
    ds.push_back(core::Dataset::Open(Data(r)).value());
    cams.push_back(core::LoadRpcCamera(Data(r)).value());
  }
  for (FeatureType f : {FeatureType::kSift, FeatureType::kOrb}) {
    orientation::TiePointOptions o;
    o.feature = f;
    std::vector<orientation::PairTiePoints> pairs;
    for (size_t i = 0; i < rel.size(); ++i) {
      for (size_t j = i + 1; j < rel.size(); ++j) {
        const double c0 = Cpu();
        orientation::PairTiePoints p = orientation::MatchPair(ds[i], cams[i], ds[j], cams[j], o);
        p.image1 = static_cast<int>(i);
        p.image2 = static_cast<int>(j);
        std::printf(
            "%s %s tie points %zu-%zu: %zu matches, %d/%d windows, %d hypotheses, wall "
            "%.2f s, cpu %.2f s\n",
            label.c_str(), orientation::FeatureTypeName(f).c_str(), i, j, p.matches.size(),
            p.windows_matched, p.windows, p.hypotheses_tried, p.seconds, Cpu() - c0);
        pairs.push_back(std::move(p));
      }
    }
    std::vector<orientation::ViewInput> views;
    for (size_t i = 0; i < rel.size(); ++i)
      views.push_back({&cams[i], ds[i].width(), ds[i].height(), rel[i]});
    for (orientation::BiasModel m :
         {orientation::BiasModel::kShift, orientation::BiasModel::kAffine}) {
      orientation::BundleOptions bo;
      bo.model = m;
      const double c0 = Cpu();
      const orientation::BundleResult r = orientation::AdjustBundle(views, pairs, bo);
      std::printf(
          "%s %s adjustment %s: %d tie points, %d iterations, wall %.3f s, cpu %.3f s, "
          "residual rms %.3f -> %.3f px\n",
          label.c_str(), orientation::FeatureTypeName(f).c_str(), orientation::Name(m).c_str(),
          r.tie_points, r.iterations, r.seconds, Cpu() - c0, r.before.rms_px, r.after.rms_px);
    }
  }
}

}  // namespace

int main() {
  core::InitGdal();
  core::SetLogLevel(core::LogLevel::kWarn);
  RunScene("pair", {"pleiades-s2p/pair/img_01.tif", "pleiades-s2p/pair/img_02.tif"});
  RunScene("triplet", {"pleiades-s2p/triplet/img_01.tif", "pleiades-s2p/triplet/img_02.tif",
                       "pleiades-s2p/triplet/img_03.tif"});
  return 0;
}

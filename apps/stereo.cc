// sat2dsm stereo LEFT RIGHT: dense disparity of a rectified pair (our SGM or OpenCV StereoSGBM),
// for users and for the benchmarks. Output: float32 GeoTIFF, right x = left x - d, NaN invalid.
#include <tbb/global_control.h>

#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <string>

#include "apps/commands.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "stages/sgm/opencv_sgbm.h"
#include "stages/sgm/sgm.h"

namespace sat2dsm::apps {

namespace {

struct StereoArgs {
  std::string left, right, out, confidence;
  std::string matcher = "sgm";
  std::string opencv_mode = "hh";
  int opencv_block = 5;
  int tile = 512;
  int threads = 0;
  bool no_subpixel = false;
  std::string subpixel_fit = stages::sgm::SubpixelFitName(stages::sgm::SgmOptions{}.subpixel_fit);
  stages::sgm::SgmOptions sgm;
};

core::Dataset OpenInput(const std::string& path, const std::string& what) {
  auto ds = core::Dataset::Open(path);
  if (!ds.ok()) throw core::Error(what + " image: " + ds.message());
  return std::move(ds).value();
}

std::map<std::string, std::string> Provenance(const StereoArgs& a) {
  const auto& o = a.sgm;
  std::map<std::string, std::string> m = {
      {"SAT2DSM_COMMAND", "stereo"},
      {"SAT2DSM_LEFT", a.left},
      {"SAT2DSM_RIGHT", a.right},
      {"SAT2DSM_MATCHER", a.matcher},
      {"SAT2DSM_DMIN", std::to_string(o.dmin)},
      {"SAT2DSM_DMAX", std::to_string(o.dmax)},
      {"SAT2DSM_CONVENTION", "right x = left x - d; NaN = no disparity"},
  };
  if (a.matcher == "sgm") {
    m["SAT2DSM_SGM"] =
        "census " + std::to_string(o.census_width) + "x" + std::to_string(o.census_height) +
        ", paths " + std::to_string(o.num_paths) + ", p1 " + std::to_string(o.p1) + ", p2 " +
        std::to_string(o.p2) + ", p2_gradient_scale " + std::to_string(o.p2_gradient_scale) +
        ", levels " + std::to_string(o.Levels()) + ", refine_radius " +
        std::to_string(o.refine_radius) + ", halo " + std::to_string(o.aggregation_halo) +
        ", lr_max_diff " + std::to_string(o.lr_max_diff) + ", subpixel " +
        (o.subpixel ? a.subpixel_fit : "no") + ", speckle " + std::to_string(o.speckle_window) +
        "/" + std::to_string(o.speckle_range) + ", tile " + std::to_string(a.tile);
  } else {
    m["SAT2DSM_OPENCV"] = "mode " + a.opencv_mode + ", block " + std::to_string(a.opencv_block);
  }
  return m;
}

int RunStereo(StereoArgs& a) {
  if (a.no_subpixel) a.sgm.subpixel = false;
  a.sgm.subpixel_fit = stages::sgm::ParseSubpixelFit(a.subpixel_fit, "--subpixel-fit");
  core::InitGdal();
  std::unique_ptr<tbb::global_control> limit;
  if (a.threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                  a.threads);
  const core::Dataset left_ds = OpenInput(a.left, "left");
  const core::Dataset right_ds = OpenInput(a.right, "right");
  core::Raster<float> left = left_ds.ReadFloat(left_ds.full_window(), core::kLuminanceBand);
  core::Raster<float> right = right_ds.ReadFloat(right_ds.full_window(), core::kLuminanceBand);
  // Scene-wide checks and radiometry, once for the pair, before any tile.
  if (core::Status s = stages::sgm::CheckPair(a.sgm, left, right, a.left, a.right); !s.ok())
    throw core::Error(s.message());
  const core::Raster<float> left_raw = left;
  stages::sgm::StretchPair(&left, &right);

  const auto t0 = std::chrono::steady_clock::now();
  core::Raster<float> disparity, confidence;
  const bool want_conf = !a.confidence.empty();
  if (a.matcher == "sgm") {
    auto stats = stages::sgm::MatchPair(a.sgm, left, right, a.tile, &disparity,
                                        want_conf ? &confidence : nullptr, a.left, a.right);
    if (!stats.ok()) throw core::Error(stats.message());
    core::LogInfo(
        "stereo",
        "sgm: {} tiles, {} levels, {:.1f} M disparity evaluations, peak {:.1f} MiB per tile",
        stats->tiles, a.sgm.Levels(), stats->evaluations / 1e6, stats->peak_tile_bytes / 1048576.0);
  } else {
    if (want_conf)
      throw core::Error(
          "--confidence is only available with --matcher sgm (OpenCV StereoSGBM "
          "gives no confidence)");
    stages::sgm::OpenCvSgbmOptions o;
    o.dmin = a.sgm.dmin;
    o.dmax = a.sgm.dmax;
    o.mode = a.opencv_mode == "sgbm"   ? stages::sgm::OpenCvSgbmOptions::Mode::kSgbm
             : a.opencv_mode == "3way" ? stages::sgm::OpenCvSgbmOptions::Mode::k3Way
                                       : stages::sgm::OpenCvSgbmOptions::Mode::kHH;
    o.block_size = a.opencv_block;
    o.speckle_window = a.sgm.speckle_window;
    o.speckle_range = static_cast<int>(std::lround(a.sgm.speckle_range));
    o.disp12_max_diff = a.sgm.lr_max_diff;
    if (core::Status s = stages::sgm::MatchOpenCvSgbm(o, left, right, &disparity); !s.ok())
      throw core::Error(s.message());
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  // Left pixels flagged as nodata in the input have no disparity.
  if (const auto nd = left_ds.nodata(); nd) {
    for (size_t i = 0; i < disparity.size(); ++i)
      if (left_raw.data()[i] == static_cast<float>(*nd)) {
        disparity.data()[i] = std::numeric_limits<float>::quiet_NaN();
        if (want_conf) confidence.data()[i] = 0;
      }
  }
  size_t valid = 0;
  for (float d : disparity.values()) valid += std::isfinite(d) ? 1 : 0;

  core::GeoTiffOptions go;
  if (left_ds.has_geotransform()) go.transform = left_ds.geotransform();
  go.wkt = left_ds.projection_wkt();
  go.nodata = std::numeric_limits<double>::quiet_NaN();
  go.metadata = Provenance(a);
  if (core::Status s = core::WriteGeoTiff(a.out, disparity, go); !s.ok())
    throw core::Error("--out " + a.out + ": " + s.message());
  if (want_conf) {
    core::GeoTiffOptions gc = go;
    gc.nodata.reset();
    gc.metadata["SAT2DSM_CONFIDENCE"] = "0..1, 1 - best / second best aggregated cost; 0 invalid";
    if (core::Status s = core::WriteGeoTiff(a.confidence, confidence, gc); !s.ok())
      throw core::Error("--confidence " + a.confidence + ": " + s.message());
  }
  const double evals =
      static_cast<double>(left.width()) * left.height() * (a.sgm.dmax - a.sgm.dmin + 1);
  core::LogInfo("stereo",
                "{}: {}x{} px, range [{}, {}], {:.2f} s ({:.0f} M W*H*D/s), {:.1f}% valid -> {}",
                a.matcher, left.width(), left.height(), a.sgm.dmin, a.sgm.dmax, seconds,
                evals / seconds / 1e6, 100.0 * valid / disparity.size(), a.out);
  return 0;
}

}  // namespace

void RegisterStereoCommand(CLI::App& app, CommandContext& ctx) {
  auto args = std::make_shared<StereoArgs>();
  CLI::App* sub = app.add_subcommand(
      "stereo", "dense disparity of a rectified pair (right x = left x - d, NaN invalid)");
  auto& o = args->sgm;
  sub->add_option("LEFT", args->left, "left rectified image (GDAL-readable, 8/16 bit, grey or RGB)")
      ->required();
  sub->add_option("RIGHT", args->right, "right rectified image, same size as LEFT")->required();
  sub->add_option("--dmin", o.dmin, "smallest disparity, pixels")->required();
  sub->add_option("--dmax", o.dmax, "largest disparity, pixels (inclusive)")->required();
  sub->add_option("--out", args->out, "output float32 GeoTIFF of left-image disparities")
      ->required();
  sub->add_option("--confidence", args->confidence, "optional float32 GeoTIFF of confidence 0..1");
  sub->add_option("--matcher", args->matcher, "sgm (ours) or opencv-sgbm")
      ->check(CLI::IsMember({"sgm", "opencv-sgbm"}))
      ->capture_default_str();
  sub->add_option("--paths", o.num_paths, "SGM aggregation paths: 4, 8 or 16")
      ->capture_default_str();
  sub->add_option("--census-width", o.census_width, "census window width, pixels (odd)")
      ->capture_default_str();
  sub->add_option("--census-height", o.census_height, "census window height, pixels (odd)")
      ->capture_default_str();
  sub->add_option("--p1", o.p1, "penalty of a 1-px disparity step, census bits")
      ->capture_default_str();
  sub->add_option("--p2", o.p2, "penalty of larger steps on flat intensity, census bits")
      ->capture_default_str();
  sub->add_option("--p2-gradient-scale", o.p2_gradient_scale,
                  "grey levels (after stretching to 0..255) halving P2 at an edge; 0 = fixed P2")
      ->capture_default_str();
  sub->add_option("--levels", o.pyramid_levels,
                  "pyramid levels: -1 auto from the range, 0 = full range at full resolution")
      ->capture_default_str();
  sub->add_option("--refine-radius", o.refine_radius,
                  "pixels added around the range narrowed from the coarser level")
      ->capture_default_str();
  sub->add_option("--halo", o.aggregation_halo, "context around each tile, pixels")
      ->capture_default_str();
  sub->add_option("--lr-max-diff", o.lr_max_diff, "left-right check tolerance, pixels; -1 = off")
      ->capture_default_str();
  sub->add_flag("--no-subpixel", args->no_subpixel, "integer disparities only");
  sub->add_option("--subpixel-fit", args->subpixel_fit,
                  "sub-pixel fit on the aggregated costs: equiangular (the V) or parabola")
      ->check(CLI::IsMember({"equiangular", "parabola"}))
      ->capture_default_str();
  sub->add_option("--speckle-window", o.speckle_window,
                  "largest removed blob, pixels; 0 = no speckle removal")
      ->capture_default_str();
  sub->add_option("--speckle-range", o.speckle_range, "disparity step inside a blob, pixels")
      ->capture_default_str();
  sub->add_option("--tile", args->tile, "tile size, pixels (0 = one tile)")->capture_default_str();
  sub->add_option("--threads", args->threads, "worker threads (0 = all cores)")
      ->capture_default_str();
  sub->add_option("--opencv-mode", args->opencv_mode, "opencv-sgbm only: hh, sgbm or 3way")
      ->check(CLI::IsMember({"hh", "sgbm", "3way"}))
      ->capture_default_str();
  sub->add_option("--opencv-block", args->opencv_block, "opencv-sgbm only: block size, pixels")
      ->capture_default_str();
  SetRunner(sub, ctx, [args] { return RunStereo(*args); });
}

}  // namespace sat2dsm::apps

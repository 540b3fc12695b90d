// OpenCV StereoSGBM behind the same raster interface: the peer our SGM is measured against, and
// the `--matcher opencv-sgbm` choice of `sat2dsm stereo`.
#pragma once

#include <opencv2/calib3d.hpp>
#include <string>

#include "core/raster.h"
#include "core/status.h"

namespace sat2dsm::stages::sgm {

struct OpenCvSgbmOptions {
  int dmin = 0;   // pixels; right x = left x - d
  int dmax = 64;  // pixels, inclusive (OpenCV's count is rounded up to a multiple of 16)
  enum class Mode { kHH, kSgbm, k3Way };
  Mode mode = Mode::kHH;     // kHH: full 8 paths; kSgbm: 5 paths single pass; k3Way: 3-way
  int block_size = 5;        // matching block, pixels (odd)
  int p1 = -1;               // -1: OpenCV's usual 8 * block_size^2
  int p2 = -1;               // -1: 32 * block_size^2
  int disp12_max_diff = 1;   // left-right check, pixels
  int uniqueness_ratio = 5;  // percent
  int speckle_window = 100;  // pixels
  int speckle_range = 2;     // pixels
  int pre_filter_cap = 63;

  core::Status Validate() const;
};

// A configured StereoSGBM kept across calls (OpenCV reuses its internal buffers then).
class OpenCvSgbm {
 public:
  explicit OpenCvSgbm(const OpenCvSgbmOptions& options);
  // Inputs are grey values in about 0..255 (StretchPair), rounded to 8 bits. Output has the
  // input's size, NaN where OpenCV reports no disparity.
  core::Status Match(const core::Raster<float>& left, const core::Raster<float>& right,
                     core::Raster<float>* disparity);

 private:
  OpenCvSgbmOptions options_;
  cv::Ptr<cv::StereoSGBM> sgbm_;
};

// One-shot form of OpenCvSgbm::Match.
core::Status MatchOpenCvSgbm(const OpenCvSgbmOptions& options, const core::Raster<float>& left,
                             const core::Raster<float>& right, core::Raster<float>* disparity);

}  // namespace sat2dsm::stages::sgm

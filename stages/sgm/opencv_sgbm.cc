// OpenCV StereoSGBM adaptor.
#include "stages/sgm/opencv_sgbm.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

namespace sat2dsm::stages::sgm {

using core::Raster;
using core::Status;

Status OpenCvSgbmOptions::Validate() const {
  if (dmin > dmax)
    return Status::Failure("opencv-sgbm options: dmin (" + std::to_string(dmin) +
                           ") is larger than dmax (" + std::to_string(dmax) +
                           "); give a range with dmin <= dmax");
  if (block_size < 1 || block_size % 2 == 0)
    return Status::Failure("opencv-sgbm options: block_size must be odd and >= 1 (got " +
                           std::to_string(block_size) + ")");
  return Status::Ok();
}

namespace {
cv::Mat ToGrey8(const Raster<float>& r) {
  cv::Mat m(static_cast<int>(r.height()), static_cast<int>(r.width()), CV_8U);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x)
      m.at<uint8_t>(y, x) = static_cast<uint8_t>(std::clamp(std::lround(r(x, y)), 0L, 255L));
  return m;
}
}  // namespace

OpenCvSgbm::OpenCvSgbm(const OpenCvSgbmOptions& o) : options_(o) {
  o.Validate().ThrowIfError();
  const int num = (o.dmax - o.dmin + 1 + 15) / 16 * 16;
  const int area = o.block_size * o.block_size;
  const int mode = o.mode == OpenCvSgbmOptions::Mode::kHH     ? cv::StereoSGBM::MODE_HH
                   : o.mode == OpenCvSgbmOptions::Mode::kSgbm ? cv::StereoSGBM::MODE_SGBM
                                                              : cv::StereoSGBM::MODE_SGBM_3WAY;
  sgbm_ = cv::StereoSGBM::create(o.dmin, num, o.block_size, o.p1 >= 0 ? o.p1 : 8 * area,
                                 o.p2 >= 0 ? o.p2 : 32 * area, o.disp12_max_diff, o.pre_filter_cap,
                                 o.uniqueness_ratio, o.speckle_window, o.speckle_range, mode);
}

Status OpenCvSgbm::Match(const Raster<float>& left, const Raster<float>& right,
                         Raster<float>* disparity) {
  const OpenCvSgbmOptions& o = options_;
  if (left.width() != right.width() || left.height() != right.height())
    return Status::Failure("opencv-sgbm: left and right images must have the same size");
  cv::Mat d16;
  sgbm_->compute(ToGrey8(left), ToGrey8(right), d16);
  *disparity = Raster<float>(left.window());
  const int16_t invalid = static_cast<int16_t>((o.dmin - 1) * 16);
  for (int y = 0; y < d16.rows; ++y)
    for (int x = 0; x < d16.cols; ++x) {
      const int16_t v = d16.at<int16_t>(y, x);
      const float d = v / 16.0f;
      (*disparity)(x, y) =
          (v == invalid || d > o.dmax || d < o.dmin) ? std::numeric_limits<float>::quiet_NaN() : d;
    }
  return Status::Ok();
}

Status MatchOpenCvSgbm(const OpenCvSgbmOptions& o, const Raster<float>& left,
                       const Raster<float>& right, Raster<float>* disparity) {
  if (Status s = o.Validate(); !s.ok()) return s;
  OpenCvSgbm matcher(o);
  return matcher.Match(left, right, disparity);
}

}  // namespace sat2dsm::stages::sgm

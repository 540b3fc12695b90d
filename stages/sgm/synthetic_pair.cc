// Synthetic rectified pair: truth at left pixels from the fixed point x_r = x - dR(x_r, y).
#include "stages/sgm/synthetic_pair.h"

#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

namespace sat2dsm::stages::sgm {

SyntheticPair MakeSyntheticPair(int w, int h, unsigned seed, double base, double amplitude) {
  const int pad = static_cast<int>(base + amplitude + 0.02 * w) + 16;
  cv::Mat noise(h, w + 2 * pad, CV_32F);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0, 255);
  for (int y = 0; y < noise.rows; ++y)
    for (int x = 0; x < noise.cols; ++x) noise.at<float>(y, x) = u(rng);
  cv::GaussianBlur(noise, noise, cv::Size(0, 0), 1.2);
  cv::normalize(noise, noise, 0, 255, cv::NORM_MINMAX);
  auto disp_right = [&](double x, double y) {
    return base + amplitude * std::sin(2 * M_PI * x / 170.0) * std::cos(2 * M_PI * y / 130.0) +
           0.02 * x;
  };
  cv::Mat mapx_l(h, w, CV_32F), mapx_r(h, w, CV_32F), mapy(h, w, CV_32F);
  SyntheticPair p;
  p.truth = core::Raster<float>(w, h);
  p.mask = core::Raster<float>(w, h, 1.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      mapx_l.at<float>(y, x) = static_cast<float>(x + pad);
      mapx_r.at<float>(y, x) = static_cast<float>(x + pad + disp_right(x, y));
      mapy.at<float>(y, x) = static_cast<float>(y);
      double xr = x - base;
      for (int it = 0; it < 50; ++it) xr = x - disp_right(xr, y);
      p.truth(x, y) = static_cast<float>(x - xr);
      if (xr < 2) p.mask(x, y) = 0;
    }
  cv::Mat l, r;
  cv::remap(noise, l, mapx_l, mapy, cv::INTER_CUBIC);
  cv::remap(noise, r, mapx_r, mapy, cv::INTER_CUBIC);
  p.left = core::Raster<float>(w, h);
  p.right = core::Raster<float>(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      p.left(x, y) = l.at<float>(y, x);
      p.right(x, y) = r.at<float>(y, x);
    }
  return p;
}

}  // namespace sat2dsm::stages::sgm

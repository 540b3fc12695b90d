// Tie points between two overlapping RPC images: windows of image 2 are resampled into image 1's
// geometry through the ground at a height hypothesis, features are matched there, filtered by the
// RPC epipolar constraint (1-D RANSAC on the cross-epipolar distance), and mapped back to the
// original pixel grids (GDAL convention).
#pragma once

#include <Eigen/Core>
#include <Eigen/QR>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/status.h"

namespace sat2dsm::orientation {

enum class FeatureType { kSift, kOrb, kAkaze };
// "sift", "orb", "akaze"; throws core::Error naming `option` for anything else.
FeatureType ParseFeatureType(const std::string& name, const std::string& option);
std::string FeatureTypeName(FeatureType f);

struct TiePointOptions {
  FeatureType feature = FeatureType::kSift;
  int window_size = 320;    // pixels of image 1: side of one matching window
  int margin = 80;          // pixels: search margin around a window (height error + RPC bias)
  int max_grid = 4;         // at most max_grid x max_grid windows spread over the overlap
  int max_features = 2000;  // features detected per window and image
  // Features are detected on the windows reduced by this factor (1 or 2; area average) and
  // mapped back to full-resolution pixels. SIFT doubles its input first, so 2 drops only its
  // finest octave: a quarter of its pyramid.
  int detect_downsample = 1;
  double ratio = 0.8;                // Lowe's ratio test
  double ransac_threshold_px = 0.5;  // cross-epipolar consistency inside a window, image 2 px
  double pair_threshold_px = 0.5;    // floor of the pair-wide cross-epipolar outlier test, px
  int min_window_inliers = 8;        // a window with fewer consistent matches gives none
  int max_matches_per_window = 150;  // best (lowest ratio) inliers kept per window
  int max_height_hypotheses = 15;    // heights tried per window before giving up on it
  double percentile_low = 1.0, percentile_high = 99.0;  // 8-bit stretch per window, percent
  // Prior mean scene height in metres for the first window; NaN = the RPC's height offset.
  double prior_height = core::kNaN;

  core::Status Validate() const;
};

struct TieMatch {
  Eigen::Vector2d p1, p2;        // GDAL pixel coordinates in image 1 and image 2
  double height = core::kNaN;    // metres, from the uncorrected RPCs
  double cross_px = core::kNaN;  // signed cross-epipolar distance with the uncorrected RPCs
  float ratio = 1;               // descriptor distance ratio (lower = more distinctive)
};

struct PairTiePoints {
  int image1 = 0, image2 = 0;  // indices in the caller's image list
  std::vector<TieMatch> matches;
  core::Window overlap;  // the overlap in image 1 pixels (empty: none)
  int windows = 0, windows_matched = 0, hypotheses_tried = 0;
  int raw_matches = 0;                  // ratio-test survivors before the geometric filters
  double median_cross_px = core::kNaN;  // median cross-epipolar distance of the kept matches
  double seconds = 0;
};

// Overlap of image 1 with image 2 in image 1's pixels: the bounding box of image 1 points whose
// ground point at `height` falls inside image 2. Empty when they do not overlap.
core::Window OverlapInImage1(const core::RpcCamera& cam1, int64_t w1, int64_t h1,
                             const core::RpcCamera& cam2, int64_t w2, int64_t h2, double height);

// The two nearest rows of `b` (Euclidean) for every row of `a` (CV_32F descriptors, e.g. SIFT's),
// as cv::BFMatcher(NORM_L2).knnMatch(a, b, out, 2) gives them (queryIdx, trainIdx, distance; every
// row's entry is empty when `b` has fewer than 2 rows). One matrix product (Eigen) per block of
// rows shortlists 4 candidates per row by |a|^2 + |b|^2 - 2 a.b, and their distances are then
// computed as BFMatcher computes them, so the result is BFMatcher's unless a float's rounding in
// the product pushes one of the two nearest out of the shortlist.
std::vector<std::vector<cv::DMatch>> TwoNearestL2(const cv::Mat& a, const cv::Mat& b);

// Matches one pair. Images are read through GDAL (band 1 / grey), any bit depth.
PairTiePoints MatchPair(const core::Dataset& image1, const core::RpcCamera& cam1,
                        const core::Dataset& image2, const core::RpcCamera& cam2,
                        const TiePointOptions& options);

}  // namespace sat2dsm::orientation

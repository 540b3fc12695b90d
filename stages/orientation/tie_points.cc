// Tie points between two RPC images (see tie_points.h).
#include "stages/orientation/tie_points.h"

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/core/hal/hal.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/log.h"
#include "stages/orientation/epipolar.h"

namespace sat2dsm::orientation {
namespace {

constexpr int kMapStep = 8;       // pixels between exactly mapped nodes of the resampling grid
constexpr int kMaskErosion = 12;  // pixels: no features this close to a resampling border

struct Features {
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
};

// Linear stretch of the valid pixels between two percentiles to 8 bits, so 11/12-bit data and
// different gains/offsets between dates look alike to the detector.
cv::Mat ToEightBit(const cv::Mat& grey, const cv::Mat& valid, double lo_pct, double hi_pct) {
  std::vector<float> v;
  v.reserve(grey.total());
  for (int y = 0; y < grey.rows; ++y) {
    const float* g = grey.ptr<float>(y);
    const uint8_t* m = valid.empty() ? nullptr : valid.ptr<uint8_t>(y);
    for (int x = 0; x < grey.cols; ++x)
      if ((!m || m[x]) && std::isfinite(g[x])) v.push_back(g[x]);
  }
  cv::Mat out(grey.size(), CV_8U, cv::Scalar(0));
  if (v.size() < 16) return out;
  auto pct = [&](double p) {
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * (v.size() - 1)));
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
    return static_cast<double>(v[k]);
  };
  const double lo = pct(lo_pct), hi = pct(hi_pct);
  const double scale = hi > lo ? 255.0 / (hi - lo) : 0.0;
  for (int y = 0; y < grey.rows; ++y) {
    const float* g = grey.ptr<float>(y);
    uint8_t* o = out.ptr<uint8_t>(y);
    for (int x = 0; x < grey.cols; ++x)
      o[x] = static_cast<uint8_t>(std::clamp((g[x] - lo) * scale, 0.0, 255.0) + 0.5);
  }
  return out;
}

cv::Ptr<cv::Feature2D> MakeDetector(const TiePointOptions& o) {
  switch (o.feature) {
    case FeatureType::kSift:
      // A low contrast threshold keeps features in low-texture areas; the ratio test and the
      // epipolar filter remove what that lets through.
      return cv::SIFT::create(o.max_features, 3, 0.02, 10, 1.6);
    case FeatureType::kOrb:
      return cv::ORB::create(o.max_features, 1.2f, 8, 31, 0, 2, cv::ORB::HARRIS_SCORE, 31, 10);
    case FeatureType::kAkaze:
      return cv::AKAZE::create(cv::AKAZE::DESCRIPTOR_MLDB, 0, 3, 0.0005f);
  }
  throw core::Error("internal: unknown feature type");
}

Features Detect(cv::Feature2D& detector, const cv::Mat& img8, const cv::Mat& mask, int max_features,
                int downsample) {
  Features f;
  // Reduced: the area average of downsample x downsample pixels; a reduced mask pixel is valid
  // only where all the pixels it covers are.
  cv::Mat img = img8, valid = mask;
  if (downsample > 1) {
    const cv::Size small(img8.cols / downsample, img8.rows / downsample);
    cv::resize(img8, img, small, 0, 0, cv::INTER_AREA);
    if (!mask.empty()) {
      cv::resize(mask, valid, small, 0, 0, cv::INTER_AREA);
      cv::threshold(valid, valid, 254, 255, cv::THRESH_BINARY);
    }
  }
  detector.detectAndCompute(img, valid, f.keypoints, f.descriptors);
  if (downsample > 1) {
    // Reduced pixel i covers pixels downsample i .. downsample i + downsample - 1 (centres at
    // integers): its centre is downsample i + (downsample - 1) / 2.
    const float off = 0.5f * static_cast<float>(downsample - 1);
    for (cv::KeyPoint& k : f.keypoints) {
      k.pt = k.pt * static_cast<float>(downsample) + cv::Point2f(off, off);
      k.size *= static_cast<float>(downsample);
    }
  }
  if (static_cast<int>(f.keypoints.size()) > max_features) {
    // AKAZE has no feature cap: keep the strongest.
    std::vector<int> idx(f.keypoints.size());
    for (size_t i = 0; i < idx.size(); ++i) idx[i] = static_cast<int>(i);
    std::sort(idx.begin(), idx.end(),
              [&](int a, int b) { return f.keypoints[a].response > f.keypoints[b].response; });
    idx.resize(max_features);
    Features g;
    g.descriptors = cv::Mat(max_features, f.descriptors.cols, f.descriptors.type());
    for (int i = 0; i < max_features; ++i) {
      g.keypoints.push_back(f.keypoints[idx[i]]);
      f.descriptors.row(idx[i]).copyTo(g.descriptors.row(i));
    }
    return g;
  }
  return f;
}

}  // namespace

std::vector<std::vector<cv::DMatch>> TwoNearestL2(const cv::Mat& a, const cv::Mat& b) {
  using Rows = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  std::vector<std::vector<cv::DMatch>> out(static_cast<size_t>(a.rows));
  if (a.empty() || b.rows < 2) return out;
  CV_Assert(a.type() == CV_32F && b.type() == CV_32F && a.cols == b.cols && a.isContinuous() &&
            b.isContinuous());
  const Eigen::Map<const Rows> ma(a.ptr<float>(), a.rows, a.cols);
  const Eigen::Map<const Rows> mb(b.ptr<float>(), b.rows, b.cols);
  const Eigen::VectorXf nb = mb.rowwise().squaredNorm();
  // The product's squared distances lose a few bits to cancellation (|a|^2 and |b|^2 are large
  // against the distance of a good match): they only shortlist kShort candidates per row, whose
  // distances are then computed as BFMatcher does (cv::hal::normL2Sqr_, the same function).
  constexpr int kShort = 4;
  constexpr int kBlock = 256;  // rows of `a` per product: 256 x 2000 floats stay in L2
  Rows dot;
  for (int r0 = 0; r0 < a.rows; r0 += kBlock) {
    const int nr = std::min(kBlock, a.rows - r0);
    dot.noalias() = ma.middleRows(r0, nr) * mb.transpose();
    for (int i = 0; i < nr; ++i) {
      const int row = r0 + i;
      const float na = ma.row(row).squaredNorm();
      const float* d = dot.row(i).data();
      // The kShort smallest approximate distances, ascending (insertion into a short list).
      std::array<float, kShort> q;
      std::array<int, kShort> idx;
      q.fill(std::numeric_limits<float>::infinity());
      idx.fill(-1);
      for (int j = 0; j < b.rows; ++j) {
        const float v = na + nb[j] - 2.0f * d[j];
        if (!(v < q[kShort - 1])) continue;
        int k = kShort - 1;
        for (; k > 0 && v < q[k - 1]; --k) q[k] = q[k - 1], idx[k] = idx[k - 1];
        q[k] = v, idx[k] = j;
      }
      std::vector<cv::DMatch> m;
      for (int k = 0; k < kShort && idx[k] >= 0; ++k)
        m.emplace_back(
            row, idx[k],
            std::sqrt(cv::hal::normL2Sqr_(a.ptr<float>(row), b.ptr<float>(idx[k]), a.cols)));
      std::sort(m.begin(), m.end(), [](const cv::DMatch& x, const cv::DMatch& y) {
        return x.distance < y.distance || (x.distance == y.distance && x.trainIdx < y.trainIdx);
      });
      if (m.size() > 2) m.resize(2);  // fewer only if distances are not numbers (NaN)
      out[static_cast<size_t>(row)] = std::move(m);
    }
  }
  return out;
}

namespace {

cv::Mat ReadWindow(const core::Dataset& ds, const core::Window& w) {
  core::Raster<float> r = ds.ReadFloat(w, core::kLuminanceBand, 0.0f);
  cv::Mat m(static_cast<int>(r.height()), static_cast<int>(r.width()), CV_32F);
  std::copy(r.data(), r.data() + r.size(), m.ptr<float>(0));
  return m;
}

// Largest consensus set of values within +-thr of a common value (exhaustive 1-D RANSAC over
// sorted values, i.e. the densest interval of width 2 thr). Returns the inlier flags.
std::vector<bool> ConsensusInterval(const std::vector<double>& v, double thr) {
  std::vector<int> order(v.size());
  for (size_t i = 0; i < v.size(); ++i) order[i] = static_cast<int>(i);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return v[a] < v[b]; });
  size_t best_lo = 0, best_n = 0;
  for (size_t lo = 0, hi = 0; lo < order.size(); ++lo) {
    while (hi < order.size() && v[order[hi]] - v[order[lo]] <= 2 * thr) ++hi;
    if (hi - lo > best_n) best_n = hi - lo, best_lo = lo;
  }
  std::vector<bool> in(v.size(), false);
  if (best_n == 0) return in;
  // Re-centre on the median of the densest interval so the band is symmetric.
  std::vector<double> members;
  for (size_t k = best_lo; k < best_lo + best_n; ++k) members.push_back(v[order[k]]);
  const double centre = members[members.size() / 2];
  for (size_t i = 0; i < v.size(); ++i) in[i] = std::abs(v[i] - centre) <= thr;
  return in;
}

double Median(std::vector<double> v) {
  if (v.empty()) return core::kNaN;
  const size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

struct WindowTry {
  std::vector<TieMatch> inliers;
  int raw = 0;
  bool valid = false;  // the hypothesis put the frame over image 2 at all
};

class PairMatcher {
 public:
  PairMatcher(const core::Dataset& im1, const core::RpcCamera& cam1, const core::Dataset& im2,
              const core::RpcCamera& cam2, const TiePointOptions& o)
      : im1_(im1), cam1_(cam1), im2_(im2), cam2_(cam2), o_(o), detector_(MakeDetector(o)) {
    h_min_ = std::max(cam1.min_height(), cam2.min_height());
    h_max_ = std::min(cam1.max_height(), cam2.max_height());
  }

  double h_min() const { return h_min_; }
  double h_max() const { return h_max_; }

  // Matches of image-1 window `w` against image 2 resampled at height `h` (metres).
  WindowTry TryHeight(const core::Window& w, const cv::Mat& img1_8, const Features& f1, double h) {
    WindowTry out;
    const core::Window frame = w.Expanded(o_.margin);
    const int fw = static_cast<int>(frame.width), fh = static_cast<int>(frame.height);
    // Exact mapping on a coarse grid of frame pixel centres, bilinear in between.
    const int nx = (fw - 1) / kMapStep + 2, ny = (fh - 1) / kMapStep + 2;
    std::vector<Eigen::Vector2d> node(static_cast<size_t>(nx) * ny);
    double bx0 = 1e300, by0 = 1e300, bx1 = -1e300, by1 = -1e300;
    for (int j = 0; j < ny; ++j) {
      for (int i = 0; i < nx; ++i) {
        const Eigen::Vector2d p1(frame.x0 + std::min(i * kMapStep, fw - 1) + 0.5,
                                 frame.y0 + std::min(j * kMapStep, fh - 1) + 0.5);
        const Eigen::Vector2d q = Map(p1, h);
        if (!q.allFinite()) return out;
        node[static_cast<size_t>(j) * nx + i] = q;
        bx0 = std::min(bx0, q.x()), by0 = std::min(by0, q.y());
        bx1 = std::max(bx1, q.x()), by1 = std::max(by1, q.y());
      }
    }
    const core::Window want{static_cast<int64_t>(std::floor(bx0)) - 3,
                            static_cast<int64_t>(std::floor(by0)) - 3,
                            static_cast<int64_t>(std::ceil(bx1 - bx0)) + 7,
                            static_cast<int64_t>(std::ceil(by1 - by0)) + 7};
    const core::Window read = want.Intersect(im2_.full_window());
    if (read.area() < 64 * 64) return out;
    out.valid = true;
    const cv::Mat src = ReadWindow(im2_, read);
    cv::Mat mapx(fh, fw, CV_32F), mapy(fh, fw, CV_32F);
    for (int y = 0; y < fh; ++y) {
      const int j = std::min(y / kMapStep, ny - 2);
      const double y0 = j * kMapStep, y1 = std::min((j + 1) * kMapStep, fh - 1);
      const double ty = y1 > y0 ? (y - y0) / (y1 - y0) : 0.0;
      float* mx = mapx.ptr<float>(y);
      float* my = mapy.ptr<float>(y);
      for (int x = 0; x < fw; ++x) {
        const int i = std::min(x / kMapStep, nx - 2);
        const double x0 = i * kMapStep, x1 = std::min((i + 1) * kMapStep, fw - 1);
        const double tx = x1 > x0 ? (x - x0) / (x1 - x0) : 0.0;
        const Eigen::Vector2d q =
            (1 - ty) * ((1 - tx) * node[j * nx + i] + tx * node[j * nx + i + 1]) +
            ty * ((1 - tx) * node[(j + 1) * nx + i] + tx * node[(j + 1) * nx + i + 1]);
        // GDAL coordinates of image 2 -> array index of `src` (pixel centres at integers).
        mx[x] = static_cast<float>(q.x() - 0.5 - read.x0);
        my[x] = static_cast<float>(q.y() - 0.5 - read.y0);
      }
    }
    cv::Mat resampled, valid(fh, fw, CV_8U);
    cv::remap(src, resampled, mapx, mapy, cv::INTER_CUBIC, cv::BORDER_CONSTANT, cv::Scalar(0));
    for (int y = 0; y < fh; ++y) {
      const float* mx = mapx.ptr<float>(y);
      const float* my = mapy.ptr<float>(y);
      uint8_t* v = valid.ptr<uint8_t>(y);
      for (int x = 0; x < fw; ++x)
        v[x] =
            (mx[x] >= 1 && my[x] >= 1 && mx[x] <= src.cols - 2 && my[x] <= src.rows - 2) ? 255 : 0;
    }
    const cv::Mat img2_8 = ToEightBit(resampled, valid, o_.percentile_low, o_.percentile_high);
    cv::Mat mask;
    cv::erode(valid, mask, cv::Mat(), cv::Point(-1, -1), kMaskErosion);
    const Features f2 = Detect(*detector_, img2_8, mask, o_.max_features, o_.detect_downsample);
    if (f1.keypoints.size() < 2 || f2.keypoints.size() < 2) return out;

    std::vector<std::vector<cv::DMatch>> knn;
    if (o_.feature == FeatureType::kSift) {
      knn = TwoNearestL2(f1.descriptors, f2.descriptors);
    } else {
      cv::BFMatcher matcher(cv::NORM_HAMMING);
      matcher.knnMatch(f1.descriptors, f2.descriptors, knn, 2);
    }
    std::vector<TieMatch> cand;
    std::vector<double> cross;
    for (const auto& m : knn) {
      if (m.size() < 2 || m[0].distance > o_.ratio * m[1].distance) continue;
      const cv::Point2f a = f1.keypoints[m[0].queryIdx].pt;
      const cv::Point2f b = f2.keypoints[m[0].trainIdx].pt;
      // Both in image-1 geometry: the displacement is height error plus bias.
      const Eigen::Vector2d p1(w.x0 + a.x + 0.5, w.y0 + a.y + 0.5);
      const Eigen::Vector2d f(frame.x0 + b.x + 0.5, frame.y0 + b.y + 0.5);
      if ((f - p1).cwiseAbs().maxCoeff() > o_.margin) continue;
      ++out.raw;
      const Eigen::Vector2d p2 = Map(f, h);
      const EpipolarFit e = FitEpipolar(cam1_, cam2_, p1, p2, h, 1e-6);
      if (!e.converged || e.height < h_min_ || e.height > h_max_) continue;
      TieMatch t;
      t.p1 = p1;
      t.p2 = p2;
      t.height = e.height;
      t.cross_px = e.cross_px;
      t.ratio = m[1].distance > 0 ? m[0].distance / m[1].distance : 0.f;
      cand.push_back(t);
      cross.push_back(e.cross_px);
    }
    const std::vector<bool> in = ConsensusInterval(cross, o_.ransac_threshold_px);
    for (size_t k = 0; k < cand.size(); ++k)
      if (in[k]) out.inliers.push_back(cand[k]);
    // Two features of image 1 matched to the same point of image 2 (or vice versa) are ambiguous.
    Dedupe(out.inliers);
    return out;
  }

 private:
  // Image-1 pixel (GDAL) at height h -> image-2 pixel through the ground.
  Eigen::Vector2d Map(const Eigen::Vector2d& p1, double h) const {
    const core::LocalizeResult g = cam1_.Localize(p1.x(), p1.y(), h, 1e-7);
    if (!g.converged) return Eigen::Vector2d::Constant(core::kNaN);
    return cam2_.Project(g.lon, g.lat, h);
  }

  static void Dedupe(std::vector<TieMatch>& v) {
    std::sort(v.begin(), v.end(),
              [](const TieMatch& a, const TieMatch& b) { return a.ratio < b.ratio; });
    std::vector<TieMatch> kept;
    for (const TieMatch& t : v) {
      bool dup = false;
      for (const TieMatch& k : kept)
        dup = dup || (k.p1 - t.p1).squaredNorm() < 0.25 || (k.p2 - t.p2).squaredNorm() < 0.25;
      if (!dup) kept.push_back(t);
    }
    v.swap(kept);
  }

  const core::Dataset& im1_;
  const core::RpcCamera& cam1_;
  const core::Dataset& im2_;
  const core::RpcCamera& cam2_;
  const TiePointOptions& o_;
  cv::Ptr<cv::Feature2D> detector_;
  double h_min_ = 0, h_max_ = 0;
};

}  // namespace

FeatureType ParseFeatureType(const std::string& name, const std::string& option) {
  if (name == "sift") return FeatureType::kSift;
  if (name == "orb") return FeatureType::kOrb;
  if (name == "akaze") return FeatureType::kAkaze;
  throw core::Error(option + ": unknown feature type '" + name + "'; use sift, orb or akaze");
}

std::string FeatureTypeName(FeatureType f) {
  switch (f) {
    case FeatureType::kSift:
      return "sift";
    case FeatureType::kOrb:
      return "orb";
    case FeatureType::kAkaze:
      return "akaze";
  }
  return "?";
}

core::Status TiePointOptions::Validate() const {
  if (window_size < 64)
    return core::Status::Failure("tie points: window_size must be >= 64 pixels, got " +
                                 std::to_string(window_size));
  if (margin < 8 || margin > 4 * window_size)
    return core::Status::Failure("tie points: margin must be in [8, 4 x window_size] pixels, got " +
                                 std::to_string(margin));
  if (max_grid < 1 || max_grid > 64)
    return core::Status::Failure("tie points: max_grid must be in [1, 64], got " +
                                 std::to_string(max_grid));
  if (!(ratio > 0 && ratio < 1))
    return core::Status::Failure("tie points: ratio must be in (0, 1)");
  if (!(ransac_threshold_px > 0) || !(pair_threshold_px > 0))
    return core::Status::Failure("tie points: thresholds must be > 0 pixels");
  if (min_window_inliers < 3)
    return core::Status::Failure("tie points: min_window_inliers must be >= 3");
  if (detect_downsample != 1 && detect_downsample != 2)
    return core::Status::Failure("tie points: detect_downsample must be 1 or 2, got " +
                                 std::to_string(detect_downsample));
  if (max_matches_per_window < 1 || max_features < 16 || max_height_hypotheses < 1)
    return core::Status::Failure(
        "tie points: max_matches_per_window, max_features (>= 16) and max_height_hypotheses "
        "must be positive");
  if (!(percentile_low >= 0 && percentile_low < percentile_high && percentile_high <= 100))
    return core::Status::Failure("tie points: need 0 <= percentile_low < percentile_high <= 100");
  return core::Status::Ok();
}

core::Window OverlapInImage1(const core::RpcCamera& cam1, int64_t w1, int64_t h1,
                             const core::RpcCamera& cam2, int64_t w2, int64_t h2, double height) {
  constexpr int kN = 33;
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (int j = 0; j < kN; ++j) {
    for (int i = 0; i < kN; ++i) {
      const double c = w1 * (i + 0.5) / kN, r = h1 * (j + 0.5) / kN;
      const core::LocalizeResult g = cam1.Localize(c, r, height, 1e-6);
      if (!g.converged) continue;
      const Eigen::Vector2d q = cam2.Project(g.lon, g.lat, height);
      if (!(q.x() >= 0 && q.y() >= 0 && q.x() <= w2 && q.y() <= h2)) continue;
      // Grow by half a sample spacing: the overlap edge lies between samples.
      x0 = std::min(x0, c - 0.5 * w1 / kN), x1 = std::max(x1, c + 0.5 * w1 / kN);
      y0 = std::min(y0, r - 0.5 * h1 / kN), y1 = std::max(y1, r + 0.5 * h1 / kN);
    }
  }
  if (x1 < x0) return {};
  const core::Window box{static_cast<int64_t>(std::floor(x0)), static_cast<int64_t>(std::floor(y0)),
                         static_cast<int64_t>(std::ceil(x1 - x0)),
                         static_cast<int64_t>(std::ceil(y1 - y0))};
  return box.Intersect({0, 0, w1, h1});
}

PairTiePoints MatchPair(const core::Dataset& image1, const core::RpcCamera& cam1,
                        const core::Dataset& image2, const core::RpcCamera& cam2,
                        const TiePointOptions& o) {
  o.Validate().ThrowIfError();
  const auto t0 = std::chrono::steady_clock::now();
  PairTiePoints out;
  PairMatcher pm(image1, cam1, image2, cam2, o);
  double h_guess = std::isfinite(o.prior_height)
                       ? o.prior_height
                       : 0.5 * (cam1.coefficients().height_off + cam2.coefficients().height_off);
  h_guess = std::clamp(h_guess, pm.h_min(), pm.h_max());
  // The overlap is the union over the height range: relief moves it.
  for (double h : {pm.h_min(), h_guess, pm.h_max()})
    out.overlap = out.overlap.Union(OverlapInImage1(cam1, image1.width(), image1.height(), cam2,
                                                    image2.width(), image2.height(), h));
  if (out.overlap.empty()) {
    out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return out;
  }
  // Grid of windows spread over the overlap, each window centred in its cell.
  const int gx = static_cast<int>(
      std::clamp<int64_t>((out.overlap.width + o.window_size - 1) / o.window_size, 1, o.max_grid));
  const int gy = static_cast<int>(
      std::clamp<int64_t>((out.overlap.height + o.window_size - 1) / o.window_size, 1, o.max_grid));
  cv::Ptr<cv::Feature2D> detector = MakeDetector(o);
  std::vector<double> found_heights;
  for (int cy = 0; cy < gy; ++cy) {
    for (int cx = 0; cx < gx; ++cx) {
      const double ccx = out.overlap.x0 + out.overlap.width * (cx + 0.5) / gx;
      const double ccy = out.overlap.y0 + out.overlap.height * (cy + 0.5) / gy;
      const core::Window w =
          core::Window{static_cast<int64_t>(ccx) - o.window_size / 2,
                       static_cast<int64_t>(ccy) - o.window_size / 2, o.window_size, o.window_size}
              .Intersect(image1.full_window());
      if (w.width < 64 || w.height < 64) continue;
      ++out.windows;
      const cv::Mat img1_8 =
          ToEightBit(ReadWindow(image1, w), cv::Mat(), o.percentile_low, o.percentile_high);
      const Features f1 = Detect(*detector, img1_8, cv::Mat(), o.max_features, o.detect_downsample);
      // Height hypotheses spaced so that consecutive ones move image 2 by one margin: the true
      // height is then within half a margin of parallax of one of them.
      const Eigen::Vector2d centre(w.x0 + w.width / 2.0, w.y0 + w.height / 2.0);
      const Eigen::Vector2d ppm = ParallaxPerMetre(cam1, cam2, centre, h_guess);
      if (!ppm.allFinite()) continue;
      const double step = o.margin / std::max(ppm.norm(), 1e-6);  // metres
      const double start = found_heights.empty() ? h_guess : Median(found_heights);
      std::vector<double> hyps{start};
      for (int k = 1; static_cast<int>(hyps.size()) < o.max_height_hypotheses; ++k) {
        const double up = start + k * step, down = start - k * step;
        if (up > pm.h_max() && down < pm.h_min()) break;
        if (up <= pm.h_max()) hyps.push_back(up);
        if (down >= pm.h_min() && static_cast<int>(hyps.size()) < o.max_height_hypotheses)
          hyps.push_back(down);
      }
      WindowTry best;
      double best_h = start;
      for (double h : hyps) {
        ++out.hypotheses_tried;
        WindowTry t = pm.TryHeight(w, img1_8, f1, h);
        if (t.inliers.size() > best.inliers.size()) best = std::move(t), best_h = h;
        if (static_cast<int>(best.inliers.size()) >= o.min_window_inliers) break;
      }
      if (static_cast<int>(best.inliers.size()) < o.min_window_inliers) {
        core::LogDebug("orientation", "window {} of {}: no consistent matches", cx + cy * gx,
                       gx * gy);
        continue;
      }
      // Re-centre the resampling on the window's own height: more of its features then fall
      // inside the margin.
      std::vector<double> hs;
      for (const TieMatch& t : best.inliers) hs.push_back(t.height);
      const double h_win = Median(hs);
      if (std::abs(h_win - best_h) > step / 8) {
        ++out.hypotheses_tried;
        WindowTry t = pm.TryHeight(w, img1_8, f1, h_win);
        if (t.inliers.size() >= best.inliers.size()) best = std::move(t);
      }
      out.raw_matches += best.raw;
      ++out.windows_matched;
      found_heights.push_back(h_win);
      if (static_cast<int>(best.inliers.size()) > o.max_matches_per_window)
        best.inliers.resize(o.max_matches_per_window);  // sorted by ratio
      out.matches.insert(out.matches.end(), best.inliers.begin(), best.inliers.end());
    }
  }
  // Pair-wide test: the cross-epipolar distance of a bias-affected pair varies smoothly (affine in
  // the image position); matches far from that plane are wrong even if locally consistent.
  for (int iter = 0; iter < 3 && out.matches.size() >= 6; ++iter) {
    Eigen::MatrixXd a(out.matches.size(), 3);
    Eigen::VectorXd b(out.matches.size());
    for (size_t k = 0; k < out.matches.size(); ++k) {
      a.row(k) << 1, out.matches[k].p1.x() / 1000.0, out.matches[k].p1.y() / 1000.0;
      b(k) = out.matches[k].cross_px;
    }
    const Eigen::Vector3d plane = a.colPivHouseholderQr().solve(b);
    const Eigen::VectorXd r = b - a * plane;
    std::vector<double> absr(r.size());
    for (Eigen::Index k = 0; k < r.size(); ++k) absr[k] = std::abs(r(k));
    const double thr = std::max(o.pair_threshold_px, 3 * 1.4826 * Median(absr));
    std::vector<TieMatch> kept;
    for (size_t k = 0; k < out.matches.size(); ++k)
      if (absr[k] <= thr) kept.push_back(out.matches[k]);
    const bool changed = kept.size() != out.matches.size();
    out.matches.swap(kept);
    if (!changed) break;
  }
  std::vector<double> cross;
  for (const TieMatch& t : out.matches) cross.push_back(t.cross_px);
  out.median_cross_px = Median(cross);
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

}  // namespace sat2dsm::orientation

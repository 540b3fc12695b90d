// SGM stage: accuracy against Middlebury truth and OpenCV StereoSGBM, a synthetic pair with known
// disparity, AVX2 == portable kernels, tiled == untiled with the halo-seam checks, bad inputs.
#include "stages/sgm/sgm.h"

#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <random>
#include <tuple>
#include <type_traits>
#include <vector>

#include "core/gdal_io.h"
#include "stages/sgm/opencv_sgbm.h"
#include "stages/sgm/sgm_kernels.h"
#include "stages/sgm/synthetic_pair.h"
#include "tests/test_support.h"

namespace sat2dsm::stages::sgm {
namespace {

using core::Raster;
using core::Window;

struct ErrorStats {
  double bad1 = 0, bad2 = 0;  // fraction of evaluated pixels with error > 1 px, > 2 px
  double valid = 0;           // fraction of evaluated pixels with a disparity
  double median_abs = 0;      // px, over valid evaluated pixels
  int64_t n = 0;
};

// Invalid (NaN) pixels count as errors, as in the Middlebury protocol.
ErrorStats Compare(const Raster<float>& d, const Raster<float>& truth, const Raster<float>& mask) {
  ErrorStats s;
  std::vector<double> abs_err;
  int64_t b1 = 0, b2 = 0, valid = 0;
  for (int64_t y = 0; y < d.height(); ++y)
    for (int64_t x = 0; x < d.width(); ++x) {
      if (mask(x, y) <= 0 || !(truth(x, y) > 0)) continue;
      ++s.n;
      const float v = d(x, y);
      if (!std::isfinite(v)) {
        ++b1;
        ++b2;
        continue;
      }
      ++valid;
      const double e = std::abs(v - truth(x, y));
      abs_err.push_back(e);
      b1 += e > 1 ? 1 : 0;
      b2 += e > 2 ? 1 : 0;
    }
  s.bad1 = static_cast<double>(b1) / s.n;
  s.bad2 = static_cast<double>(b2) / s.n;
  s.valid = static_cast<double>(valid) / s.n;
  if (!abs_err.empty()) {
    std::nth_element(abs_err.begin(), abs_err.begin() + abs_err.size() / 2, abs_err.end());
    s.median_abs = abs_err[abs_err.size() / 2];
  }
  return s;
}

SgmOptions Range(int dmin, int dmax) {
  SgmOptions o;
  o.dmin = dmin;
  o.dmax = dmax;
  return o;
}

Raster<float> Read(const std::string& path) {
  auto ds = core::Dataset::Open(path);
  return ds->ReadFloat(ds->full_window(), core::kLuminanceBand);
}

TEST(SgmCones, BeatsOpenCvHhOnNonOccludedPixels) {
  const std::string dir = testing::DataPath("middlebury-cones/");
  SAT2DSM_REQUIRE_FILE(dir + "Cones_LEFT.tif");
  Raster<float> left = Read(dir + "Cones_LEFT.tif"), right = Read(dir + "Cones_RIGHT.tif");
  const Raster<float> truth = Read(dir + "Cones_LEFT_GT.tif");
  const Raster<float> nonocc = Read(dir + "Occlusion_LEFT.png");
  StretchPair(&left, &right);

  SgmOptions o = Range(0, 63);
  Raster<float> ours, conf;
  auto stats = MatchPair(o, left, right, 0, &ours, &conf);
  ASSERT_TRUE(stats.ok()) << stats.message();
  const ErrorStats e = Compare(ours, truth, nonocc);

  // Confidence is informative: valid pixels above the median confidence are wrong (> 1 px)
  // far less often than those below it.
  std::vector<float> cv;
  for (size_t i = 0; i < conf.size(); ++i)
    if (std::isfinite(ours.data()[i]) && nonocc.data()[i] > 0 && truth.data()[i] > 0)
      cv.push_back(conf.data()[i]);
  std::nth_element(cv.begin(), cv.begin() + cv.size() / 2, cv.end());
  const float median = cv[cv.size() / 2];
  double bad_hi = 0, n_hi = 0, bad_lo = 0, n_lo = 0;
  for (size_t i = 0; i < conf.size(); ++i) {
    if (!std::isfinite(ours.data()[i]) || nonocc.data()[i] <= 0 || !(truth.data()[i] > 0)) continue;
    const bool bad = std::abs(ours.data()[i] - truth.data()[i]) > 1;
    (conf.data()[i] > median ? bad_hi : bad_lo) += bad ? 1 : 0;
    (conf.data()[i] > median ? n_hi : n_lo) += 1;
  }
  std::printf("cones confidence median %.3f: bad1 above %.4f, below %.4f\n", median, bad_hi / n_hi,
              bad_lo / n_lo);
  EXPECT_LT(bad_hi / n_hi, 0.5 * bad_lo / n_lo);

  OpenCvSgbmOptions cv_o;
  cv_o.dmin = 0;
  cv_o.dmax = 63;
  cv_o.mode = OpenCvSgbmOptions::Mode::kHH;
  Raster<float> peer;
  ASSERT_TRUE(MatchOpenCvSgbm(cv_o, left, right, &peer).ok());
  const ErrorStats p = Compare(peer, truth, nonocc);

  std::printf(
      "cones non-occluded (%lld px): sgm bad1 %.4f bad2 %.4f valid %.4f | "
      "opencv HH bad1 %.4f bad2 %.4f valid %.4f\n",
      static_cast<long long>(e.n), e.bad1, e.bad2, e.valid, p.bad1, p.bad2, p.valid);
  EXPECT_GT(e.n, 100000);
  EXPECT_LT(e.bad1, p.bad1);
  EXPECT_LT(e.bad2, p.bad2);
  EXPECT_LT(e.bad2, 0.08);

  // Single level (full range at full resolution) must be as good: the pyramid is not a crutch.
  o.pyramid_levels = 0;
  Raster<float> single;
  ASSERT_TRUE(MatchPair(o, left, right, 0, &single, nullptr).ok());
  const ErrorStats s = Compare(single, truth, nonocc);
  std::printf("cones single-level sgm bad1 %.4f bad2 %.4f\n", s.bad1, s.bad2);
  EXPECT_LT(s.bad1, p.bad1);
  EXPECT_LT(s.bad2, p.bad2);
}

SyntheticPair MakePair(int w, int h, unsigned seed) { return MakeSyntheticPair(w, h, seed); }

// The best kernels of this CPU (AVX-512 where present), the AVX2 and the portable kernels give
// bit-identical disparities and confidences on `p` with options `o` (and the validity masks).
void ExpectKernelsAgree(SgmOptions o, const SyntheticPair& p,
                        const Raster<uint8_t>* left_valid = nullptr,
                        const Raster<uint8_t>* right_valid = nullptr) {
  SgmContext ctx;
  Raster<float> d[3], c[3];
  const SgmOptions::Simd simd[3] = {SgmOptions::Simd::kAuto, SgmOptions::Simd::kAvx2,
                                    SgmOptions::Simd::kScalar};
  for (int i = 0; i < 3; ++i) {
    o.simd = simd[i];
    d[i] = Raster<float>(p.left.window());
    c[i] = Raster<float>(p.left.window());
    ASSERT_TRUE(MatchTile(o, p.left, p.right, &d[i], &c[i], &ctx, left_valid, right_valid).ok());
  }
  for (int i = 1; i < 3; ++i)
    for (size_t k = 0; k < d[0].size(); ++k) {
      const float x = d[0].data()[k], y = d[i].data()[k];
      ASSERT_TRUE((std::isnan(x) && std::isnan(y)) || x == y)
          << KernelIsa(simd[0]) << " vs " << KernelIsa(simd[i]) << " at " << k;
      ASSERT_EQ(c[0].data()[k], c[i].data()[k]) << KernelIsa(simd[i]) << " at " << k;
    }
}

// The matcher configurations of the kernel tests, f(options) under a trace naming each: 4, 8 and
// 16 paths; a single level (one range for all pixels) of 16 and 32 candidates (uniform ring
// pitches of one and two cache lines), 48 (one 32-lane and one 16-lane AVX-512 step, not
// streamed) and 64 (two 32-lane steps, streamed forward sums); coarse-to-fine (jagged ranges)
// with a negative dmin.
template <class F>
void ForKernelConfigs(F f) {
  struct Case {
    int dmin, dmax, levels;
  };
  for (int paths : {4, 8, 16})
    for (const Case& k :
         {Case{0, 15, 0}, Case{0, 31, 0}, Case{0, 40, 0}, Case{0, 63, 0}, Case{-12, 75, 2}}) {
      SgmOptions o = Range(k.dmin, k.dmax);
      o.num_paths = paths;
      o.pyramid_levels = k.levels;
      SCOPED_TRACE(::testing::Message() << paths << " paths, " << k.levels << " levels, d in ["
                                        << k.dmin << ", " << k.dmax << "]");
      f(o);
    }
}

TEST(SgmSynthetic, KnownDisparityErrorStatistics) {
  const SyntheticPair p = MakePair(320, 256, 7);
  SgmOptions o = Range(0, 40);
  SgmContext ctx;
  Raster<float> out(Window{0, 0, 320, 256});
  Raster<float> c(out.window());
  ASSERT_TRUE(MatchTile(o, p.left, p.right, &out, &c, &ctx).ok());
  const ErrorStats e = Compare(out, p.truth, p.mask);
  // Sub-pixel quality: RMS of the error on valid pixels.
  double sq = 0, n = 0, conf_hi_err = 0, conf_hi_n = 0, conf_lo_err = 0, conf_lo_n = 0;
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 320; ++x) {
      if (!p.mask(x, y) || !std::isfinite(out(x, y))) continue;
      const double err = std::abs(out(x, y) - p.truth(x, y));
      sq += err * err;
      ++n;
      (c(x, y) >= 0.1 ? conf_hi_err : conf_lo_err) += err > 1 ? 1 : 0;
      (c(x, y) >= 0.1 ? conf_hi_n : conf_lo_n) += 1;
    }
  const double rms = std::sqrt(sq / n);
  std::printf(
      "synthetic: bad1 %.4f bad2 %.4f valid %.4f median %.3f px rms %.3f px; "
      "bad1 conf>=0.1 %.4f (%g px) conf<0.1 %.4f (%g px); evals full-res %llu (%.1f/px)\n",
      e.bad1, e.bad2, e.valid, e.median_abs, rms, conf_hi_err / conf_hi_n, conf_hi_n,
      conf_lo_n ? conf_lo_err / conf_lo_n : 0.0, conf_lo_n,
      static_cast<unsigned long long>(ctx.last_full_res_evaluations()),
      ctx.last_full_res_evaluations() / (320.0 * 256.0));
  EXPECT_GT(e.valid, 0.95);
  EXPECT_LT(e.bad1, 0.02);
  EXPECT_LT(e.median_abs, 0.15);
  EXPECT_LT(rms, 0.35);
  // Coarse-to-fine narrows the full-resolution search well below the full range (41 -> 48 lanes).
  EXPECT_LT(ctx.last_full_res_evaluations(), 0.5 * 320 * 256 * 48);
}

// Sub-pixel error of one fit against a truth: the mean |error| over the valid pixels matched
// within 1 px, and that mean for truths within 0.15 px of a whole pixel and for truths 0.35-0.5
// px from one. Pixel locking (offsets piled up at whole pixels) shows as a mean |error| that
// grows with the truth's distance from a whole pixel.
struct FitErrors {
  double mean = 0, near_whole = 0, between = 0;
};

FitErrors SubpixelErrors(SgmOptions::SubpixelFit fit, int dmax, const Raster<float>& left,
                         const Raster<float>& right, const Raster<float>& truth,
                         const Raster<float>& mask) {
  SgmOptions o = Range(0, dmax);
  o.subpixel_fit = fit;
  Raster<float> out;
  EXPECT_TRUE(MatchPair(o, left, right, 0, &out, nullptr).ok());
  double sum = 0, n = 0, near_sum = 0, near_n = 0, mid_sum = 0, mid_n = 0;
  for (int64_t y = 0; y < out.height(); ++y)
    for (int64_t x = 0; x < out.width(); ++x) {
      if (mask(x, y) <= 0 || !(truth(x, y) > 0) || !std::isfinite(out(x, y))) continue;
      const double err = std::abs(out(x, y) - truth(x, y));
      if (err > 1) continue;
      const double t = truth(x, y), frac = std::abs(t - std::round(t));
      sum += err, ++n;
      if (frac < 0.15) near_sum += err, ++near_n;
      if (frac > 0.35) mid_sum += err, ++mid_n;
    }
  return {sum / n, near_sum / near_n, mid_sum / mid_n};
}

// Cones' truth has quarter-pixel steps: "near whole" is its whole-pixel truths, "between" its
// half-pixel ones. Measured (mean |error| px, near whole / between): parabola 0.198 (0.125 /
// 0.271), equiangular 0.200 (0.176 / 0.222): the V locks a third as much at the same mean. (On
// the synthetic pair's blurred texture the V over-corrects: parabola 0.136 (0.118 / 0.153), V
// 0.140 (0.167 / 0.111); on the real Pleiades triplet the V lowers the median |difference| to the
// peer's DSM from 0.352 to 0.325 m: bench/RESULTS.md.)
TEST(SgmSubpixel, EquiangularFitLocksLessOnCones) {
  const std::string dir = testing::DataPath("middlebury-cones/");
  SAT2DSM_REQUIRE_FILE(dir + "Cones_LEFT.tif");
  Raster<float> left = Read(dir + "Cones_LEFT.tif"), right = Read(dir + "Cones_RIGHT.tif");
  StretchPair(&left, &right);
  const Raster<float> truth = Read(dir + "Cones_LEFT_GT.tif");
  const Raster<float> nonocc = Read(dir + "Occlusion_LEFT.png");
  const FitErrors par =
      SubpixelErrors(SgmOptions::SubpixelFit::kParabola, 63, left, right, truth, nonocc);
  const FitErrors v =
      SubpixelErrors(SgmOptions::SubpixelFit::kEquiangular, 63, left, right, truth, nonocc);
  std::printf(
      "cones mean |error| px: parabola %.4f (near whole %.4f, between %.4f), equiangular %.4f "
      "(near whole %.4f, between %.4f)\n",
      par.mean, par.near_whole, par.between, v.mean, v.near_whole, v.between);
  // Locking: 0.146 px (parabola), 0.047 px (V); bounds with 0.02 px of margin.
  EXPECT_GT(par.between - par.near_whole, 0.125);
  EXPECT_LT(v.between - v.near_whole, 0.067);
  EXPECT_GT(v.between - v.near_whole, 0.0);  // not over-corrected here
  // The same mean (0.198 / 0.200 px), within 0.01 px.
  EXPECT_LT(std::abs(v.mean - par.mean), 0.01);
}

// Right pixels outside the image after epipolar resampling are NaN: no disparity may point into
// them (nor to a right pixel whose census window touches one), and the rest keeps its accuracy.
// Left NaN pixels (and their census neighbourhood) get no disparity.
TEST(SgmNodata, NanPixelsNeverMatchAndTheRestStaysAccurate) {
  SyntheticPair p = MakePair(320, 256, 7);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const int nx0 = 150, nx1 = 190, ny0 = 40, ny1 = 200;  // right NaN block
  for (int y = ny0; y < ny1; ++y)
    for (int x = nx0; x < nx1; ++x) p.right(x, y) = nan;
  const int lx0 = 250, lx1 = 270, ly0 = 100, ly1 = 130;  // left NaN block
  for (int y = ly0; y < ly1; ++y)
    for (int x = lx0; x < lx1; ++x) p.left(x, y) = nan;
  SgmOptions o = Range(0, 40);
  const int rx = o.census_width / 2, ry = o.census_height / 2;
  for (int levels : {0, -1}) {
    o.pyramid_levels = levels;
    Raster<float> d, conf;
    auto st = MatchPair(o, p.left, p.right, 0, &d, &conf);
    ASSERT_TRUE(st.ok()) << st.message();
    // Distance (px) from right column xr of row y to the NaN block, over the census rows.
    auto near_nan = [&](double xr, int y, double margin) {
      return y + ry >= ny0 && y - ry < ny1 && xr > nx0 - margin && xr < nx1 - 1 + margin;
    };
    int64_t into_nan = 0, left_nan_valid = 0, truth_in_nan = 0, truth_in_nan_valid = 0;
    Raster<float> far_mask(p.mask.window(), 0.0f);
    for (int y = 0; y < 256; ++y)
      for (int x = 0; x < 320; ++x) {
        const float v = d(x, y);
        // A valid winner's partner sits >= rx + 1 px from NaN; sub-pixel moves it by <= 0.5 px.
        if (std::isfinite(v) && near_nan(x - v, y, rx + 0.5 - 1e-3)) ++into_nan;
        const bool left_touch = x + rx >= lx0 && x - rx < lx1 && y + ry >= ly0 && y - ry < ly1;
        if (left_touch && std::isfinite(v)) ++left_nan_valid;
        if (left_touch && conf(x, y) != 0) ++left_nan_valid;
        const double xt = x - p.truth(x, y);
        if (near_nan(xt, y, 0.5)) {
          ++truth_in_nan;
          truth_in_nan_valid += std::isfinite(v) ? 1 : 0;
        }
        // Pixels well clear of both blocks keep the clean-pair accuracy.
        const bool clear =
            !near_nan(xt, y, 2 * rx + 2) &&
            !(x + 2 * rx >= lx0 && x - 2 * rx < lx1 && y + 2 * ry >= ly0 && y - 2 * ry < ly1);
        far_mask(x, y) = clear ? p.mask(x, y) : 0.0f;
      }
    const ErrorStats e = Compare(d, p.truth, far_mask);
    std::printf(
        "nodata levels %d: %lld valid into NaN, %lld valid on left NaN, %lld of %lld pixels "
        "with a NaN partner valid; clear part (%lld px) bad1 %.4f valid %.4f\n",
        levels, static_cast<long long>(into_nan), static_cast<long long>(left_nan_valid),
        static_cast<long long>(truth_in_nan_valid), static_cast<long long>(truth_in_nan),
        static_cast<long long>(e.n), e.bad1, e.valid);
    EXPECT_EQ(into_nan, 0) << levels;
    EXPECT_EQ(left_nan_valid, 0) << levels;
    EXPECT_GT(truth_in_nan, 4000);
    EXPECT_LT(truth_in_nan_valid, 0.02 * truth_in_nan) << levels;  // no substitute matches
    EXPECT_GT(e.n, 50000);
    EXPECT_LT(e.bad1, 0.02) << levels;
    EXPECT_GT(e.valid, 0.95) << levels;
  }
  // Bit-identical kernels on nodata too.
  o.pyramid_levels = -1;
  ExpectKernelsAgree(o, p);
  // An image without any valid pixel is refused.
  Raster<float> all_nan(320, 256, nan);
  EXPECT_EQ(CheckPair(o, p.left, all_nan, "a.tif", "b.tif").message(),
            "right image 'b.tif' has no valid pixel (all NaN or infinite): nothing to match");
}

// Margins of no data that a caller fills with noise (as the dsm stage does) and marks in the
// validity masks: a left pixel of no data, and one whose every candidate would fall outside the
// right row's valid span, gets one SIMD step of disparities; every other pixel's range still
// holds its true disparity, and the accuracy where both images have data is the unmasked one's.
TEST(SgmNodata, MaskedNoiseMarginsGetOneSimdStep) {
  SyntheticPair p = MakePair(320, 256, 7);
  const int left_end = 260;    // left columns >= 260: no data
  const int right_start = 48;  // right columns < 48: no data
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> grey(0.0f, 255.0f);
  Raster<uint8_t> lv(p.left.window(), 1), rv(p.right.window(), 1);
  for (int y = 0; y < 256; ++y) {
    for (int x = left_end; x < 320; ++x) p.left(x, y) = grey(rng), lv(x, y) = 0;
    for (int x = 0; x < right_start; ++x) p.right(x, y) = grey(rng), rv(x, y) = 0;
  }
  SgmOptions o = Range(0, 40);  // auto levels: 1
  ASSERT_EQ(o.Levels(), 1);
  SgmContext plain_ctx, ctx;
  Raster<float> plain(p.left.window()), masked(p.left.window());
  ASSERT_TRUE(MatchTile(o, p.left, p.right, &plain, nullptr, &plain_ctx).ok());
  const uint64_t plain_evals = plain_ctx.last_full_res_evaluations();
  ASSERT_TRUE(MatchTile(o, p.left, p.right, &masked, nullptr, &ctx, &lv, &rv).ok());
  // The contexts' lo / count hold the full-resolution level's ranges.
  int64_t margin_px = 0, margin_one_step = 0, matchable = 0, covered = 0;
  int64_t inside = 0, inside_plain = 0;  // candidates of the pixels outside the margins
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 320; ++x) {
      const size_t i = static_cast<size_t>(y) * 320 + x;
      // Right column x - d is valid for some d in [0, 40] only where x - 0 >= right_start.
      if (x >= left_end || x < right_start) {
        ++margin_px;
        margin_one_step += ctx.count[i] == kernels::kLanes ? 1 : 0;
        continue;
      }
      inside += ctx.count[i];
      inside_plain += plain_ctx.count[i];
      const double t = p.truth(x, y);
      if (!p.mask(x, y) || x - t < right_start + o.census_width) continue;
      ++matchable;
      covered += ctx.lo[i] <= std::floor(t) && std::ceil(t) < ctx.lo[i] + ctx.count[i] ? 1 : 0;
    }
  const uint64_t evals = ctx.last_full_res_evaluations();
  Raster<float> clear(p.mask.window(), 0.0f);
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 320; ++x)
      clear(x, y) =
          x + 2 * o.census_width < left_end && x - p.truth(x, y) > right_start + 2 * o.census_width
              ? p.mask(x, y)
              : 0.0f;
  const ErrorStats a = Compare(plain, p.truth, clear), b = Compare(masked, p.truth, clear);
  std::printf(
      "masked margins: %lld of %lld margin px at one step; truth in range %lld / %lld; "
      "candidates outside the margins %lld (unmasked %lld); "
      "full-res evaluations %llu (unmasked %llu); clear part bad1 %.4f / %.4f valid %.4f / %.4f\n",
      static_cast<long long>(margin_one_step), static_cast<long long>(margin_px),
      static_cast<long long>(covered), static_cast<long long>(matchable),
      static_cast<long long>(inside), static_cast<long long>(inside_plain),
      static_cast<unsigned long long>(evals), static_cast<unsigned long long>(plain_evals), b.bad1,
      a.bad1, b.valid, a.valid);
  EXPECT_EQ(margin_one_step, margin_px);
  EXPECT_EQ(margin_px, 256 * (320 - left_end + right_start));
  EXPECT_EQ(covered, matchable);
  // Paths now restart after the margins, so the coarse disparities differ; the ranges outside
  // the margins still lose the candidates of no data at their ends (measured 0.911).
  EXPECT_LT(inside, 0.93 * inside_plain);
  // The margins are 34% of the pixels (16 candidates each instead of 16-48); measured 0.593.
  EXPECT_LT(static_cast<double>(evals), 0.62 * static_cast<double>(plain_evals));
  EXPECT_GT(b.n, 40000);
  EXPECT_LE(b.bad1, a.bad1 + 0.002);
  EXPECT_GE(b.valid, a.valid - 0.002);
  // The paths' restarts after no data are the same in every kernel.
  ExpectKernelsAgree(o, p, &lv, &rv);
}

TEST(SgmKernels, Avx512Avx2AndPortableBitForBit) {
  if (!kernels::CpuHasAvx2()) GTEST_SKIP() << "no AVX2 on this CPU";
  std::mt19937 rng(3);
  const int n = 64;
  std::vector<uint8_t> cost(n);
  std::vector<uint16_t> prev(n + 2), out_a(n), out_b(n), sum_a(n), sum_b(n);
  for (int trial = 0; trial < 200; ++trial) {
    for (auto& c : cost) c = static_cast<uint8_t>(rng() % 64);
    uint16_t min_prev = kernels::kInfinity;
    for (auto& v : prev) {
      v = rng() % 7 == 0 ? kernels::kInfinity : static_cast<uint16_t>(100 + rng() % 2000);
      min_prev = std::min(min_prev, v);
    }
    for (int k = 0; k < n; ++k) sum_a[k] = sum_b[k] = static_cast<uint16_t>(rng() % 65535);
    const uint16_t ma = kernels::AggregateScalar(cost.data(), prev.data(), min_prev, 10, 120, n,
                                                 out_a.data(), sum_a.data());
    const uint16_t mb = kernels::AggregateAvx2(cost.data(), prev.data(), min_prev, 10, 120, n,
                                               out_b.data(), sum_b.data());
    ASSERT_EQ(ma, mb);
    ASSERT_EQ(out_a, out_b);
    ASSERT_EQ(sum_a, sum_b);
  }
  // Whole matcher: identical disparities with all kernels.
  const SyntheticPair p = MakePair(160, 96, 11);
  ForKernelConfigs([&](const SgmOptions& o) { ExpectKernelsAgree(o, p); });
}

// Every scratch entry the sweeps read is written earlier in the same call (the kInfinity guards
// between pixels included), so a context whose sweep buffers hold arbitrary values gives a fresh
// context's result, for every ISA, path count, uniform ring pitch (16 / 32 / 48 / 64 candidates)
// and jagged levels.
TEST(SgmKernels, ResultIndependentOfStaleScratch) {
  const SyntheticPair p = MakePair(120, 72, 13);
  std::mt19937 rng(17);
  auto poison = [&](auto& v) {
    for (auto& e : v) e = static_cast<std::remove_reference_t<decltype(e)>>(rng());
  };
  for (SgmOptions::Simd simd :
       {SgmOptions::Simd::kAuto, SgmOptions::Simd::kAvx2, SgmOptions::Simd::kScalar})
    ForKernelConfigs([&](SgmOptions o) {
      o.simd = simd;
      SCOPED_TRACE(KernelIsa(simd));
      SgmContext fresh, stale;
      Raster<float> d0(p.left.window()), c0(p.left.window());
      Raster<float> d1(p.left.window()), c1(p.left.window());
      ASSERT_TRUE(MatchTile(o, p.left, p.right, &d0, &c0, &fresh).ok());
      ASSERT_TRUE(MatchTile(o, p.left, p.right, &d1, &c1, &stale).ok());
      poison(stale.cost);
      poison(stale.sum);
      poison(stale.path_rows);
      poison(stale.path_min);
      poison(stale.path_line);
      poison(stale.framed);
      poison(stale.row_total);
      poison(stale.best_right);
      poison(stale.right_row);
      poison(stale.row_best);
      poison(stale.p2_rows);
      ASSERT_TRUE(MatchTile(o, p.left, p.right, &d1, &c1, &stale).ok());
      for (size_t i = 0; i < d0.size(); ++i) {
        const float x = d0.data()[i], y = d1.data()[i];
        ASSERT_TRUE((std::isnan(x) && std::isnan(y)) || x == y) << "pixel " << i;
        ASSERT_EQ(c0.data()[i], c1.data()[i]) << "pixel " << i;
      }
    });
}

// The census transform: a hand-computed 3x3 code, and the AVX-512, AVX2 and portable kernels
// bit for bit on random images with ties, NaN and widths that leave partial vectors.
TEST(SgmKernels, CensusKnownCodeAndAllIsasAgree) {
  const kernels::Isa isas[3] = {kernels::Isa::kPortable, kernels::Isa::kAvx2,
                                kernels::Isa::kAvx512};
  const float tiny[9] = {1, 9, 2, 8, 5, 7, 3, 6, 4};
  for (kernels::Isa isa : isas) {
    uint64_t code[9];
    kernels::Census(tiny, 3, 3, 3, 3, code, isa);
    EXPECT_EQ(code[4], 0xA5u) << static_cast<int>(isa);  // 1 . 2 . . 3 . 4 darker than 5
    // Corner (0, 0) with replicated borders: neighbours 1 1 9 1 9 8 8 5 against 1 -> none darker.
    EXPECT_EQ(code[0], 0u) << static_cast<int>(isa);
  }
  std::mt19937 rng(17);
  int64_t ones = 0;
  for (int w : {1, 5, 8, 13, 16, 17, 37})
    for (int h : {1, 4, 9})
      for (auto [cw, ch] : {std::pair{9, 7}, {5, 5}, {3, 3}, {7, 9}}) {
        std::vector<float> img(static_cast<size_t>(w) * h);
        for (float& v : img)
          v = rng() % 11 == 0 ? std::numeric_limits<float>::quiet_NaN()
                              : static_cast<float>(rng() % 8);  // few levels: many ties
        std::vector<uint64_t> ref(img.size()), got(img.size());
        kernels::Census(img.data(), w, h, cw, ch, ref.data());
        for (uint64_t c : ref) ones += __builtin_popcountll(c);
        for (kernels::Isa isa : isas) {
          std::fill(got.begin(), got.end(), ~uint64_t{0});
          kernels::Census(img.data(), w, h, cw, ch, got.data(), isa);
          ASSERT_EQ(ref, got) << w << "x" << h << " window " << cw << "x" << ch << " isa "
                              << static_cast<int>(isa);
        }
      }
  EXPECT_GT(ones, 10000);  // the codes are not trivially zero
}

constexpr int16_t kInvalid = std::numeric_limits<int16_t>::min();

// The reference: `d` in `fixed` point (the conversion MatchTile used before; NaN = kInvalid)
// through cv::filterSpeckles.
cv::Mat OpenCvSpeckles(const Raster<float>& d, float fixed, int area, double range) {
  const int w = static_cast<int>(d.width()), h = static_cast<int>(d.height());
  cv::Mat m(h, w, CV_16S);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      m.at<int16_t>(y, x) =
          std::isfinite(d(x, y)) ? static_cast<int16_t>(std::lround(d(x, y) * fixed)) : kInvalid;
  cv::filterSpeckles(m, kInvalid, area, range);
  return m;
}

// RemoveSpeckles removes exactly what cv::filterSpeckles removes on the same fixed-point map
// (random blobs of 1..400 pixels on a sloped plane with NaN holes), at pyramid scales 1, 2, 4 and
// for a range so wide that the fixed point is 1x.
TEST(SgmSpeckles, SameAsOpenCvFilterSpeckles) {
  std::mt19937 rng(23);
  const int w = 203, h = 151;
  for (auto [dmin, dmax] : {std::pair{0, 63}, {-3000, 3000}})
    for (float scale : {1.0f, 2.0f, 4.0f}) {
      Raster<float> d(w, h);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) d(x, y) = 10.0f + 0.01f * x + 0.003f * y;
      for (int b = 0; b < 120; ++b) {
        const int bw = 1 + rng() % 20, bh = 1 + rng() % 20, x0 = rng() % w, y0 = rng() % h;
        const float v = rng() % 5 == 0 ? std::numeric_limits<float>::quiet_NaN()
                                       : static_cast<float>(rng() % 6000) / 100.0f;
        for (int y = y0; y < std::min(h, y0 + bh); ++y)
          for (int x = x0; x < std::min(w, x0 + bw); ++x) d(x, y) = v + 0.05f * (rng() % 3);
      }
      SgmOptions o = Range(dmin, dmax);
      // Reference: the fixed-point conversion MatchTile used before, then OpenCV.
      const float fixed = (std::max(std::abs(dmin), std::abs(dmax)) + 2) * 16 < 32000 ? 16 : 1;
      const cv::Mat m = OpenCvSpeckles(
          d, fixed, std::max(1, static_cast<int>(o.speckle_window / (scale * scale))),
          std::max(1.0, static_cast<double>(o.speckle_range * fixed / scale)));
      SgmContext ctx;
      const Raster<float> before = d;
      RemoveSpeckles(o, &d, scale, &ctx);
      int removed = 0;
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          const bool gone = std::isfinite(before(x, y)) && !std::isfinite(d(x, y));
          removed += gone ? 1 : 0;
          ASSERT_EQ(m.at<int16_t>(y, x) == kInvalid, !std::isfinite(d(x, y)))
              << "scale " << scale << " range " << dmin << ".." << dmax << " at " << x << "," << y;
          if (!gone && std::isfinite(d(x, y))) ASSERT_EQ(before(x, y), d(x, y));
        }
      EXPECT_GT(removed, scale == 1 ? 200 : 10) << "scale " << scale;  // blobs were removed
    }
}

// The same on noisy maps of many shapes (single pixels, rows and columns, thin strips) with one
// context reused by all calls in turn (larger maps before smaller ones): blobs that wind through
// several runs per row, disparity steps at and around the tolerance, NaN fractions 0..60%.
TEST(SgmSpeckles, SameAsOpenCvOnNoisyMapsOfManyShapes) {
  std::mt19937 rng(29);
  SgmContext ctx;
  int removed = 0, kept = 0;
  for (auto [w, h] : {std::pair{97, 120}, {1, 1}, {1, 50}, {50, 1}, {2, 2}, {160, 9}, {37, 23}})
    for (int variant = 0; variant < 6; ++variant) {
      const float nan_fraction = 0.12f * variant, step = 0.0625f * (1 + variant % 3);
      const int block = 1 + variant % 4;
      Raster<float> d(w, h);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          const int bx = x / block, by = y / block;
          d(x, y) = rng() % 1000 < 1000 * nan_fraction
                        ? std::numeric_limits<float>::quiet_NaN()
                        : 20.0f + step * static_cast<float>((bx * 7 + by * 3) % 5 + rng() % 3);
        }
      SgmOptions o = Range(0, 63);
      o.speckle_window = 1 + static_cast<int>(rng() % 60);
      o.speckle_range = 0.125f * (variant % 4);
      const float fixed = 16;
      const cv::Mat m = OpenCvSpeckles(d, fixed, o.speckle_window,
                                       std::max(1.0, static_cast<double>(o.speckle_range * fixed)));
      const Raster<float> before = d;
      RemoveSpeckles(o, &d, 1.0f, &ctx);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          ASSERT_EQ(m.at<int16_t>(y, x) == kInvalid, !std::isfinite(d(x, y)))
              << w << "x" << h << " variant " << variant << " at " << x << "," << y;
          if (std::isfinite(d(x, y))) ASSERT_EQ(before(x, y), d(x, y));
          removed += std::isfinite(before(x, y)) && !std::isfinite(d(x, y));
          kept += std::isfinite(d(x, y));
        }
    }
  std::printf("noisy speckle maps: %d px removed, %d kept\n", removed, kept);
  EXPECT_GT(removed, 5000);  // both outcomes are common
  EXPECT_GT(kept, 5000);
}

TEST(SgmPaths, FourEightSixteenAllAccurate) {
  const SyntheticPair p = MakePair(192, 160, 5);
  for (int paths : {4, 8, 16}) {
    SgmOptions o = Range(0, 40);
    o.num_paths = paths;
    Raster<float> d;
    ASSERT_TRUE(MatchPair(o, p.left, p.right, 0, &d, nullptr).ok());
    const ErrorStats e = Compare(d, p.truth, p.mask);
    std::printf("%d paths: bad1 %.4f valid %.4f\n", paths, e.bad1, e.valid);
    EXPECT_LT(e.bad1, paths == 4 ? 0.05 : 0.03) << paths;
  }
}

// Tiled vs one tile: fraction of pixels whose disparity differs by more than 0.01 px (or whose
// validity differs), and the error against truth in a 3-px band along tile borders vs interiors.
struct TileCheck {
  double mismatch = 0;
  double band_bad1 = 0, interior_bad1 = 0;
};

TileCheck CompareTiled(const SyntheticPair& p, const SgmOptions& o, int tile,
                       const Raster<float>& whole) {
  Raster<float> tiled;
  auto st = MatchPair(o, p.left, p.right, tile, &tiled, nullptr);
  EXPECT_TRUE(st.ok()) << st.message();
  TileCheck c;
  int64_t diff = 0, n = 0, band_n = 0, band_b = 0, in_n = 0, in_b = 0;
  for (int64_t y = 0; y < whole.height(); ++y)
    for (int64_t x = 0; x < whole.width(); ++x) {
      if (!p.mask(x, y)) continue;
      ++n;
      const float a = whole(x, y), b = tiled(x, y);
      const bool same = (std::isnan(a) && std::isnan(b)) || std::abs(a - b) <= 0.01f;
      diff += same ? 0 : 1;
      const int64_t bx = std::min(x % tile, tile - 1 - x % tile);
      const int64_t by = std::min(y % tile, tile - 1 - y % tile);
      const bool near_x = x >= tile - 3 && bx < 3, near_y = y >= tile - 3 && by < 3;
      const bool band = (near_x && x + 3 < whole.width()) || (near_y && y + 3 < whole.height());
      const bool bad = !std::isfinite(b) || std::abs(b - p.truth(x, y)) > 1;
      (band ? band_n : in_n) += 1;
      (band ? band_b : in_b) += bad ? 1 : 0;
    }
  c.mismatch = static_cast<double>(diff) / n;
  c.band_bad1 = band_n ? static_cast<double>(band_b) / band_n : 0;
  c.interior_bad1 = static_cast<double>(in_b) / in_n;
  return c;
}

TEST(SgmTiling, TiledEqualsUntiledWithoutSeams) {
  const SyntheticPair p = MakePair(300, 280, 21);
  SgmOptions o = Range(0, 40);
  Raster<float> whole;
  ASSERT_TRUE(MatchPair(o, p.left, p.right, 0, &whole, nullptr).ok());
  for (int threads : {1, 2}) {
    tbb::global_control gc(tbb::global_control::max_allowed_parallelism, threads);
    for (int tile : {64, 97, 256}) {
      const TileCheck c = CompareTiled(p, o, tile, whole);
      std::printf("tile %d threads %d: mismatch %.5f band bad1 %.4f interior bad1 %.4f\n", tile,
                  threads, c.mismatch, c.band_bad1, c.interior_bad1);
      EXPECT_LT(c.mismatch, 0.002) << tile;
      EXPECT_LE(c.band_bad1, c.interior_bad1 + 0.005) << tile;
    }
  }
}

// MatchPair reuses outputs that already have the image's size without filling them: every pixel
// must still be written (disparity and confidence, one tile in place and 97-px tiles).
TEST(SgmPair, ReusedOutputsAreFullyOverwritten) {
  const SyntheticPair p = MakePair(200, 150, 5);
  const SgmOptions o = Range(0, 40);
  for (int tile : {0, 97}) {
    Raster<float> d, c;
    ASSERT_TRUE(MatchPair(o, p.left, p.right, tile, &d, &c).ok());
    Raster<float> stale_d(200, 150, 123.0f), stale_c(200, 150, 7.0f);
    ASSERT_TRUE(MatchPair(o, p.left, p.right, tile, &stale_d, &stale_c).ok());
    int64_t nan = 0, zero_conf = 0;
    for (size_t k = 0; k < d.size(); ++k) {
      const float x = d.data()[k], y = stale_d.data()[k];
      ASSERT_TRUE((std::isnan(x) && std::isnan(y)) || x == y) << "tile " << tile << " at " << k;
      ASSERT_EQ(c.data()[k], stale_c.data()[k]) << "tile " << tile << " at " << k;
      nan += std::isnan(x) ? 1 : 0;
      zero_conf += c.data()[k] == 0.0f ? 1 : 0;
    }
    // Invalid pixels exist (left border, occlusions) and have zero confidence.
    EXPECT_GT(nan, 200) << tile;
    EXPECT_GE(zero_conf, nan) << tile;
  }
}

// A context keeps state between calls (uniform ranges and offsets, all-zero nodata maps): one
// context through nodata / clean / pyramid / other-range / single-level calls gives exactly what
// fresh contexts give.
TEST(SgmPair, ReusedContextEqualsFreshContexts) {
  const SyntheticPair p = MakePair(200, 150, 9);
  Raster<float> holed = p.left;
  for (int y = 40; y < 70; ++y)
    for (int x = 90; x < 130; ++x) holed(x, y) = std::numeric_limits<float>::quiet_NaN();
  struct Call {
    const Raster<float>* left;
    int dmin, dmax, levels, tile;
  };
  const Call calls[] = {{&holed, 0, 40, 0, 0},   {&p.left, 0, 40, 0, 0},  {&p.left, 0, 40, 2, 0},
                        {&p.left, 0, 40, 0, 0},  {&p.left, -8, 40, 0, 0}, {&holed, 0, 40, 0, 97},
                        {&p.left, 0, 40, 0, 97}, {&p.left, 0, 40, 0, 0}};
  SgmContexts shared;
  int64_t nan_total = 0;
  for (const Call& c : calls) {
    SgmOptions o = Range(c.dmin, c.dmax);
    o.pyramid_levels = c.levels;
    Raster<float> d0, c0, d1, c1;
    ASSERT_TRUE(MatchPair(o, *c.left, p.right, c.tile, &d0, &c0).ok());
    ASSERT_TRUE(MatchPair(o, *c.left, p.right, c.tile, &d1, &c1, "l", "r", &shared).ok());
    for (size_t k = 0; k < d0.size(); ++k) {
      const float x = d0.data()[k], y = d1.data()[k];
      ASSERT_TRUE((std::isnan(x) && std::isnan(y)) || x == y)
          << c.dmin << " " << c.levels << " " << c.tile << " at " << k;
      ASSERT_EQ(c0.data()[k], c1.data()[k]) << k;
      nan_total += std::isnan(x) ? 1 : 0;
    }
  }
  EXPECT_GT(nan_total, 8 * 200);  // the holes and borders are invalid
}

TEST(SgmTiling, NegativeControlZeroHaloShowsSeams) {
  const SyntheticPair p = MakePair(300, 280, 21);
  SgmOptions o = Range(0, 40);
  Raster<float> whole;
  ASSERT_TRUE(MatchPair(o, p.left, p.right, 0, &whole, nullptr).ok());
  o.aggregation_halo = 0;
  const TileCheck c = CompareTiled(p, o, 64, whole);
  std::printf("zero halo, tile 64: mismatch %.5f\n", c.mismatch);
  EXPECT_GT(c.mismatch, 0.002);  // the tolerance the halo'd run must meet
}

TEST(SgmFootprint, CoversHaloAlignedAndClipped) {
  SgmOptions o = Range(-10, 50);
  ASSERT_EQ(o.Levels(), 2);
  const SgmFootprint f = Footprint(o, Window{200, 100, 64, 64}, 1000, 800, 1000, 800);
  const int64_t halo = HaloPixels(o);
  EXPECT_EQ(halo, 48 + 5 * 4);
  EXPECT_TRUE(f.left.Contains(Window{200, 100, 64, 64}.Expanded(halo)));
  EXPECT_EQ(f.left.x0 % 4, 0);
  EXPECT_EQ(f.left.y0 % 4, 0);
  EXPECT_EQ(f.right.y0, f.left.y0);
  EXPECT_EQ(f.right.height, f.left.height);
  EXPECT_LE(f.right.x0, f.left.x0 - 50);
  EXPECT_GE(f.right.x1(), f.left.x1() + 10);
  const SgmFootprint g = Footprint(o, Window{0, 0, 64, 64}, 100, 90, 100, 90);
  EXPECT_EQ(g.left, (Window{0, 0, 100, 90}));
  EXPECT_EQ(g.right, (Window{0, 0, 100, 90}));
}

// MatchBytesBound against a fresh context after one MatchTile (capacity bytes, so at least what
// is resident): never below it, and near it where every pixel gets the whole range (one level,
// or holes in the coarse disparities), far above it only where the pyramid narrows the ranges.
TEST(SgmMemory, BoundCoversTheContext) {
  const SyntheticPair p = MakePair(320, 256, 5);
  SyntheticPair holes = MakePair(320, 256, 5);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int y = 0; y < 256; ++y)  // the right half of the left view is no data
    for (int x = 160; x < 320; ++x) holes.left(x, y) = nan;
  const SyntheticPair* const with_holes = &holes;
  for (const auto& [name, pair, dmax, levels] :
       {std::tuple{"one level", &p, 40, 0}, std::tuple{"one level, wide", &p, 120, 0},
        std::tuple{"pyramid", &p, 120, -1}, std::tuple{"pyramid, holes", with_holes, 120, -1}}) {
    SgmOptions o = Range(0, dmax);
    o.pyramid_levels = levels;
    SgmContext ctx;
    Raster<float> d(pair->left.window());
    ASSERT_TRUE(MatchTile(o, pair->left, pair->right, &d, nullptr, &ctx).ok());
    const size_t bound = MatchBytesBound(o, 320, 256, 320);
    std::printf("%s [0, %d]: context %.2f MiB, bound %.2f MiB (%.2fx)\n", name, dmax,
                ctx.peak_bytes() / 1048576.0, bound / 1048576.0,
                static_cast<double>(bound) / static_cast<double>(ctx.peak_bytes()));
    EXPECT_GE(bound, ctx.peak_bytes()) << name;
    // Measured: 1.16x and 1.07x at one level; with the pyramid 3.84x on the clean pair (its
    // narrowed ranges), 1.55x with half the left view no data (full range in the holes).
    if (levels == 0) EXPECT_LE(bound, ctx.peak_bytes() * 1.25) << name;
  }
}

TEST(SgmErrors, BadInputsHaveClearMessages) {
  SgmOptions o = Range(10, 5);
  EXPECT_EQ(o.Validate().message(),
            "sgm options: dmin (10) is larger than dmax (5); give a range with dmin <= dmax");
  o = SgmOptions();
  o.num_paths = 6;
  EXPECT_EQ(o.Validate().message(), "sgm options: num_paths must be 4, 8 or 16 (got 6)");
  o = SgmOptions();
  o.census_width = 11;
  o.census_height = 7;
  EXPECT_EQ(o.Validate().message(),
            "sgm options: census window 11x7 must have between 8 and 64 neighbours (e.g. 9x7, "
            "7x7, 5x5)");

  o = SgmOptions();
  const SyntheticPair p = MakePair(64, 48, 1);
  Raster<float> narrow(60, 48, 1.0f);
  EXPECT_EQ(CheckPair(o, p.left, narrow, "a.tif", "b.tif").message(),
            "left image 'a.tif' is 64x48 but right image 'b.tif' is 60x48: a rectified pair must "
            "have the same size; resample both onto one epipolar grid");
  Raster<float> flat(64, 48, 7.0f);
  EXPECT_EQ(CheckPair(o, p.left, flat, "a.tif", "b.tif").message(),
            "right image 'b.tif' is flat (every pixel is 7.000000): there is no texture to match");
  o.dmin = 64;
  o.dmax = 80;
  EXPECT_EQ(CheckPair(o, p.left, p.right, "a.tif", "b.tif").message(),
            "disparity range [64, 80] leaves no overlap between 'a.tif' and 'b.tif' (64 px wide; "
            "right x = left x - d); check --dmin/--dmax");
  Raster<float> d;
  EXPECT_EQ(MatchPair(o, p.left, p.right, 0, &d, nullptr).message(),
            CheckPair(o, p.left, p.right, "left", "right").message());
}

}  // namespace
}  // namespace sat2dsm::stages::sgm

// sat2dsm orient IMAGE... --out DIR: tie points between overlapping images and the RPC bias bundle
// adjustment; writes <image stem>.RPB (corrected RPC) per image and orientation.json into DIR.
#include <string>
#include <vector>

#include "apps/commands.h"
#include "core/log.h"
#include "stages/orientation/orientation.h"

namespace sat2dsm::apps {

namespace {

// The printed summary of an orientation: per pair, per image, the registration, the total.
void PrintOrientSummary(const orientation::OrientResult& r, const std::string& out) {
  const orientation::BundleResult& b = r.bundle;
  std::printf("reference: %s\n", r.stems[b.reference].c_str());
  for (size_t k = 0; k < r.pairs.size(); ++k) {
    const orientation::PairResult& p = b.pairs[k];
    std::printf(
        "pair %s - %s: %d tie points, %d inliers, vertical parallax %.3f -> %.3f px "
        "(median), %.3f -> %.3f px (rms)\n",
        r.stems[p.image1].c_str(), r.stems[p.image2].c_str(), p.tie_points, p.inliers,
        p.parallax_before.median_px, p.parallax_after.median_px, p.parallax_before.rms_px,
        p.parallax_after.rms_px);
  }
  for (size_t i = 0; i < r.images.size(); ++i) {
    const orientation::ViewResult& v = b.views[i];
    if (v.excluded) {
      std::printf("image %s: excluded (%s)\n", r.stems[i].c_str(), v.reason.c_str());
      continue;
    }
    std::printf(
        "image %s: shift %+.3f %+.3f px, residual rms %.3f -> %.3f px over %d tie "
        "points\n",
        r.stems[i].c_str(), r.corrections[i].b.x(), r.corrections[i].b.y(), v.before.rms_px,
        v.after.rms_px, v.tie_points);
  }
  if (r.registration) {
    const orientation::Registration& g = *r.registration;
    std::printf(
        "registration of %s to %s: shift east %+.3f north %+.3f up %+.3f m from %d of %d %s, "
        "|dh| rms %.3f -> %.3f m\n",
        g.method == "dsm" ? g.dsm.c_str() : "the tie points", g.reference.c_str(), g.enu_m.x(),
        g.enu_m.y(), g.enu_m.z(), g.inliers, g.points, g.method == "dsm" ? "cells" : "tie points",
        g.before_m.rms_px, g.after_m.rms_px);
  }
  std::printf("overall residual rms %.3f -> %.3f px; wrote %s/orientation.json\n", b.before.rms_px,
              b.after.rms_px, out.c_str());
}

}  // namespace

void RegisterOrientCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "orient",
      "tie points between overlapping images and RPC bias adjustment; writes <stem>.RPB per "
      "image and orientation.json");
  struct Args {
    std::vector<std::string> images;
    std::string out, model = "shift", features = "sift", loss = "huber", gauge = "reference";
    std::string reference, on_weak_view = "exclude", registration_loss = "truncated-lsq";
    std::string pairs;
    bool no_progress = false;
    orientation::OrientOptions o;
  };
  auto a = std::make_shared<Args>();
  orientation::TiePointOptions& t = a->o.tie_points;
  orientation::BundleOptions& b = a->o.bundle;
  sub->add_option("images", a->images, "images with an RPC (GeoTIFF tags or sidecar), >= 2")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("--out", a->out, "output folder (created when missing)")->required();
  sub->add_option("--model", a->model, "bias model per image: shift (eq. 1, 0th order) or affine")
      ->capture_default_str();
  sub->add_option("--features", a->features, "sift (accurate), orb or akaze (faster)")
      ->capture_default_str();
  sub->add_option("--reference", a->reference,
                  "reference image (file stem or path) held fixed; default: the first image");
  sub->add_option("--gauge", a->gauge,
                  "reference (reference image fixed) or zero-mean (biases sum to zero)")
      ->capture_default_str();
  sub->add_option("--loss", a->loss, "robust loss: huber, cauchy or none")->capture_default_str();
  sub->add_option("--loss-scale", b.loss_scale_px, "robust loss scale, pixels")
      ->capture_default_str();
  sub->add_option("--on-weak-view", a->on_weak_view,
                  "an image with too few tie points (or none): exclude (say so, keep its RPC) or "
                  "stop with an error")
      ->capture_default_str();
  sub->add_option("--min-tie-points", b.min_tie_points, "tie points a view needs to be adjusted")
      ->capture_default_str();
  sub->add_option("--outlier-floor", b.outlier_floor_px,
                  "residuals below this (pixels) are never rejected as outliers")
      ->capture_default_str();
  sub->add_option("--shift-prior", b.shift_prior_px,
                  "sigma of the weak prior on each shift, pixels: fixes what tie points cannot "
                  "see (the along-epipolar shift of a pair trades against the tie point heights)")
      ->capture_default_str();
  sub->add_option("--track-merge", b.track_merge_px,
                  "join matches of different pairs whose points in a shared view are this close "
                  "(pixels) into multi-view tracks; 0 = pairwise tie points only")
      ->capture_default_str();
  sub->add_option("--reference-dsm", a->o.reference_dsm,
                  "reference DSM (GeoTIFF with a CRS, ellipsoidal heights: LiDAR, an earlier "
                  "DSM): the adjusted block is shifted in 3D onto it and every RPC corrected")
      ->check(CLI::ExistingFile);
  sub->add_option("--dsm", a->o.dsm,
                  "registration: a DSM made from these images with the RPCs of --orientation "
                  "(sat2dsm dsm --orientation DIR), registered to --reference-dsm by the "
                  "least-squares 3D shift instead of the tie points")
      ->check(CLI::ExistingFile);
  sub->add_option("--orientation", a->o.orientation_dir,
                  "an earlier orient --out folder: take its tie points and corrections instead "
                  "of matching and adjusting again; only the registration to --reference-dsm "
                  "runs and is composed after them")
      ->check(CLI::ExistingDirectory);
  sub->add_option("--blunder", a->o.registration.blunder_m,
                  "registration: tie points whose height differs from the reference by more "
                  "than this (metres) are not fitted")
      ->capture_default_str();
  sub->add_option("--registration-loss", a->registration_loss,
                  "registration of a DSM (--dsm): truncated-lsq (the evaluation's least squares, "
                  "cells beyond --blunder left out) or tukey (Tukey's biweight reaching zero at "
                  "--blunder); both with a line search on a fixed cell set")
      ->capture_default_str();
  sub->add_option("--max-std-error", a->o.registration.max_std_error_m,
                  "registration: refuse (apply nothing) when the shift's standard error east or "
                  "north exceeds this, metres")
      ->capture_default_str();
  sub->add_option("--max-slope", a->o.registration.max_slope,
                  "registration: tie points where the reference is steeper than this (metres "
                  "per metre) are not fitted (tie-point registration only)")
      ->capture_default_str();
  sub->add_option("--window", t.window_size, "matching window side, pixels of the first image")
      ->capture_default_str();
  sub->add_option("--margin", t.margin, "search margin around a window, pixels")
      ->capture_default_str();
  sub->add_option("--grid", t.max_grid, "at most GRID x GRID windows per pair")
      ->capture_default_str();
  sub->add_option("--max-features", t.max_features, "features per window and image")
      ->capture_default_str();
  sub->add_option("--detect-downsample", t.detect_downsample,
                  "detect features on windows reduced by this factor (1 or 2)")
      ->capture_default_str();
  sub->add_option("--pairs", a->pairs,
                  "match only these pairs, 1-based as the images are listed (e.g. 1-2,2-3); they "
                  "must tie every image into one block; default: every pair");
  sub->add_option("--threads", a->o.threads,
                  "worker threads for the tie points (pairs in parallel); 0 = all cores")
      ->capture_default_str();
  sub->add_option("--prior-height", t.prior_height,
                  "expected mean scene height, metres (default: the RPC height offset)");
  sub->add_flag("--no-progress", a->no_progress, "no progress bar or progress log lines");

  SetRunner(sub, ctx, [a] {
    orientation::OrientOptions o = a->o;
    o.tie_points.feature = orientation::ParseFeatureType(a->features, "--features");
    o.bundle.model = orientation::ParseBiasModel(a->model, "--model");
    o.bundle.loss = orientation::ParseLossType(a->loss, "--loss");
    o.bundle.gauge = orientation::ParseGauge(a->gauge, "--gauge");
    o.bundle.on_weak_view = orientation::ParseWeakViewPolicy(a->on_weak_view, "--on-weak-view");
    o.reference = a->reference;
    o.progress = !a->no_progress;
    if (!a->pairs.empty()) {
      core::Result<std::vector<std::pair<int, int>>> pairs =
          orientation::ParsePairList(a->pairs, static_cast<int>(a->images.size()), "--pairs");
      if (!pairs.ok()) throw core::Error("orient: " + pairs.message());
      o.pairs = *pairs;
    }
    o.registration.loss =
        orientation::ParseRegistrationLoss(a->registration_loss, "--registration-loss");
    if (core::Status s = o.Validate(); !s.ok()) throw core::Error("orient: " + s.message());
    const orientation::OrientResult r = orientation::Orient(a->images, o);
    orientation::WriteOrientation(r, o, a->out);
    PrintOrientSummary(r, a->out);
    return 0;
  });
}

}  // namespace sat2dsm::apps

// The orientation stage end to end: tie points for every overlapping pair, the bias bundle
// adjustment, and the outputs (<image stem>.RPB per image with the corrected RPC, orientation.json
// with tie points, residuals, parameters and excluded images).
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"
#include "stages/orientation/bundle_adjustment.h"
#include "stages/orientation/registration.h"
#include "stages/orientation/tie_points.h"

namespace sat2dsm::orientation {

struct OrientOptions {
  TiePointOptions tie_points;
  BundleOptions bundle;
  // The reference image by file stem or path; empty = bundle.reference (index, default 0).
  std::string reference;
  // A reference DSM (GeoTIFF with a CRS, ellipsoidal heights) the adjusted block is shifted onto
  // (RegisterToReference); empty = relative orientation only.
  std::string reference_dsm;
  RegistrationOptions registration;
  // A DSM made with the RPCs of `orientation_dir` (sat2dsm dsm --orientation): registered to
  // reference_dsm instead of the tie points (RegisterDsmToReference). Needs both.
  std::string dsm;
  // A previous `orient` output folder (orientation.json): its tie points and corrections are
  // taken instead of matching and adjusting again; only the registration runs, and its shift is
  // composed after those corrections.
  std::string orientation_dir;
  // The pairs to match (0-based image indices, first < second); empty = every pair. They must tie
  // every image into one block (Orient refuses a set that leaves images apart).
  std::vector<std::pair<int, int>> pairs;
  // Pairs of `pairs` that only tie views to the block (the run's extra pairs beside its
  // candidates: a view needs two pairs for both parts of its bias): matched with at most
  // tie_only_grid x tie_only_grid windows instead of tie_points.max_grid per side (0: the same);
  // one whose reduced windows give fewer than bundle.min_tie_points is matched again with all.
  std::set<std::pair<int, int>> tie_only_pairs;
  int tie_only_grid = 0;
  // Worker threads for the tie points (pairs are matched in parallel, one pair per task; the
  // result does not depend on it); 0 = all cores.
  int threads = 0;
  // A progress bar over the pairs' tie points on a terminal (pairs done, pairs/s, ETA), log lines
  // every 10% or 30 s otherwise; false prints only the per-pair lines.
  bool progress = false;

  core::Status Validate() const;
  nlohmann::json ToJson() const;
};

struct OrientResult {
  std::vector<std::string> images, stems;
  std::vector<PairTiePoints> pairs;
  BundleResult bundle;
  // Set when OrientOptions::reference_dsm was given; its image shifts are already composed into
  // `corrections`.
  std::optional<Registration> registration;
  std::vector<core::ImageCorrection> corrections;  // final per image (bundle, then registration)
  std::vector<core::RpcCoefficients> corrected;    // per image (the input RPC when excluded)
  std::vector<double> refit_residual_px;           // 0 for shift corrections (folded exactly)
  double tie_point_seconds = 0, adjustment_seconds = 0, registration_seconds = 0;
  // The orientation.json read from OrientOptions::orientation_dir (null otherwise); `pairs` and
  // `bundle` then hold what it recorded, and ToJson writes it again with the new registration.
  nlohmann::json previous;
};

// Runs the stage on `images` (paths of images that carry an RPC GDAL or core::LoadRpc reads).
// With OrientOptions::orientation_dir, the images must be those of that orientation (matched by
// file stem, any order). Does not write anything; see WriteOrientation.
OrientResult Orient(const std::vector<std::string>& images, const OrientOptions& options);

// "1-2,2-3" (1-based image numbers, as the images are listed) -> {{0, 1}, {1, 2}} for `images`
// images; an error names the bad entry and `option`.
core::Result<std::vector<std::pair<int, int>>> ParsePairList(const std::string& text, int images,
                                                             const std::string& option);

// Writes <stem>.RPB per image (core::WriteRpb) and orientation.json into `out_dir` (created when
// missing).
void WriteOrientation(const OrientResult& result, const OrientOptions& options,
                      const std::string& out_dir);

// The corrected RPC for the image's own pixel grid (width x height pixels). A shift is folded
// exactly (RpcCamera::CorrectedCoefficients); an affine is refitted on ground points of a grid
// over the image itself and the RPC height range, not over the RPC's nominal offset +- scale box,
// which for crop-adjusted RPCs (such as the bundled Pleiades crops) lies outside the image. The
// largest difference to the corrected camera on an independent check grid goes to `check_px`.
core::RpcCoefficients CorrectedRpcForImage(const core::RpcCamera& corrected_camera, int64_t width,
                                           int64_t height, double& check_px);

nlohmann::json ToJson(const OrientResult& r, const OrientOptions& options);

}  // namespace sat2dsm::orientation

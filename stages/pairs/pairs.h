// Pair selection (the seed's step between orientation and matching): the geometry of every view at
// the area of interest, every candidate pair's figures, the documented heuristic ranking, the
// seed's learned ranking by a LiDAR sample, and the connected pair set orientation needs.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/rpc.h"
#include "core/status.h"

namespace sat2dsm::stages::pairs {

// An area of interest: a simple lon/lat polygon (degrees, WGS84), ring without the closing point.
struct Aoi {
  std::vector<Eigen::Vector2d> ring;

  static Aoi Box(double min_lon, double min_lat, double max_lon, double max_lat);
  // At least 3 finite vertices enclosing a non-zero area.
  core::Status Validate() const;
  // Area-weighted centroid (degrees); the point where the views and pairs are described.
  Eigen::Vector2d Centre() const;
  bool Contains(double lon, double lat) const;  // even-odd rule
};

// An image's pixel box in the GDAL convention: [col0, col1] x [row0, row1].
struct ImageBox {
  double col0 = 0, row0 = 0, col1 = 0, row1 = 0;
  static ImageBox Of(int64_t width, int64_t height) {
    return {0, 0, static_cast<double>(width), static_cast<double>(height)};
  }
  bool Contains(const Eigen::Vector2d& px) const {
    return px.x() >= col0 && px.x() <= col1 && px.y() >= row0 && px.y() <= row1;
  }
};

// Where a camera looks from at a ground point.
struct LookAngles {
  double azimuth_deg = core::kNaN;                // of the satellite, clockwise from north
  double elevation_deg = core::kNaN;              // of the satellite above the horizon
  double incidence_deg = core::kNaN;              // 90 - elevation
  Eigen::Vector2d gsd_m{core::kNaN, core::kNaN};  // ground metres per column / row step
};
LookAngles LookAt(const core::RpcCamera& camera, double lon, double lat, double h);

// Base-to-height ratio of a symmetric pair with this intersection angle: 2 tan(angle / 2).
double BaseToHeight(double intersection_deg);

// The footprint at height h: the image box's corners UL, UR, LR, LL, UL (closed ring, GeoJSON
// order) localised through the RPC; nullopt where the RPC does not invert.
std::vector<std::optional<Eigen::Vector2d>> Footprint(const core::RpcCamera& camera,
                                                      const ImageBox& box, double h);
// The intersection of the footprints' lon/lat bounding boxes at height h, as a box AOI; nullopt
// when they do not overlap or a corner does not invert.
std::optional<Aoi> FootprintOverlap(const std::vector<core::RpcCamera>& cameras,
                                    const std::vector<ImageBox>& boxes, double h);

struct ViewGeometry {  // one image, at the AOI centre
  std::string path, stem;
  int64_t width = 0, height = 0;
  int bands = 1;
  LookAngles look;
  // From the image's metadata (GDAL's "IMAGERY" domain, or the DigitalGlobe "IMD" domain).
  std::optional<double> sun_azimuth_deg, sun_elevation_deg;
  std::string acquisition_time;  // ISO 8601 as the metadata gives it, else empty
  std::optional<double> time_s;  // seconds since 1970-01-01 UTC (for time gaps)
  double aoi_coverage = 0;       // fraction of the AOI inside the image footprint (0..1)
};

struct PairCandidate {
  int view1 = -1, view2 = -1;            // indices into the views, view1 < view2
  double intersection_deg = core::kNaN;  // at the AOI centre
  double b_over_h = core::kNaN;
  double time_gap_days = core::kNaN;       // NaN: a date is unknown
  double sun_difference_deg = core::kNaN;  // angle between the sun directions; NaN: unknown
  double incidence_max_deg = core::kNaN;   // the larger of the two incidences
  double aoi_overlap = 0;                  // fraction of the AOI inside both footprints
  bool in_angle_range = false;             // the seed's intersection-angle filter
  double heuristic_score = core::kNaN;     // HeuristicScore; higher is better
  std::optional<double> sample_rmse_m;     // set by the caller for RankBySample
  int rank = -1;                           // 0 = best of the eligible pairs; -1 not eligible
  bool used = false;                       // kept for matching
  std::string reason;                      // why (not) used, e.g. "angle 7.40 deg < 10"
};

struct PairSelectionOptions {
  double min_angle_deg = 10, max_angle_deg = 30;  // the seed's intersection-angle filter
  int pairs = 5;                                  // K pairs kept
  double min_aoi_overlap = 0.5;                   // fraction of the AOI inside both footprints
  core::Status Validate() const;  // messages name --pairs, --angle-range, --min-aoi-overlap
};

// The heuristic score in [0, 1] of a pair (no sample needed). After Facciolo et al. 2017
// ("Automatic 3D reconstruction from multi-date satellite images": a small time gap matters most,
// then a moderate angle, similar sun, low incidence), with θ the intersection angle (deg), θ* =
// (min_angle + max_angle) / 2 and σ = (max_angle - min_angle) / 4 (20 and 5 deg by default):
//   s_angle = exp(-(θ - θ*)² / (2 σ²))              1 at θ*, 0.135 at the range's ends
//   s_time  = exp(-Δt / 30 days)                    same pass 1, a month 0.37
//   s_sun   = exp(-Δsun / 15 deg)                   Δsun = angle between the sun directions
//   s_inc   = max(0, 1 - incidence_max / 60 deg)
//   score   = Σ w_k s_k / Σ w_k over the known terms (an unknown date or sun drops out),
//   weights w_time 0.35, w_angle 0.30, w_sun 0.20, w_incidence 0.15.
// NaN when the angle is unknown.
inline constexpr double kTimeScaleDays = 30, kSunScaleDeg = 15, kIncidenceZeroDeg = 60;
inline constexpr double kWeightTime = 0.35, kWeightAngle = 0.30, kWeightSun = 0.20,
                        kWeightIncidence = 0.15;
double HeuristicScore(const PairCandidate& c, const PairSelectionOptions& options);

// Geometry of every view at the AOI centre and height h (metres, ellipsoid), metadata from each
// image, and the AOI fraction each footprint covers. cameras[i] belongs to images[i] (pass the
// oriented cameras). Errors name the file.
core::Result<std::vector<ViewGeometry>> DescribeViews(const std::vector<std::string>& images,
                                                      const std::vector<core::RpcCamera>& cameras,
                                                      const Aoi& aoi, double h);

// Every pair (i < j) with its figures at the AOI centre, in_angle_range and heuristic_score set;
// rank/used/reason are left for the rankings.
std::vector<PairCandidate> CandidatePairs(const std::vector<ViewGeometry>& views,
                                          const std::vector<core::RpcCamera>& cameras,
                                          const Aoi& aoi, double h,
                                          const PairSelectionOptions& options);

// Ranks the eligible candidates (in the angle range, aoi_overlap >= min_aoi_overlap) by
// HeuristicScore (recomputed; ties by the lower view indices) and keeps the best K (used). Fewer
// eligible than K: all are used. None eligible: an error naming the angles found and the option.
core::Status RankHeuristic(std::vector<PairCandidate>& candidates,
                           const PairSelectionOptions& options);

// The seed's learned ranking: the caller made each eligible candidate's DSM over the LiDAR
// sample's extent and put its RMSE (after least-squares alignment) in sample_rmse_m; ranks the
// eligible candidates that have one by it (ties by the heuristic score, recomputed) and keeps the
// best K.
core::Status RankBySample(std::vector<PairCandidate>& candidates,
                          const PairSelectionOptions& options);

// Pairs below this angle are not used to tie views together for orientation (the tie points'
// heights are then undetermined and the RANSAC epipolar model degenerates).
inline constexpr double kMinOrientationAngleDeg = 3;

// A pair set for orientation (0-based, first < second) that determines every relative bias: the
// used pairs, then extra candidates (best heuristic first, as few as the rule allows; angle >=
// kMinOrientationAngleDeg, aoi_overlap >= min_aoi_overlap) such that, growing from the best used
// pair, every view of a used pair joins the block through two pairs to views already in it. A
// pair fixes only the cross-epipolar part of its relative bias (the other part trades against the
// tie points' heights), so a spanning tree is not enough: on the 6-view simulated scene a chain of
// 5 pairs leaves 2.2 px of error, a ring of 6 1.1 px, this set (9 pairs) 0.07 px. Views no used
// pair has join when no used view can. An error names the views that cannot be tied.
core::Result<std::vector<std::pair<int, int>>> OrientationPairs(
    const std::vector<PairCandidate>& candidates, int views, const PairSelectionOptions& options);

// {"views": [...], "pairs": [...]} with every figure (NaN and unknown as null).
nlohmann::json ToJson(const std::vector<ViewGeometry>& views,
                      const std::vector<PairCandidate>& candidates);

}  // namespace sat2dsm::stages::pairs

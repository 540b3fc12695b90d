// RPC bias bundle adjustment (see bundle_adjustment.h).
#include "stages/orientation/bundle_adjustment.h"

#include <ceres/ceres.h>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <numeric>
#include <tuple>

#include "core/log.h"
#include "stages/orientation/epipolar.h"

namespace sat2dsm::orientation {
namespace {

constexpr int kParams = 6;              // b0, b1, d00, d01, d10, d11 (shift model uses the first 2)
constexpr double kAffineUnit = 1000.0;  // pixels: the linear terms are per 1000 pixels

// Observed pixel = raw + b + D (raw - centre) / 1000 for one view.
class ReprojectionCost : public ceres::CostFunction {
 public:
  ReprojectionCost(const core::RpcCamera* cam, Eigen::Vector2d obs, Eigen::Vector2d centre)
      : cam_(cam), obs_(std::move(obs)), centre_(std::move(centre)) {
    set_num_residuals(2);
    mutable_parameter_block_sizes()->push_back(3);
    mutable_parameter_block_sizes()->push_back(kParams);
  }

  bool Evaluate(double const* const* p, double* residuals, double** jac) const override {
    const double* x = p[0];
    const double* q = p[1];
    const Eigen::Vector2d raw = cam_->Project(x[0], x[1], x[2]);
    if (!raw.allFinite()) return false;
    Eigen::Matrix2d d;
    d << q[2], q[3], q[4], q[5];
    d /= kAffineUnit;
    const Eigen::Vector2d rel = raw - centre_;
    const Eigen::Vector2d r = raw + Eigen::Vector2d(q[0], q[1]) + d * rel - obs_;
    residuals[0] = r.x();
    residuals[1] = r.y();
    if (jac) {
      if (jac[0]) {
        const Eigen::Matrix<double, 2, 3> j =
            (Eigen::Matrix2d::Identity() + d) * cam_->Jacobian(x[0], x[1], x[2]);
        for (int i = 0; i < 2; ++i)
          for (int k = 0; k < 3; ++k) jac[0][i * 3 + k] = j(i, k);
      }
      if (jac[1]) {
        double* j = jac[1];
        const double u = rel.x() / kAffineUnit, v = rel.y() / kAffineUnit;
        const double row0[kParams] = {1, 0, u, v, 0, 0};
        const double row1[kParams] = {0, 1, 0, 0, u, v};
        std::copy(row0, row0 + kParams, j);
        std::copy(row1, row1 + kParams, j + kParams);
      }
    }
    return true;
  }

 private:
  const core::RpcCamera* cam_;
  Eigen::Vector2d obs_, centre_;
};

// Gaussian prior on a view's bias parameters (zero mean).
class PriorCost : public ceres::SizedCostFunction<kParams, kParams> {
 public:
  explicit PriorCost(Eigen::Matrix<double, kParams, 1> inv_sigma) : w_(std::move(inv_sigma)) {}
  bool Evaluate(double const* const* p, double* r, double** jac) const override {
    for (int i = 0; i < kParams; ++i) r[i] = w_(i) * p[0][i];
    if (jac && jac[0]) {
      std::fill(jac[0], jac[0] + kParams * kParams, 0.0);
      for (int i = 0; i < kParams; ++i) jac[0][i * kParams + i] = w_(i);
    }
    return true;
  }

 private:
  Eigen::Matrix<double, kParams, 1> w_;
};

// Zero-mean gauge: the sum of the views' parameters is held at zero by a stiff residual.
class ZeroMeanCost : public ceres::CostFunction {
 public:
  ZeroMeanCost(int n, double weight) : n_(n), w_(weight) {
    set_num_residuals(kParams);
    for (int i = 0; i < n; ++i) mutable_parameter_block_sizes()->push_back(kParams);
  }
  bool Evaluate(double const* const* p, double* r, double** jac) const override {
    for (int k = 0; k < kParams; ++k) {
      r[k] = 0;
      for (int i = 0; i < n_; ++i) r[k] += w_ * p[i][k];
    }
    if (jac) {
      for (int i = 0; i < n_; ++i) {
        if (!jac[i]) continue;
        std::fill(jac[i], jac[i] + kParams * kParams, 0.0);
        for (int k = 0; k < kParams; ++k) jac[i][k * kParams + k] = w_;
      }
    }
    return true;
  }

 private:
  int n_;
  double w_;
};

ResidualStats Stats(std::vector<double> v) {
  ResidualStats s;
  s.observations = static_cast<int>(v.size());
  if (v.empty()) return s;
  double ss = 0;
  for (double x : v) ss += x * x;
  s.rms_px = std::sqrt(ss / v.size());
  s.max_px = *std::max_element(v.begin(), v.end());
  const size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  s.median_px = v[k];
  return s;
}

struct Observation {
  int view;
  Eigen::Vector2d pixel;
};

// A 3D tie point: one pairwise match, or a track of matches that share image points.
struct TiePoint {
  std::vector<std::pair<int, int>> members;                 // (pair, match) it was built from
  Eigen::Vector3d ground;                                   // lon, lat (degrees), h (metres)
  std::vector<Observation> obs;                             // at most one per view
  Eigen::Vector3d ground_before = Eigen::Vector3d::Zero();  // triangulated, uncorrected RPCs
  bool active = true;
};

std::string ViewList(const std::vector<int>& ids, const std::vector<ViewInput>& views) {
  std::string s;
  for (int i : ids) s += (s.empty() ? "" : ", ") + views[i].name;
  return s;
}

int PairCount(const PairTiePoints& p) { return static_cast<int>(p.matches.size()); }

// Marks the views with fewer than min_tie_points tie points (in pairs that count) as excluded;
// stops instead under WeakViewPolicy::kStop, and when the reference is among them.
void ExcludeWeakViews(const std::vector<ViewInput>& views, const std::vector<PairTiePoints>& pairs,
                      const BundleOptions& o, BundleResult& res) {
  const int n = static_cast<int>(views.size());
  std::vector<int> count(n, 0);
  std::vector<bool> overlaps(n, false);
  for (const PairTiePoints& p : pairs) {
    if (!p.overlap.empty()) overlaps[p.image1] = overlaps[p.image2] = true;
    if (PairCount(p) < o.min_pair_tie_points) continue;
    count[p.image1] += PairCount(p);
    count[p.image2] += PairCount(p);
  }
  std::vector<int> weak;
  for (int i = 0; i < n; ++i) {
    if (count[i] >= o.min_tie_points) continue;
    weak.push_back(i);
    res.views[i].excluded = true;
    res.views[i].reason = !overlaps[i]
                              ? "overlaps no other image"
                              : fmt::format("only {} tie points with the other images (minimum {})",
                                            count[i], o.min_tie_points);
  }
  if (!weak.empty()) {
    std::string what;
    for (int i : weak) what += fmt::format("\n  {}: {}", views[i].name, res.views[i].reason);
    if (o.on_weak_view == WeakViewPolicy::kStop)
      throw core::Error("bundle adjustment: weakly tied images (on_weak_view = stop):" + what +
                        "\n  use more overlapping images, or --on-weak-view exclude");
    core::LogWarn("orientation", "excluding {} image(s) from the adjustment:{}", weak.size(), what);
  }
  if (res.views[o.reference].excluded)
    throw core::Error(fmt::format(
        "bundle adjustment: the reference image {} cannot be adjusted ({}); choose another "
        "reference (--reference)",
        views[o.reference].name, res.views[o.reference].reason));
}

// Connected components of the tie-point graph among the views not excluded (-1 for those);
// returns the number of components.
int TieComponents(const std::vector<PairTiePoints>& pairs, const BundleOptions& o,
                  const std::vector<ViewResult>& rv, std::vector<int>& comp) {
  const int n = static_cast<int>(rv.size());
  comp.assign(n, -1);
  int ncomp = 0;
  for (int s = 0; s < n; ++s) {
    if (rv[s].excluded || comp[s] >= 0) continue;
    std::vector<int> stack{s};
    comp[s] = ncomp;
    while (!stack.empty()) {
      const int v = stack.back();
      stack.pop_back();
      for (const PairTiePoints& p : pairs) {
        if (PairCount(p) < o.min_pair_tie_points) continue;
        for (auto [a, b] : {std::pair{p.image1, p.image2}, std::pair{p.image2, p.image1}}) {
          if (a == v && !rv[b].excluded && comp[b] < 0) {
            comp[b] = ncomp;
            stack.push_back(b);
          }
        }
      }
    }
    ++ncomp;
  }
  return ncomp;
}

// Excludes the single views that no tie points connect to the reference's component; a
// disconnected group of several views (or any, under WeakViewPolicy::kStop) is an error.
void ExcludeDisconnectedViews(const std::vector<ViewInput>& views,
                              const std::vector<PairTiePoints>& pairs, const BundleOptions& o,
                              BundleResult& res) {
  std::vector<int> comp;
  const int ncomp = TieComponents(pairs, o, res.views, comp);
  if (ncomp <= 1) return;
  const int n = static_cast<int>(views.size());
  std::vector<std::vector<int>> members(ncomp);
  for (int i = 0; i < n; ++i)
    if (comp[i] >= 0) members[comp[i]].push_back(i);
  std::string list;
  bool multi = false;
  for (int c = 0; c < ncomp; ++c) {
    list += "\n  {" + ViewList(members[c], views) + "}";
    multi = multi || (c != comp[o.reference] && members[c].size() > 1);
  }
  if (multi || o.on_weak_view == WeakViewPolicy::kStop)
    throw core::Error(
        "bundle adjustment: the image graph is disconnected (no tie points between these "
        "groups):" +
        list + "\n  add images that overlap both groups, or orient each group separately");
  for (int i = 0; i < n; ++i) {
    if (comp[i] < 0 || comp[i] == comp[o.reference]) continue;
    res.views[i].excluded = true;
    res.views[i].reason =
        "no tie points connect it to the reference image " + views[o.reference].name;
    core::LogWarn("orientation", "excluding {}: {}", views[i].name, res.views[i].reason);
  }
}

// One image point of a match: side 0 in the pair's image 1, side 1 in its image 2.
struct TieNode {
  int pair, match, side;
};

class TieNodes {
 public:
  // The matches of the pairs that count and join two views still in, two nodes each (side 0,
  // then side 1).
  TieNodes(const std::vector<PairTiePoints>& pairs, const BundleOptions& o,
           const std::vector<ViewResult>& rv)
      : pairs_(pairs) {
    for (size_t pi = 0; pi < pairs.size(); ++pi) {
      const PairTiePoints& p = pairs[pi];
      if (rv[p.image1].excluded || rv[p.image2].excluded) continue;
      if (PairCount(p) < o.min_pair_tie_points) continue;
      for (size_t k = 0; k < p.matches.size(); ++k)
        for (int side : {0, 1}) nodes_.push_back({static_cast<int>(pi), static_cast<int>(k), side});
    }
  }
  size_t size() const { return nodes_.size(); }
  const TieNode& operator[](size_t i) const { return nodes_[i]; }
  int View(size_t i) const {
    return nodes_[i].side == 0 ? pairs_[nodes_[i].pair].image1 : pairs_[nodes_[i].pair].image2;
  }
  Eigen::Vector2d Pixel(size_t i) const {
    const TieMatch& m = pairs_[nodes_[i].pair].matches[nodes_[i].match];
    return nodes_[i].side == 0 ? m.p1 : m.p2;
  }

 private:
  const std::vector<PairTiePoints>& pairs_;
  std::vector<TieNode> nodes_;
};

// Union-find with path halving; Unite(a, b) hangs a's root under b's.
class DisjointSets {
 public:
  explicit DisjointSets(size_t n) : parent_(n) { std::iota(parent_.begin(), parent_.end(), 0); }
  int Find(int x) {
    while (parent_[x] != x) x = parent_[x] = parent_[parent_[x]];
    return x;
  }
  void Unite(int a, int b) { parent_[Find(a)] = Find(b); }

 private:
  std::vector<int> parent_;
};

// Groups of nodes that are one tie point: each match's two nodes, joined (track_merge_px > 0)
// with the nodes of other pairs within track_merge_px in the same view. Keyed by the group's root.
std::map<int, std::vector<int>> TieGroups(const TieNodes& nodes, double track_merge_px) {
  DisjointSets sets(nodes.size());
  for (size_t i = 0; i + 1 < nodes.size(); i += 2)
    sets.Unite(static_cast<int>(i), static_cast<int>(i + 1));
  if (track_merge_px > 0) {
    // Spatial hash per view, cells of track_merge_px.
    std::map<std::tuple<int, int64_t, int64_t>, std::vector<int>> cells;
    const double cell = track_merge_px;
    for (size_t i = 0; i < nodes.size(); ++i) {
      const Eigen::Vector2d px = nodes.Pixel(i);
      cells[{nodes.View(i), static_cast<int64_t>(std::floor(px.x() / cell)),
             static_cast<int64_t>(std::floor(px.y() / cell))}]
          .push_back(static_cast<int>(i));
    }
    for (size_t i = 0; i < nodes.size(); ++i) {
      const Eigen::Vector2d px = nodes.Pixel(i);
      const int v = nodes.View(i);
      const int64_t cx = static_cast<int64_t>(std::floor(px.x() / cell));
      const int64_t cy = static_cast<int64_t>(std::floor(px.y() / cell));
      for (int64_t dy = -1; dy <= 1; ++dy)
        for (int64_t dx = -1; dx <= 1; ++dx) {
          auto it = cells.find({v, cx + dx, cy + dy});
          if (it == cells.end()) continue;
          for (int j : it->second)
            if (nodes[j].pair != nodes[i].pair && (nodes.Pixel(j) - px).norm() <= track_merge_px)
              sets.Unite(static_cast<int>(i), j);
        }
    }
  }
  std::map<int, std::vector<int>> groups;
  for (size_t i = 0; i < nodes.size(); ++i)
    groups[sets.Find(static_cast<int>(i))].push_back(static_cast<int>(i));
  return groups;
}

// Appends the tie point of `members` (nodes): one observation per view (the mean of its points),
// initialised on the first match's image-1 ray at the match height; none when that fails.
void AddTiePoint(const std::vector<int>& members, const TieNodes& nodes,
                 const std::vector<ViewInput>& views, const std::vector<PairTiePoints>& pairs,
                 std::vector<TiePoint>& tps) {
  TiePoint t;
  std::map<int, std::vector<Eigen::Vector2d>> per_view;
  for (int i : members) {
    per_view[nodes.View(i)].push_back(nodes.Pixel(i));
    if (nodes[i].side == 0) t.members.emplace_back(nodes[i].pair, nodes[i].match);
  }
  for (const auto& [v, pxs] : per_view) {
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const Eigen::Vector2d& q : pxs) mean += q;
    t.obs.push_back({v, mean / static_cast<double>(pxs.size())});
  }
  const TieMatch& m = pairs[t.members[0].first].matches[t.members[0].second];
  const core::LocalizeResult g =
      views[pairs[t.members[0].first].image1].camera->Localize(m.p1.x(), m.p1.y(), m.height, 1e-6);
  if (!g.converged) return;
  t.ground = {g.lon, g.lat, m.height};
  tps.push_back(std::move(t));
}

// The tie points of the views still in. Matches of different pairs that share an image point
// (same view, within track_merge_px) are joined into one multi-view track: pairwise points only
// see the cross-epipolar part of a relative bias, tracks see more.
std::vector<TiePoint> BuildTiePoints(const std::vector<ViewInput>& views,
                                     const std::vector<PairTiePoints>& pairs,
                                     const BundleOptions& o, const std::vector<ViewResult>& rv) {
  const TieNodes nodes(pairs, o, rv);
  std::vector<TiePoint> tps;
  for (const auto& group : TieGroups(nodes, o.track_merge_px)) {
    const std::vector<int>& members = group.second;
    // A track is kept only when its points agree within each view; otherwise (a chain of
    // near neighbours) its matches stay pairwise.
    std::map<int, std::vector<Eigen::Vector2d>> per_view;
    for (int i : members) per_view[nodes.View(i)].push_back(nodes.Pixel(i));
    bool consistent = true;
    for (const auto& [v, pxs] : per_view)
      for (const Eigen::Vector2d& q : pxs)
        consistent = consistent && (q - pxs[0]).norm() <= 2 * o.track_merge_px;
    if (consistent) {
      AddTiePoint(members, nodes, views, pairs, tps);
      continue;
    }
    for (int i0 : members) {
      // The pairwise match: its side-0 node and the side-1 node that follows it.
      if (nodes[i0].side == 0) AddTiePoint({i0, i0 + 1}, nodes, views, pairs, tps);
    }
  }
  return tps;
}

using BiasParams = std::array<double, kParams>;

// The tie points and the views' bias parameters being solved, with their residuals.
class BiasProblem {
 public:
  BiasProblem(const std::vector<ViewInput>& views, const BundleOptions& o,
              std::vector<TiePoint> tps)
      : views_(views), o_(o), tps_(std::move(tps)), params_(views.size()), centre_(views.size()) {
    for (auto& q : params_) q.fill(0.0);
    for (size_t i = 0; i < views.size(); ++i)
      centre_[i] = {views[i].width / 2.0, views[i].height / 2.0};
  }

  const std::vector<TiePoint>& tie_points() const { return tps_; }
  const BiasParams& params(int view) const { return params_[view]; }
  const Eigen::Vector2d& centre(int view) const { return centre_[view]; }

  // Reprojection residual norm of observation k of t, pixels; `before` = the uncorrected
  // triangulation (zero biases, ground_before).
  double Residual(const TiePoint& t, size_t k, bool before) const {
    static const BiasParams kZero{};
    const Observation& ob = t.obs[k];
    const auto& q = before ? kZero : params_[ob.view];
    const Eigen::Vector3d& x = before ? t.ground_before : t.ground;
    const Eigen::Vector2d raw = views_[ob.view].camera->Project(x.x(), x.y(), x.z());
    Eigen::Matrix2d d;
    d << q[2], q[3], q[4], q[5];
    return (raw + Eigen::Vector2d(q[0], q[1]) + d / kAffineUnit * (raw - centre_[ob.view]) -
            ob.pixel)
        .norm();
  }

  // Residual statistics of the active tie points' observations in `view` (-1: all views).
  ResidualStats StatsOf(int view, bool before) const {
    std::vector<double> v;
    for (const TiePoint& t : tps_) {
      if (!t.active) continue;
      for (size_t k = 0; k < t.obs.size(); ++k)
        if (view < 0 || t.obs[k].view == view) v.push_back(Residual(t, k, before));
    }
    return Stats(v);
  }

  // The tie points triangulated with the uncorrected RPCs, kept as ground_before.
  void TriangulateBefore(BundleResult& res) {
    Solve(true, res);
    for (TiePoint& t : tps_) t.ground_before = t.ground;
  }

  // One Ceres solve over the active tie points; `fix_biases` = triangulation only. Adds its
  // iterations and termination to `res`.
  void Solve(bool fix_biases, BundleResult& res) {
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
    po.loss_function_ownership = ceres::TAKE_OWNERSHIP;
    ceres::Problem problem(po);
    AddReprojections(problem);
    AddPriorsAndGauge(problem, fix_biases);
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::DENSE_SCHUR;
    so.max_num_iterations = o_.max_iterations;
    so.function_tolerance = 1e-12;
    so.parameter_tolerance = 1e-12;
    so.gradient_tolerance = 1e-14;
    so.num_threads = 1;
    so.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    res.iterations += static_cast<int>(summary.iterations.size());
    res.termination = summary.message;
    if (!summary.IsSolutionUsable())
      throw core::Error("bundle adjustment: Ceres failed: " + summary.message);
  }

  // Rounds of rejecting the tie points whose worst residual exceeds the threshold, each followed
  // by a new solve; stops early when a round rejects nothing. Adds the rejected to `res`.
  void RejectOutliers(BundleResult& res) {
    for (int round = 0; round < o_.outlier_rounds; ++round) {
      std::vector<double> all;
      for (const TiePoint& t : tps_)
        if (t.active)
          for (size_t k = 0; k < t.obs.size(); ++k) all.push_back(Residual(t, k, false));
      const double thr =
          std::max(o_.outlier_floor_px, o_.outlier_sigmas * 1.4826 * Stats(all).median_px);
      int dropped = 0;
      for (TiePoint& t : tps_) {
        if (!t.active) continue;
        double worst = 0;
        for (size_t k = 0; k < t.obs.size(); ++k) worst = std::max(worst, Residual(t, k, false));
        if (worst > thr) {
          t.active = false;
          ++dropped;
        }
      }
      res.rejected += dropped;
      if (dropped == 0) break;
      Solve(false, res);
    }
  }

 private:
  void AddReprojections(ceres::Problem& problem) {
    for (TiePoint& t : tps_) {
      if (!t.active) continue;
      for (const Observation& ob : t.obs) {
        ceres::LossFunction* loss =
            o_.loss == LossType::kHuber
                ? static_cast<ceres::LossFunction*>(new ceres::HuberLoss(o_.loss_scale_px))
            : o_.loss == LossType::kCauchy ? new ceres::CauchyLoss(o_.loss_scale_px)
                                           : nullptr;
        problem.AddResidualBlock(
            new ReprojectionCost(views_[ob.view].camera, ob.pixel, centre_[ob.view]), loss,
            t.ground.data(), params_[ob.view].data());
      }
    }
  }

  // The views' bias blocks: constant (fix_biases, the reference under Gauge::kReference) or free
  // with the weak prior, the shift model's subset manifold and the zero-mean gauge.
  void AddPriorsAndGauge(ceres::Problem& problem, bool fix_biases) {
    std::vector<double*> free_blocks;
    for (size_t i = 0; i < params_.size(); ++i) {
      double* q = params_[i].data();
      if (!problem.HasParameterBlock(q)) continue;
      const bool fixed =
          fix_biases || (o_.gauge == Gauge::kReference && static_cast<int>(i) == o_.reference);
      if (fixed) {
        problem.SetParameterBlockConstant(q);
        continue;
      }
      free_blocks.push_back(q);
      if (o_.model == BiasModel::kShift) {
        problem.SetManifold(q, new ceres::SubsetManifold(kParams, {2, 3, 4, 5}));
      }
      Eigen::Matrix<double, kParams, 1> w;
      w << 1 / o_.shift_prior_px, 1 / o_.shift_prior_px, 1 / o_.affine_prior_px_per_kpx,
          1 / o_.affine_prior_px_per_kpx, 1 / o_.affine_prior_px_per_kpx,
          1 / o_.affine_prior_px_per_kpx;
      problem.AddResidualBlock(new PriorCost(w), nullptr, q);
    }
    if (!fix_biases && o_.gauge == Gauge::kZeroMean && free_blocks.size() > 1) {
      problem.AddResidualBlock(new ZeroMeanCost(static_cast<int>(free_blocks.size()), 1e4), nullptr,
                               free_blocks);
    }
  }

  const std::vector<ViewInput>& views_;
  const BundleOptions& o_;
  std::vector<TiePoint> tps_;
  std::vector<BiasParams> params_;
  std::vector<Eigen::Vector2d> centre_;
};

// corrected = raw + b + D (raw - c) = (I + D) raw + (b - D c)
core::ImageCorrection CorrectionOf(const BiasParams& q, const Eigen::Vector2d& centre,
                                   BiasModel model) {
  Eigen::Matrix2d d;
  d << q[2], q[3], q[4], q[5];
  d /= kAffineUnit;
  Eigen::Matrix<double, 2, 3> m;
  m.leftCols<2>() = Eigen::Matrix2d::Identity() + d;
  m.col(2) = Eigen::Vector2d(q[0], q[1]) - d * centre;
  return model == BiasModel::kShift ? core::ImageCorrection::Shift(q[0], q[1])
                                    : core::ImageCorrection::Affine(m);
}

// Residual statistics before and after over the same final inlier set (so the two are
// comparable), the views' corrections and tie-point counts.
void FillViewResults(const BiasProblem& bp, BiasModel model, BundleResult& res) {
  const int n = static_cast<int>(res.views.size());
  res.after = bp.StatsOf(-1, false);
  res.before = bp.StatsOf(-1, true);
  for (int i = 0; i < n; ++i) {
    ViewResult& v = res.views[i];
    v.before = bp.StatsOf(i, true);
    v.after = bp.StatsOf(i, false);
    if (!v.excluded) v.correction = CorrectionOf(bp.params(i), bp.centre(i), model);
  }
  for (const TiePoint& t : bp.tie_points()) {
    if (!t.active) continue;
    ++res.tie_points;
    for (const Observation& ob : t.obs) ++res.views[ob.view].tie_points;
  }
}

// Per pair: inlier flags and the vertical parallax of the inliers before/after.
void FillPairResults(const std::vector<ViewInput>& views, const std::vector<PairTiePoints>& pairs,
                     const std::vector<TiePoint>& tps, BundleResult& res) {
  res.pairs.resize(pairs.size());
  for (size_t pi = 0; pi < pairs.size(); ++pi) {
    PairResult& pr = res.pairs[pi];
    pr.image1 = pairs[pi].image1;
    pr.image2 = pairs[pi].image2;
    pr.tie_points = PairCount(pairs[pi]);
    pr.inlier.assign(pairs[pi].matches.size(), false);
  }
  for (const TiePoint& t : tps)
    if (t.active)
      for (const auto& [pair, match] : t.members) res.pairs[pair].inlier[match] = true;
  for (size_t pi = 0; pi < pairs.size(); ++pi) {
    PairResult& pr = res.pairs[pi];
    std::vector<TieMatch> in;
    for (size_t k = 0; k < pr.inlier.size(); ++k)
      if (pr.inlier[k]) in.push_back(pairs[pi].matches[k]);
    pr.inliers = static_cast<int>(in.size());
    if (in.empty()) continue;
    const core::RpcCamera& a = *views[pr.image1].camera;
    const core::RpcCamera& b = *views[pr.image2].camera;
    pr.parallax_before = ParallaxStats(a, b, in);
    core::RpcCamera ca = a, cb = b;
    ca.set_correction(res.views[pr.image1].correction);
    cb.set_correction(res.views[pr.image2].correction);
    pr.parallax_after = ParallaxStats(ca, cb, in);
  }
}

}  // namespace

BiasModel ParseBiasModel(const std::string& s, const std::string& option) {
  if (s == "shift") return BiasModel::kShift;
  if (s == "affine") return BiasModel::kAffine;
  throw core::Error(option + ": unknown bias model '" + s + "'; use shift or affine");
}
LossType ParseLossType(const std::string& s, const std::string& option) {
  if (s == "none") return LossType::kNone;
  if (s == "huber") return LossType::kHuber;
  if (s == "cauchy") return LossType::kCauchy;
  throw core::Error(option + ": unknown loss '" + s + "'; use huber, cauchy or none");
}
Gauge ParseGauge(const std::string& s, const std::string& option) {
  if (s == "reference") return Gauge::kReference;
  if (s == "zero-mean") return Gauge::kZeroMean;
  throw core::Error(option + ": unknown gauge '" + s + "'; use reference or zero-mean");
}
WeakViewPolicy ParseWeakViewPolicy(const std::string& s, const std::string& option) {
  if (s == "exclude") return WeakViewPolicy::kExclude;
  if (s == "stop") return WeakViewPolicy::kStop;
  throw core::Error(option + ": unknown policy '" + s + "'; use exclude or stop");
}
std::string Name(BiasModel m) { return m == BiasModel::kShift ? "shift" : "affine"; }
std::string Name(LossType l) {
  return l == LossType::kNone ? "none" : l == LossType::kHuber ? "huber" : "cauchy";
}
std::string Name(Gauge g) { return g == Gauge::kReference ? "reference" : "zero-mean"; }
std::string Name(WeakViewPolicy p) { return p == WeakViewPolicy::kExclude ? "exclude" : "stop"; }

core::Status BundleOptions::Validate() const {
  if (!(loss_scale_px > 0))
    return core::Status::Failure("bundle adjustment: loss_scale_px must be > 0 pixels");
  if (!(outlier_floor_px > 0) || !(outlier_sigmas > 0) || outlier_rounds < 0)
    return core::Status::Failure(
        "bundle adjustment: outlier_floor_px and outlier_sigmas must be > 0, outlier_rounds >= 0");
  if (min_tie_points < 1 || min_pair_tie_points < 1)
    return core::Status::Failure(
        "bundle adjustment: min_tie_points and min_pair_tie_points must be >= 1");
  if (!(shift_prior_px > 0) || !(affine_prior_px_per_kpx > 0))
    return core::Status::Failure("bundle adjustment: priors must be > 0");
  if (!(track_merge_px >= 0))
    return core::Status::Failure("bundle adjustment: track_merge_px must be >= 0 pixels");
  if (max_iterations < 1)
    return core::Status::Failure("bundle adjustment: max_iterations must be >= 1");
  if (reference < 0) return core::Status::Failure("bundle adjustment: reference must be >= 0");
  return core::Status::Ok();
}

ResidualStats SummariseResiduals(std::vector<double> values) { return Stats(std::move(values)); }

ResidualStats ParallaxStats(const core::RpcCamera& cam1, const core::RpcCamera& cam2,
                            const std::vector<TieMatch>& matches) {
  std::vector<double> v;
  for (const TieMatch& m : matches) {
    const EpipolarFit e = FitEpipolar(cam1, cam2, m.p1, m.p2, m.height, 1e-6);
    if (e.converged) v.push_back(std::abs(e.cross_px));
  }
  return Stats(v);
}

BundleResult AdjustBundle(const std::vector<ViewInput>& views,
                          const std::vector<PairTiePoints>& pairs, const BundleOptions& o) {
  o.Validate().ThrowIfError();
  const auto t0 = std::chrono::steady_clock::now();
  const int n = static_cast<int>(views.size());
  if (n < 2)
    throw core::Error("bundle adjustment: needs at least 2 images, got " + std::to_string(n));
  if (o.reference >= n)
    throw core::Error(
        fmt::format("bundle adjustment: reference image index {} out of range "
                    "(there are {} images)",
                    o.reference, n));
  BundleResult res;
  res.reference = o.reference;
  res.views.resize(n);
  ExcludeWeakViews(views, pairs, o, res);
  ExcludeDisconnectedViews(views, pairs, o, res);

  BiasProblem bp(views, o, BuildTiePoints(views, pairs, o, res.views));
  res.tracks = 0;
  for (const TiePoint& t : bp.tie_points()) res.tracks += t.obs.size() > 2 ? 1 : 0;
  if (bp.tie_points().empty()) throw core::Error("bundle adjustment: no tie points to adjust");
  bp.TriangulateBefore(res);
  bp.Solve(false, res);
  bp.RejectOutliers(res);
  FillViewResults(bp, o.model, res);
  FillPairResults(views, pairs, bp.tie_points(), res);
  res.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  core::LogInfo("orientation",
                "bundle adjustment: {} tie points ({} rejected), residual rms {:.3f} -> {:.3f} px, "
                "{:.2f} s",
                res.tie_points, res.rejected, res.before.rms_px, res.after.rms_px, res.seconds);
  return res;
}

}  // namespace sat2dsm::orientation

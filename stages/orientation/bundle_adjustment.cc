// RPC bias bundle adjustment (see bundle_adjustment.h).
#include "stages/orientation/bundle_adjustment.h"

#include <ceres/ceres.h>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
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

  // Which views are tied well enough: per-view counts and whether they overlap anything.
  std::vector<int> count(n, 0);
  std::vector<bool> overlaps(n, false);
  for (const PairTiePoints& p : pairs) {
    if (!p.overlap.empty()) overlaps[p.image1] = overlaps[p.image2] = true;
    if (static_cast<int>(p.matches.size()) < o.min_pair_tie_points) continue;
    count[p.image1] += static_cast<int>(p.matches.size());
    count[p.image2] += static_cast<int>(p.matches.size());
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

  // Connected components of the tie-point graph among the remaining views.
  std::vector<int> comp(n, -1);
  int ncomp = 0;
  for (int s = 0; s < n; ++s) {
    if (res.views[s].excluded || comp[s] >= 0) continue;
    std::vector<int> stack{s};
    comp[s] = ncomp;
    while (!stack.empty()) {
      const int v = stack.back();
      stack.pop_back();
      for (const PairTiePoints& p : pairs) {
        if (static_cast<int>(p.matches.size()) < o.min_pair_tie_points) continue;
        for (auto [a, b] : {std::pair{p.image1, p.image2}, std::pair{p.image2, p.image1}}) {
          if (a == v && !res.views[b].excluded && comp[b] < 0) {
            comp[b] = ncomp;
            stack.push_back(b);
          }
        }
      }
    }
    ++ncomp;
  }
  if (ncomp > 1) {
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

  // Tie points, initialised on image 1's ray at the match height. Matches of different pairs
  // that share an image point (same view, within track_merge_px) are joined into one multi-view
  // track: pairwise points only see the cross-epipolar part of a relative bias, tracks see more.
  struct Node {
    int pair, match, side;
  };
  std::vector<Node> nodes;
  for (size_t pi = 0; pi < pairs.size(); ++pi) {
    const PairTiePoints& p = pairs[pi];
    if (res.views[p.image1].excluded || res.views[p.image2].excluded) continue;
    if (static_cast<int>(p.matches.size()) < o.min_pair_tie_points) continue;
    for (size_t k = 0; k < p.matches.size(); ++k)
      for (int side : {0, 1}) nodes.push_back({static_cast<int>(pi), static_cast<int>(k), side});
  }
  auto node_view = [&](const Node& nd) {
    return nd.side == 0 ? pairs[nd.pair].image1 : pairs[nd.pair].image2;
  };
  auto node_pixel = [&](const Node& nd) {
    const TieMatch& m = pairs[nd.pair].matches[nd.match];
    return nd.side == 0 ? m.p1 : m.p2;
  };
  std::vector<int> parent(nodes.size());
  std::iota(parent.begin(), parent.end(), 0);
  std::function<int(int)> find = [&](int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  auto unite = [&](int a, int b) { parent[find(a)] = find(b); };
  for (size_t i = 0; i + 1 < nodes.size(); i += 2)
    unite(static_cast<int>(i), static_cast<int>(i + 1));
  if (o.track_merge_px > 0) {
    // Spatial hash per view, cells of track_merge_px.
    std::map<std::tuple<int, int64_t, int64_t>, std::vector<int>> cells;
    const double cell = o.track_merge_px;
    for (size_t i = 0; i < nodes.size(); ++i) {
      const Eigen::Vector2d px = node_pixel(nodes[i]);
      cells[{node_view(nodes[i]), static_cast<int64_t>(std::floor(px.x() / cell)),
             static_cast<int64_t>(std::floor(px.y() / cell))}]
          .push_back(static_cast<int>(i));
    }
    for (size_t i = 0; i < nodes.size(); ++i) {
      const Eigen::Vector2d px = node_pixel(nodes[i]);
      const int v = node_view(nodes[i]);
      const int64_t cx = static_cast<int64_t>(std::floor(px.x() / cell));
      const int64_t cy = static_cast<int64_t>(std::floor(px.y() / cell));
      for (int64_t dy = -1; dy <= 1; ++dy)
        for (int64_t dx = -1; dx <= 1; ++dx) {
          auto it = cells.find({v, cx + dx, cy + dy});
          if (it == cells.end()) continue;
          for (int j : it->second)
            if (nodes[j].pair != nodes[i].pair &&
                (node_pixel(nodes[j]) - px).norm() <= o.track_merge_px)
              unite(static_cast<int>(i), j);
        }
    }
  }
  std::map<int, std::vector<int>> groups;
  for (size_t i = 0; i < nodes.size(); ++i)
    groups[find(static_cast<int>(i))].push_back(static_cast<int>(i));
  std::vector<TiePoint> tps;
  auto add_point = [&](const std::vector<int>& members) {
    TiePoint t;
    std::map<int, std::vector<Eigen::Vector2d>> per_view;
    for (int i : members) {
      per_view[node_view(nodes[i])].push_back(node_pixel(nodes[i]));
      if (nodes[i].side == 0) t.members.emplace_back(nodes[i].pair, nodes[i].match);
    }
    for (const auto& [v, pxs] : per_view) {
      Eigen::Vector2d mean = Eigen::Vector2d::Zero();
      for (const Eigen::Vector2d& q : pxs) mean += q;
      t.obs.push_back({v, mean / static_cast<double>(pxs.size())});
    }
    const TieMatch& m = pairs[t.members[0].first].matches[t.members[0].second];
    const core::LocalizeResult g = views[pairs[t.members[0].first].image1].camera->Localize(
        m.p1.x(), m.p1.y(), m.height, 1e-6);
    if (!g.converged) return;
    t.ground = {g.lon, g.lat, m.height};
    tps.push_back(std::move(t));
  };
  for (const auto& group : groups) {
    const std::vector<int>& members = group.second;
    // A track is kept only when its points agree within each view; otherwise (a chain of
    // near neighbours) its matches stay pairwise.
    std::map<int, std::vector<Eigen::Vector2d>> per_view;
    for (int i : members) per_view[node_view(nodes[i])].push_back(node_pixel(nodes[i]));
    bool consistent = true;
    for (const auto& [v, pxs] : per_view)
      for (const Eigen::Vector2d& q : pxs)
        consistent = consistent && (q - pxs[0]).norm() <= 2 * o.track_merge_px;
    if (consistent) {
      add_point(members);
      continue;
    }
    for (int i0 : members) {
      // The pairwise match: its side-0 node and the side-1 node that follows it.
      if (nodes[i0].side == 0) add_point({i0, i0 + 1});
    }
  }
  res.tracks = 0;
  for (const TiePoint& t : tps) res.tracks += t.obs.size() > 2 ? 1 : 0;
  std::vector<std::array<double, kParams>> params(n);
  for (auto& q : params) q.fill(0.0);
  std::vector<Eigen::Vector2d> centre(n);
  for (int i = 0; i < n; ++i) centre[i] = {views[i].width / 2.0, views[i].height / 2.0};

  bool before_mode = false;  // residuals of the uncorrected triangulation
  const std::array<double, kParams> zero{};
  auto residual_norm = [&](const TiePoint& t, size_t k) {
    const Observation& ob = t.obs[k];
    const auto& q = before_mode ? zero : params[ob.view];
    const Eigen::Vector3d& x = before_mode ? t.ground_before : t.ground;
    const Eigen::Vector2d raw = views[ob.view].camera->Project(x.x(), x.y(), x.z());
    Eigen::Matrix2d d;
    d << q[2], q[3], q[4], q[5];
    return (raw + Eigen::Vector2d(q[0], q[1]) + d / kAffineUnit * (raw - centre[ob.view]) -
            ob.pixel)
        .norm();
  };

  // One Ceres solve over the active tie points; `fix_biases` = triangulation only.
  auto solve = [&](bool fix_biases) {
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
    po.loss_function_ownership = ceres::TAKE_OWNERSHIP;
    ceres::Problem problem(po);
    for (TiePoint& t : tps) {
      if (!t.active) continue;
      for (const Observation& ob : t.obs) {
        ceres::LossFunction* loss =
            o.loss == LossType::kHuber
                ? static_cast<ceres::LossFunction*>(new ceres::HuberLoss(o.loss_scale_px))
            : o.loss == LossType::kCauchy ? new ceres::CauchyLoss(o.loss_scale_px)
                                          : nullptr;
        problem.AddResidualBlock(
            new ReprojectionCost(views[ob.view].camera, ob.pixel, centre[ob.view]), loss,
            t.ground.data(), params[ob.view].data());
      }
    }
    std::vector<double*> free_blocks;
    for (int i = 0; i < n; ++i) {
      double* q = params[i].data();
      if (!problem.HasParameterBlock(q)) continue;
      const bool fixed = fix_biases || (o.gauge == Gauge::kReference && i == o.reference);
      if (fixed) {
        problem.SetParameterBlockConstant(q);
        continue;
      }
      free_blocks.push_back(q);
      if (o.model == BiasModel::kShift) {
        problem.SetManifold(q, new ceres::SubsetManifold(kParams, {2, 3, 4, 5}));
      }
      Eigen::Matrix<double, kParams, 1> w;
      w << 1 / o.shift_prior_px, 1 / o.shift_prior_px, 1 / o.affine_prior_px_per_kpx,
          1 / o.affine_prior_px_per_kpx, 1 / o.affine_prior_px_per_kpx,
          1 / o.affine_prior_px_per_kpx;
      problem.AddResidualBlock(new PriorCost(w), nullptr, q);
    }
    if (!fix_biases && o.gauge == Gauge::kZeroMean && free_blocks.size() > 1) {
      problem.AddResidualBlock(new ZeroMeanCost(static_cast<int>(free_blocks.size()), 1e4), nullptr,
                               free_blocks);
    }
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::DENSE_SCHUR;
    so.max_num_iterations = o.max_iterations;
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
  };

  auto stats_of = [&](int view) {
    std::vector<double> v;
    for (const TiePoint& t : tps) {
      if (!t.active) continue;
      for (size_t k = 0; k < t.obs.size(); ++k)
        if (view < 0 || t.obs[k].view == view) v.push_back(residual_norm(t, k));
    }
    return Stats(v);
  };

  if (tps.empty()) throw core::Error("bundle adjustment: no tie points to adjust");
  // Before: the tie points triangulated with the uncorrected RPCs.
  solve(true);
  for (TiePoint& t : tps) t.ground_before = t.ground;

  solve(false);
  for (int round = 0; round < o.outlier_rounds; ++round) {
    std::vector<double> all;
    for (const TiePoint& t : tps)
      if (t.active)
        for (size_t k = 0; k < t.obs.size(); ++k) all.push_back(residual_norm(t, k));
    const double thr =
        std::max(o.outlier_floor_px, o.outlier_sigmas * 1.4826 * Stats(all).median_px);
    int dropped = 0;
    for (TiePoint& t : tps) {
      if (!t.active) continue;
      double worst = 0;
      for (size_t k = 0; k < t.obs.size(); ++k) worst = std::max(worst, residual_norm(t, k));
      if (worst > thr) {
        t.active = false;
        ++dropped;
      }
    }
    res.rejected += dropped;
    if (dropped == 0) break;
    solve(false);
  }
  // Before and after over the same final inlier set, so the two are comparable.
  res.after = stats_of(-1);
  before_mode = true;
  res.before = stats_of(-1);
  for (int i = 0; i < n; ++i) res.views[i].before = stats_of(i);
  before_mode = false;
  for (int i = 0; i < n; ++i) {
    ViewResult& v = res.views[i];
    v.after = stats_of(i);
    if (v.excluded) continue;
    const auto& q = params[i];
    // corrected = raw + b + D (raw - c) = (I + D) raw + (b - D c)
    Eigen::Matrix2d d;
    d << q[2], q[3], q[4], q[5];
    d /= kAffineUnit;
    Eigen::Matrix<double, 2, 3> m;
    m.leftCols<2>() = Eigen::Matrix2d::Identity() + d;
    m.col(2) = Eigen::Vector2d(q[0], q[1]) - d * centre[i];
    v.correction = o.model == BiasModel::kShift ? core::ImageCorrection::Shift(q[0], q[1])
                                                : core::ImageCorrection::Affine(m);
  }
  for (const TiePoint& t : tps) {
    if (!t.active) continue;
    ++res.tie_points;
    for (const Observation& ob : t.obs) ++res.views[ob.view].tie_points;
  }

  // Per pair: inlier flags and the vertical parallax before/after.
  res.pairs.resize(pairs.size());
  for (size_t pi = 0; pi < pairs.size(); ++pi) {
    PairResult& pr = res.pairs[pi];
    pr.image1 = pairs[pi].image1;
    pr.image2 = pairs[pi].image2;
    pr.tie_points = static_cast<int>(pairs[pi].matches.size());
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
  res.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  core::LogInfo("orientation",
                "bundle adjustment: {} tie points ({} rejected), residual rms {:.3f} -> {:.3f} px, "
                "{:.2f} s",
                res.tie_points, res.rejected, res.before.rms_px, res.after.rms_px, res.seconds);
  return res;
}

}  // namespace sat2dsm::orientation

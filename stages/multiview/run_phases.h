// The phases of `sat2dsm run` (stages/multiview/run.cc), shared with `sat2dsm experiment`: the
// study runs the same planning, orientation, selection and registration, and the same fusion node
// and hole fill, so that its per-K DSMs are the ones `run --pairs K` makes.
#pragma once

#include <array>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/file_io.h"
#include "core/status.h"
#include "stages/dsm/dsm.h"
#include "stages/evaluation/alignment.h"
#include "stages/evaluation/dem_grid.h"
#include "stages/multiview/layer_fusion.h"
#include "stages/multiview/run.h"
#include "stages/orientation/orientation.h"
#include "tiling/engine.h"

namespace sat2dsm::stages::multiview::detail {

// The learned ranking is used: asked for, or by default with a LiDAR sample.
bool LearnedRanking(const RunOptions& o);
// Candidates the orientation ties and a ranking with a sample scores (the heuristic's best):
// max(K or ranked_candidates, oriented_candidates).
int PreparedCandidates(const RunOptions& o, bool learned);

// The planning pass: views, AOI, grid, candidate pairs ranked by the heuristic (the best
// PreparedCandidates marked used), the sample's extent, the orientation pairs.
core::Result<RunPlan> PlanRun(const RunOptions& o, bool learned);

// Creates `folder` (an error naming `out_dir` when it cannot).
core::Status CreateFolder(const std::string& folder, const std::string& out_dir);

// Creates `out_dir` and locks it (core::FolderLock) before anything in it is created, removed or
// written, then creates the run's `work` folder in it. `run` and `experiment` hold the returned
// lock to their end, so a second process into the same folder stops here.
core::Result<core::FolderLock> CreateAndLockOutput(const std::string& out_dir,
                                                   const std::string& work);

// The views the orientation pairs tie, oriented by the tie points of those pairs only (written to
// `relative_dir`), and the scene's height range from the tie points (into p.h_min / h_max).
struct Oriented {
  std::vector<std::string> images;  // the oriented views, in input order
  orientation::OrientResult result;
};
Oriented OrientAndHeights(const RunOptions& o, const std::string& relative_dir, RunPlan& p);

// Selection (with a sample: each prepared candidate's DSM over the sample, ranked by RMSE when
// learned) and registration to the sample (the best registration_pairs' sample DSMs fused), or
// to the reference DSM over its registration window (the heuristic's best registration_pairs),
// written to `rpc_dir`; sets p.used (the K best, best first).
core::Status SelectPairs(const RunOptions& o, bool learned, const std::vector<std::string>& images,
                         const std::string& relative_dir, const std::string& work,
                         const std::string& rpc_dir, const tiling::EngineOptions& eo, RunPlan& p);

// Whether the RPCs are registered by a DSM after the relative orientation (to the LiDAR sample,
// or to the reference DSM over p.sample_extent, its registration window): then the relative
// orientation goes to its own folder.
bool DenseRegistration(const RunOptions& o, const RunPlan& p);

std::vector<int> UsedCandidates(const std::vector<pairs::PairCandidate>& c);
std::string PairName(const RunPlan& p, const pairs::PairCandidate& c);
// The most nadir view of the pairs `used` (candidate indices): its intensity guides the fusion.
int MostNadirUsedView(const RunPlan& p, const std::vector<int>& used);

// One PairDsmStage per candidate of `used` (in that order) with the RPCs of `rpc_dir`; each view's
// image registered with `engine` once.
struct PairBranches {
  std::vector<std::unique_ptr<dsm::PairDsmStage>> stages;
  std::map<int, int> source_of_view;  // view -> engine source id
};
core::Result<PairBranches> MakePairBranches(const RunOptions& o, const RunPlan& p,
                                            const std::vector<int>& used,
                                            const std::string& rpc_dir,
                                            const tiling::EngineOptions& eo,
                                            tiling::Engine& engine);
// The guide of the fusion of the pairs `used` (a prefix of `b`'s pairs): the most nadir view, its
// corrected camera and the stretch of the first of those pairs that has it; `source` is the engine
// source id of its image.
GuideView GuideFor(const RunPlan& p, const std::vector<int>& used, const PairBranches& b,
                   int source);

// The fusion node (o.fusion, o.adaptive) with the hole fill (o.fill_radius, o.fill_max_step_m).
struct FusionTail {
  FusionTail(const RunOptions& o, const RunPlan& p, GuideView guide);
  void Attach(tiling::Pipeline& pipeline) const;  // sets pipeline.fusion, clears .post
  LayerFusionStage fusion;                        // the hole fill included
};

// The dense pass of `run`: one PairDsmStage branch per used pair, the fusion node guided by
// p.guide_view, the fill.
struct DenseGraph {
  PairBranches branches;
  std::unique_ptr<FusionTail> tail;
  tiling::Pipeline pipeline;
};
core::Result<std::unique_ptr<DenseGraph>> BuildDenseGraph(const RunOptions& o, const RunPlan& p,
                                                          const std::string& rpc_dir,
                                                          const tiling::EngineOptions& eo,
                                                          tiling::Engine& engine);

// The writers of the fused DSM and its count layer (Float32 COGs, NaN no data, product metadata).
std::vector<tiling::WriterOptions> ProductWriters(const RunOptions& o);

// The rasters' figures: the valid and hole-filled cells of a fused DSM and its count layer.
uint64_t CountCells(const std::string& dsm_path, const std::string& count_path, RunResult& res);

// The evaluation's figures of `dsm_path` against `truth` (the seed's least squares, 6 m
// blunders). With `error_tif`, the aligned DSM minus the truth (metres, on the truth's grid, NaN
// where either has no value) is also written there.
core::Result<nlohmann::json> AccuracyAgainst(const std::string& dsm_path, const std::string& truth,
                                             const std::string& error_tif = "");
// The same on loaded grids with alignment `method` (`truth.name` in the messages), for a caller
// that evaluates one DSM several ways or many DSMs against one truth.
core::Result<nlohmann::json> AccuracyAgainst(const evaluation::DemGrid& dsm,
                                             const evaluation::DemGrid& truth,
                                             const std::string& error_tif,
                                             evaluation::AlignMethod method);

}  // namespace sat2dsm::stages::multiview::detail

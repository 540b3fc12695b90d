// The seed's study (`sat2dsm experiment`, Table 1 / Figure 5): the RMSE of the fused DSM against
// the number K of fused pairs, for the median and the adaptive median, per pair selection.
//
// The study costs about one run per selection, not one per K: the planning, orientation and
// height range are made once; per selection the ranking and the registration to the sample (which
// do not depend on K: RunOptions::registration_pairs) once; then ONE dense pass makes the height
// layers of the Kmax best pairs on the grid (a tiling::LayerStack graph), and every (K, fusion) is
// a pass of the run's own fusion node and hole fill over the first K layers. So the DSM of (K,
// fusion) is the one `run --pairs K --fusion F` makes with the same settings (with the heuristic
// selection, `--set pairs.oriented_candidates=N` as the study's orientation; see the README), which
// a test checks bit for bit.
#pragma once

#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/status.h"
#include "stages/fusion/fusion.h"
#include "stages/multiview/run.h"
#include "stages/report/plots.h"
#include "tiling/engine.h"

namespace sat2dsm::stages::multiview {

// How far (DSM cells) the study's rmse_filled fills each DSM's holes before scoring every truth
// cell: 100 m at 0.5 m, which fills every hole of the simulator's scenes at K >= 1.
inline constexpr double kStudyFillCells = 200;

struct ExperimentOptions {
  // The run's settings: images, out_dir (the study's folder), truth (required), lidar_sample,
  // every pair / fusion / engine setting. run.selection.pairs and run.fusion are the study's.
  RunOptions run;
  std::vector<int> ks;  // K values; empty = 1 .. min(10, eligible candidates)
  std::vector<fusion::FusionMethod> fusions = {fusion::FusionMethod::kMedian,
                                               fusion::FusionMethod::kAdaptive};
  // "learned" (needs run.lidar_sample) and/or "heuristic"; empty = learned with a sample, else
  // heuristic.
  std::vector<std::string> selections;
  core::Status Validate() const;
};

// One (K, fusion, selection) of the study, evaluated as the seed does (least squares alignment
// ignoring residuals over 6 m, then the figures of all cells).
using StudyRow = report::StudyRow;

struct ExperimentResult {
  std::vector<StudyRow> rows;
  std::map<std::string, double> phase_seconds;  // wall seconds per phase
  double wall_seconds = 0;
  nlohmann::json json;  // table.json
};

// Writes DIR/table.csv, DIR/table.json, DIR/figure5.svg, DIR/report.html, DIR/<selection>/{rpc/,
// pairs.json, layers/, dsm_k<K>_<fusion>.tif, count_k<K>_<fusion>.tif} (README "Outputs").
core::Result<ExperimentResult> RunExperiment(const ExperimentOptions& options,
                                             const tiling::EngineOptions& engine);

// figure5.svg and report.html of the study in `dir` from its table.json (`table`): Figure 5, the
// table, and the run sections of the row with the lowest RMSE (its DSM, count map and accuracy
// against the truth).
core::Status WriteStudyFigures(const std::string& dir, const nlohmann::json& table);

// The table as CSV (header + one line per row).
std::string StudyCsv(const std::vector<StudyRow>& rows);

}  // namespace sat2dsm::stages::multiview

// `sat2dsm experiment`: one planning and orientation, per selection one ranking, registration and
// dense pass of the Kmax best pairs' height layers, then one fusion pass per (K, fusion).
#include "stages/multiview/experiment.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <set>

#include "core/file_io.h"
#include "core/log.h"
#include "stages/multiview/run_phases.h"
#include "stages/report/report.h"
#include "tiling/layer_stack.h"
#include "tiling/memory.h"
#include "tiling/raster_source.h"

namespace sat2dsm::stages::multiview {

namespace fs = std::filesystem;

namespace {

double Since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

const char* FusionName(fusion::FusionMethod m) {
  return m == fusion::FusionMethod::kAdaptive ? "adaptive" : "median";
}

bool HasLearned(const ExperimentOptions& o) {
  return std::count(o.selections.begin(), o.selections.end(), "learned") > 0;
}

// The layers of one selection: its plan (ranking, p.used = the Kmax best), RPCs and the
// branches' plans (for the guide of each K).
struct Layers {
  RunOptions options;  // the run's settings of this selection
  RunPlan plan;
  std::string rpc_dir;
  std::vector<std::string> paths;  // one height layer per used pair, best first
  detail::PairBranches branches;   // their stages (plans, cameras, stretch)
  std::unique_ptr<tiling::Engine> engine;
};

// The dense pass of the selection: every used pair's height layer on the grid.
core::Status MakeLayers(const tiling::EngineOptions& eo, const std::string& folder, Layers& l) {
  l.engine = std::make_unique<tiling::Engine>(eo);
  core::Result<detail::PairBranches> b =
      detail::MakePairBranches(l.options, l.plan, l.plan.used, l.rpc_dir, eo, *l.engine);
  if (!b.ok()) return b.status();
  l.branches = std::move(b).value();
  tiling::Pipeline pipeline;
  for (const auto& s : l.branches.stages) pipeline.branches.push_back(s.get());
  const tiling::LayerStack stack(static_cast<int>(l.branches.stages.size()));
  pipeline.fusion = &stack;
  std::vector<tiling::WriterOptions> writers;
  fs::create_directories(fs::path(folder) / "layers");
  for (size_t i = 0; i < l.plan.used.size(); ++i) {
    const pairs::PairCandidate& c = l.plan.candidates[static_cast<size_t>(l.plan.used[i])];
    l.paths.push_back((fs::path(folder) / "layers" /
                       fmt::format("{:02d}_{}.tif", i + 1, detail::PairName(l.plan, c)))
                          .string());
    tiling::WriterOptions w;
    w.cog = false;
    w.nodata = std::numeric_limits<double>::quiet_NaN();
    w.metadata["SAT2DSM_PRODUCT"] = "pair height layer (no hole fill)";
    writers.push_back(w);
  }
  core::Result<tiling::RunReport> r = l.engine->RunToFiles(pipeline, l.plan.grid, l.paths, writers);
  l.engine
      .reset();  // its cache and sources: each fusion pass has an engine (and budget) of its own
  return r.ok() ? core::Status::Ok() : r.status();
}

// The fused DSM of the first `k` layers with `method`: the run's fusion node and hole fill, on
// the layers instead of the pair branches.
core::Status FuseLayers(const Layers& l, int k, fusion::FusionMethod method,
                        const tiling::EngineOptions& eo, const std::string& dsm_path,
                        const std::string& count_path) {
  RunOptions o = l.options;
  o.fusion = method;
  tiling::Engine engine(eo);
  std::vector<std::unique_ptr<LayerSourceStage>> layers;
  tiling::Pipeline pipeline;
  for (int i = 0; i < k; ++i) {
    core::Result<std::unique_ptr<tiling::RasterSource>> s =
        tiling::RasterSource::Open(l.paths[static_cast<size_t>(i)], 1, eo.block_size);
    if (!s.ok()) return s.status();
    layers.push_back(std::make_unique<LayerSourceStage>(engine.AddSource(std::move(s).value()),
                                                        l.plan.grid.full_window()));
    pipeline.branches.push_back(layers.back().get());
  }
  const std::vector<int> used(l.plan.used.begin(), l.plan.used.begin() + k);
  const int view = detail::MostNadirUsedView(l.plan, used);
  core::Result<std::unique_ptr<tiling::RasterSource>> g =
      tiling::RasterSource::Open(o.images[static_cast<size_t>(view)], o.band, eo.block_size);
  if (!g.ok()) return g.status();
  const int guide_source = engine.AddSource(std::move(g).value());
  const detail::FusionTail tail(o, l.plan,
                                detail::GuideFor(l.plan, used, l.branches, guide_source));
  tail.Attach(pipeline);
  core::Result<tiling::RunReport> r =
      engine.RunToFiles(pipeline, l.plan.grid, {dsm_path, count_path}, detail::ProductWriters(o));
  return r.ok() ? core::Status::Ok() : r.status();
}

StudyRow RowOf(const nlohmann::json& a, int k, fusion::FusionMethod m, const std::string& sel,
               const Layers& l, const std::string& dsm) {
  auto num = [&](const char* key) {
    return a.contains(key) && a[key].is_number() ? a[key].get<double>()
                                                 : std::numeric_limits<double>::quiet_NaN();
  };
  StudyRow row;
  row.k = k;
  row.fusion = FusionName(m);
  row.selection = sel;
  row.rmse = num("rmse");
  row.mean = num("mean");
  row.nmad = num("nmad");
  row.within_05 = num("completeness_0.5m");
  row.within_1 = num("completeness_1m");
  row.within_2 = num("completeness_2m");
  row.nodata = num("nodata_fraction");
  for (int i = 0; i < k; ++i)
    row.pairs.push_back(detail::PairName(
        l.plan, l.plan.candidates[static_cast<size_t>(l.plan.used[static_cast<size_t>(i)])]));
  row.dsm = dsm;
  return row;
}

nlohmann::json RowJson(const StudyRow& r, const nlohmann::json& accuracy) {
  return {
      {"k", r.k},
      {"fusion", r.fusion},
      {"selection", r.selection},
      {"rmse_m", r.rmse},
      {"mean_m", r.mean},
      {"nmad_m", r.nmad},
      {"within_0.5m", r.within_05},
      {"within_1m", r.within_1},
      {"within_2m", r.within_2},
      {"nodata", r.nodata},
      {"rmse_common_m", r.rmse_common},
      {"within_1m_common", r.within_1_common},
      {"rmse_vertical_m", r.rmse_vertical},
      {"rmse_filled_m", r.rmse_filled},
      {"pairs", r.pairs},
      {"dsm",
       fs::path(r.dsm).lexically_relative(fs::path(r.dsm).parent_path().parent_path()).string()},
      {"accuracy", accuracy}};
}

double Number(const nlohmann::json& j, const char* key) {
  return j.contains(key) && j[key].is_number() ? j[key].get<double>()
                                               : std::numeric_limits<double>::quiet_NaN();
}

// The study's common cells: the truth cells where every row's aligned error (`errors`, one
// GeoTIFF per row, in row order) is finite. Sets each row's rmse_common and within_1_common over
// them and returns their number.
core::Result<uint64_t> CommonCellFigures(const std::vector<std::string>& errors,
                                         std::vector<StudyRow>& rows) {
  auto read = [](const std::string& path) -> core::Result<core::Raster<float>> {
    core::Result<core::Dataset> d = core::Dataset::Open(path);
    if (!d.ok()) return d.status();
    return d->ReadFloat(d->full_window(), 1, std::nanf(""));
  };
  std::vector<uint8_t> common;  // one raster in memory at a time: two passes over the files
  for (const std::string& path : errors) {
    core::Result<core::Raster<float>> e = read(path);
    if (!e.ok()) return e.status();
    if (common.empty()) common.assign(e->size(), 1);
    if (e->size() != common.size())
      return core::Status::Failure(path + ": not on the truth grid of the study's first error");
    for (size_t i = 0; i < common.size(); ++i) common[i] = common[i] && std::isfinite(e->data()[i]);
  }
  const uint64_t n = static_cast<uint64_t>(std::count(common.begin(), common.end(), 1));
  for (size_t r = 0; r < errors.size(); ++r) {
    core::Result<core::Raster<float>> e = read(errors[r]);
    if (!e.ok()) return e.status();
    double sse = 0;
    uint64_t within = 0;
    for (size_t i = 0; i < common.size(); ++i)
      if (common[i]) {
        const double v = e->data()[i];
        sse += v * v;
        within += std::fabs(v) < 1.0;  // as evaluation's completeness
      }
    rows[r].rmse_common = n ? std::sqrt(sse / static_cast<double>(n)) : std::nan("");
    rows[r].within_1_common =
        n ? static_cast<double>(within) / static_cast<double>(n) : std::nan("");
  }
  return n;
}

}  // namespace

core::Status ExperimentOptions::Validate() const {
  if (run.truth.empty())
    return core::Status::Failure(
        "experiment: --truth TRUTH.tif is required (every K is evaluated against it)");
  for (const int k : ks)
    if (k < 1)
      return core::Status::Failure(fmt::format("experiment: --k {}: each K must be 1 or more", k));
  if (fusions.empty()) return core::Status::Failure("experiment: --fusion needs a method");
  for (const std::string& s : selections) {
    if (s != "learned" && s != "heuristic")
      return core::Status::Failure("experiment: --selection '" + s +
                                   "': use heuristic and/or learned");
    if (s == "learned" && run.lidar_sample.empty())
      return core::Status::Failure("experiment: --selection learned needs --lidar-sample FILE");
  }
  return run.Validate();
}

core::Status WriteStudyFigures(const std::string& dir, const nlohmann::json& table) {
  std::vector<StudyRow> rows;
  int best = -1;
  for (const nlohmann::json& j : table.value("rows", nlohmann::json::array())) {
    StudyRow r;
    r.k = j.value("k", 0);
    r.fusion = j.value("fusion", "");
    r.selection = j.value("selection", "");
    r.rmse = Number(j, "rmse_m");
    r.mean = Number(j, "mean_m");
    r.nmad = Number(j, "nmad_m");
    r.within_05 = Number(j, "within_0.5m");
    r.within_1 = Number(j, "within_1m");
    r.within_2 = Number(j, "within_2m");
    r.nodata = Number(j, "nodata");
    r.rmse_common = Number(j, "rmse_common_m");
    r.within_1_common = Number(j, "within_1m_common");
    r.rmse_vertical = Number(j, "rmse_vertical_m");
    r.rmse_filled = Number(j, "rmse_filled_m");
    r.pairs = j.value("pairs", std::vector<std::string>{});
    r.dsm = (fs::path(dir) / j.value("dsm", "")).string();
    if (best < 0 || r.rmse < rows[static_cast<size_t>(best)].rmse)
      best = static_cast<int>(rows.size());
    rows.push_back(std::move(r));
  }
  if (rows.empty())
    return core::Status::Failure(dir + "/table.json: the study has no rows to plot");
  fs::path name = fs::path(dir).lexically_normal();
  if (name.filename().empty()) name = name.parent_path();  // "DIR/"
  const std::string title = "RMSE against K (" + name.filename().string() + ")";
  if (core::Status s = core::WriteFileAtomic((fs::path(dir) / "figure5.svg").string(),
                                             report::Figure5Svg(rows, title));
      !s.ok())
    return s;
  if (core::Status s = core::WriteFileAtomic(
          (fs::path(dir) / "figure5_common.svg").string(),
          report::Figure5Svg(rows, title + ", common cells", &StudyRow::rmse_common));
      !s.ok())
    return s;
  // The run sections of the best DSM: its raster, count map and accuracy, its selection's plan.
  const StudyRow& b = rows[static_cast<size_t>(best)];
  const nlohmann::json& row = table["rows"][static_cast<size_t>(best)];
  report::RunReportInputs in;
  in.dsm = b.dsm;
  in.count =
      (fs::path(b.dsm).parent_path() / ("count_" + fs::path(b.dsm).filename().string().substr(4)))
          .string();
  in.truth = table.value("truth", "");
  const nlohmann::json sel = table["selections"].value(b.selection, nlohmann::json::object());
  const nlohmann::json plan = sel.value("plan", nlohmann::json());
  const nlohmann::json aoi = plan.value("aoi", nlohmann::json::object());
  const double km2 = (aoi.value("xmax", 0.0) - aoi.value("xmin", 0.0)) *
                     (aoi.value("ymax", 0.0) - aoi.value("ymin", 0.0)) * 1e-6;
  in.report = {{"command", "experiment"},
               {"images", table.value("images", nlohmann::json::array())},
               {"area_km2", km2},
               {"ranking", b.selection},
               {"fusion", {{"method", b.fusion}}},
               {"plan", plan},
               {"pairs", sel.value("pairs", nlohmann::json())},
               {"accuracy", row.value("accuracy", nlohmann::json())},
               {"phase_wall_seconds", table.value("phase_wall_seconds", nlohmann::json())},
               {"wall_seconds", table.value("wall_seconds", 0.0)},
               {"peak_rss_bytes", table.value("peak_rss_bytes", 0)}};
  return report::WriteStudyReportHtml(rows, title, &in, (fs::path(dir) / "report.html").string());
}

std::string StudyCsv(const std::vector<StudyRow>& rows) {
  std::string csv =
      "k,fusion,selection,rmse_m,mean_m,nmad_m,within_0.5m,within_1m,within_2m,nodata,"
      "rmse_common_m,within_1m_common,rmse_vertical_m,rmse_filled_m,pairs\n";
  for (const StudyRow& r : rows) {
    std::string pairs;
    for (const std::string& p : r.pairs) pairs += (pairs.empty() ? "" : ";") + p;
    csv += fmt::format(
        "{},{},{},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{:.4f},{}"
        "\n",
        r.k, r.fusion, r.selection, r.rmse, r.mean, r.nmad, r.within_05, r.within_1, r.within_2,
        r.nodata, r.rmse_common, r.within_1_common, r.rmse_vertical, r.rmse_filled, pairs);
  }
  return csv;
}

namespace {

// The options with the defaults a study fills: the selection (learned with a sample), K = 1 .. 10,
// a run asking for Kmax pairs, and one orientation for every selection and K.
ExperimentOptions StudyDefaults(const ExperimentOptions& options) {
  ExperimentOptions x = options;
  if (x.selections.empty()) x.selections = {x.run.lidar_sample.empty() ? "heuristic" : "learned"};
  // K: given, or 1 .. 10; the study's run asks for Kmax pairs.
  if (x.ks.empty())
    for (int k = 1; k <= 10; ++k) x.ks.push_back(k);
  std::sort(x.ks.begin(), x.ks.end());
  x.ks.erase(std::unique(x.ks.begin(), x.ks.end()), x.ks.end());
  RunOptions& o = x.run;
  o.selection.pairs = x.ks.back();
  o.ranked_candidates = std::max(o.ranked_candidates, o.selection.pairs);
  // One orientation for every selection and K: it ties the best `ranked_candidates` (learned) or
  // Kmax (heuristic only) candidates of the heuristic.
  o.oriented_candidates =
      std::max(o.oriented_candidates, HasLearned(x) ? o.ranked_candidates : o.selection.pairs);
  return x;
}

// The study's shared state: the plan and orientation every selection starts from, the folders.
struct Study {
  const ExperimentOptions& x;
  const tiling::EngineOptions& eo;
  RunPlan plan;
  detail::Oriented oriented;
  std::string relative_dir;
  fs::path dir, work;
};

// What the selections add to table.json: per selection its plan, per row its figures, and per row
// its aligned error on the truth grid (in work/, for the common-cell figures).
struct StudyTables {
  nlohmann::json selections = nlohmann::json::object();
  nlohmann::json rows = nlohmann::json::array();
  std::vector<std::string> errors;
};

// The selection `sel`'s ranking and registration (its rpc/ and pairs.json), then its height
// layers.
core::Status PrepareSelection(const Study& st, const std::string& sel, Layers& l,
                              ExperimentResult& res) {
  l.options = st.x.run;
  l.options.ranking = sel;
  l.plan = st.plan;
  const fs::path folder = st.dir / sel;
  l.rpc_dir = (folder / "rpc").string();
  auto t0 = std::chrono::steady_clock::now();
  const fs::path sel_work = st.work / sel;
  if (core::Status s = detail::CreateFolder(sel_work.string(), st.x.run.out_dir); !s.ok()) return s;
  if (core::Status s =
          detail::SelectPairs(l.options, sel == "learned", st.oriented.images, st.relative_dir,
                              sel_work.string(), l.rpc_dir, st.eo, l.plan);
      !s.ok())
    return s;
  res.phase_seconds["selection_registration_" + sel] = Since(t0);
  if (core::Status s = tiling::WriteReportJson((folder / "pairs.json").string(), "",
                                               pairs::ToJson(l.plan.views, l.plan.candidates));
      !s.ok())
    return s;

  t0 = std::chrono::steady_clock::now();
  if (core::Status s = MakeLayers(st.eo, folder.string(), l); !s.ok()) return s;
  res.phase_seconds["layers_" + sel] = Since(t0);
  core::LogInfo("experiment", "{}: height layers of {} pairs made", sel, l.paths.size());
  return core::Status::Ok();
}

// Per K (those the selection has enough pairs for) and fusion: the fused DSM of the K best
// layers, its accuracy against the truth, its row.
core::Status FuseEveryK(const Study& st, const std::string& sel, const Layers& l,
                        ExperimentResult& res, StudyTables& t) {
  const fs::path folder = st.dir / sel, sel_work = st.work / sel;
  tiling::EngineOptions quiet = st.eo;
  quiet.progress = false;
  // The truth once for every row, each DSM once for its two evaluations.
  core::Result<evaluation::DemGrid> truth = evaluation::LoadDem(st.x.run.truth);
  if (!truth.ok())
    return core::Status::Failure("--truth " + st.x.run.truth + ": " + truth.message());
  for (const int k : st.x.ks) {
    if (k > static_cast<int>(l.paths.size())) {
      core::LogWarn("experiment", "{}: K = {} skipped: only {} pairs are eligible", sel, k,
                    l.paths.size());
      continue;
    }
    for (const fusion::FusionMethod m : st.x.fusions) {
      const std::string stem = fmt::format("k{:02d}_{}", k, FusionName(m));
      const std::string dsm_path = (folder / ("dsm_" + stem + ".tif")).string();
      const std::string count_path = (folder / ("count_" + stem + ".tif")).string();
      if (core::Status s = FuseLayers(l, k, m, quiet, dsm_path, count_path); !s.ok()) return s;
      t.errors.push_back((sel_work / ("error_" + stem + ".tif")).string());
      core::Result<evaluation::DemGrid> dsm = evaluation::LoadDemOver(dsm_path, &*truth);
      if (!dsm.ok()) return dsm.status();
      core::Result<nlohmann::json> acc = detail::AccuracyAgainst(
          *dsm, *truth, t.errors.back(), evaluation::AlignMethod::kLeastSquares);
      if (!acc.ok()) return acc.status();
      core::Result<nlohmann::json> vertical =
          detail::AccuracyAgainst(*dsm, *truth, "", evaluation::AlignMethod::kVertical);
      if (!vertical.ok()) return vertical.status();
      // The last use of `dsm`: its holes filled in place for the figure of every truth cell.
      core::Result<int64_t> filled = evaluation::FillHoles(*dsm, kStudyFillCells);
      if (!filled.ok()) return filled.status();
      core::Result<nlohmann::json> all =
          detail::AccuracyAgainst(*dsm, *truth, "", evaluation::AlignMethod::kLeastSquares);
      if (!all.ok()) return all.status();
      res.rows.push_back(RowOf(*acc, k, m, sel, l, dsm_path));
      res.rows.back().rmse_vertical = Number(*vertical, "rmse");
      res.rows.back().rmse_filled = Number(*all, "rmse");
      t.rows.push_back(RowJson(res.rows.back(), *acc));
      core::LogInfo("experiment", "{} K = {} {}: RMSE {:.3f} m, NMAD {:.3f} m", sel, k,
                    FusionName(m), res.rows.back().rmse, res.rows.back().nmad);
    }
  }
  return core::Status::Ok();
}

// One selection of the study: prepared, fused for every K, its plan in t.selections.
core::Status StudySelection(const Study& st, const std::string& sel, ExperimentResult& res,
                            StudyTables& t) {
  Layers l;
  if (core::Status s = PrepareSelection(st, sel, l, res); !s.ok()) return s;
  const auto t0 = std::chrono::steady_clock::now();
  if (core::Status s = FuseEveryK(st, sel, l, res, t); !s.ok()) return s;
  res.phase_seconds["fusion_" + sel] = Since(t0);
  t.selections[sel] = {{"plan", l.plan.ToJson()},
                       {"pairs", pairs::ToJson(l.plan.views, l.plan.candidates)},
                       {"layers", l.paths.size()}};
  return core::Status::Ok();
}

// table.json's contents in res.json, then table.csv, the figures and table.json.
core::Status WriteStudy(const Study& st, uint64_t common_cells, StudyTables& t,
                        std::chrono::steady_clock::time_point t_start, ExperimentResult& res) {
  const RunOptions& o = st.x.run;
  res.wall_seconds = Since(t_start);
  res.json = {{"command", "experiment"},
              {"images", o.images},
              {"truth", o.truth},
              {"lidar_sample", o.lidar_sample},
              {"ks", st.x.ks},
              {"rows", t.rows},
              {"common_cells", common_cells},
              {"selections", t.selections},
              {"phase_wall_seconds", res.phase_seconds},
              {"wall_seconds", res.wall_seconds},
              {"peak_rss_bytes", tiling::PeakRssBytes()}};
  if (core::Status s = core::WriteFileAtomic((st.dir / "table.csv").string(), StudyCsv(res.rows));
      !s.ok())
    return s;
  if (core::Status s = WriteStudyFigures(st.dir.string(), res.json); !s.ok()) return s;
  return tiling::WriteReportJson((st.dir / "table.json").string(), "", res.json);
}

}  // namespace

core::Result<ExperimentResult> RunExperiment(const ExperimentOptions& options,
                                             const tiling::EngineOptions& eo) {
  const auto t_start = std::chrono::steady_clock::now();
  const ExperimentOptions x = StudyDefaults(options);
  if (core::Status s = x.Validate(); !s.ok()) return s;
  const RunOptions& o = x.run;
  ExperimentResult res;
  tiling::Engine planning(eo);  // holds GDAL's cache inside the memory plan while planning

  auto t0 = std::chrono::steady_clock::now();
  RunOptions first = o;
  first.ranking = x.selections.front();
  core::Result<RunPlan> planned = detail::PlanRun(first, first.ranking == "learned");
  if (!planned.ok()) return planned.status();
  Study st{x, eo, std::move(planned).value(), {}, {}, o.out_dir, fs::path(o.out_dir) / "work"};
  res.phase_seconds["plan"] = Since(t0);
  core::Result<core::FolderLock> lock = detail::CreateAndLockOutput(o.out_dir, st.work.string());
  if (!lock.ok()) return lock.status();

  t0 = std::chrono::steady_clock::now();
  st.relative_dir = (detail::DenseRegistration(o, st.plan) ? st.work / "relative"
                                                           : st.dir / x.selections.front() / "rpc")
                        .string();
  st.oriented = detail::OrientAndHeights(o, st.relative_dir, st.plan);
  res.phase_seconds["orientation"] = Since(t0);

  StudyTables t;
  for (const std::string& sel : x.selections)
    if (core::Status s = StudySelection(st, sel, res, t); !s.ok()) return s;
  core::Result<uint64_t> common = CommonCellFigures(t.errors, res.rows);
  if (!common.ok()) return common.status();
  for (size_t r = 0; r < res.rows.size(); ++r) {
    t.rows[r]["rmse_common_m"] = res.rows[r].rmse_common;
    t.rows[r]["within_1m_common"] = res.rows[r].within_1_common;
  }
  std::error_code ec;
  fs::remove_all(st.work, ec);
  if (core::Status s = WriteStudy(st, *common, t, t_start, res); !s.ok()) return s;
  return res;
}

}  // namespace sat2dsm::stages::multiview

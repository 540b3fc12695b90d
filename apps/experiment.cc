// sat2dsm experiment IMAGE... --truth TRUTH.tif --out DIR [--k 1,2,5] [--fusion median,adaptive]
// [--selection learned,heuristic] [--lidar-sample FILE] | --config FILE.yaml | --preset table1:
// the seed's study (stages/multiview/experiment.h). Every run key applies (apps/run_config.h);
// the study adds experiment.k, experiment.fusions and experiment.selections.
#include "stages/multiview/experiment.h"

#include <fmt/format.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "apps/run_config.h"
#include "core/file_io.h"
#include "core/log.h"
#include "stages/simulation/simulate.h"

namespace sat2dsm::apps {

namespace {

namespace fs = std::filesystem;
namespace mv = stages::multiview;

struct StudyConfig {
  std::vector<double> ks;
  std::vector<std::string> fusions = {"median", "adaptive"}, selections;
};

void DeclareStudyKeys(core::ConfigSchema& s, StudyConfig& c) {
  s.Add("experiment.k", &c.ks, "K values of the study (empty: 1 .. 10, as many as are eligible)");
  s.Add("experiment.fusions", &c.fusions, "fusions compared: median and/or adaptive");
  s.Add("experiment.selections", &c.selections,
        "pair selections: learned (needs lidar_sample) and/or heuristic (empty: learned with a "
        "sample, else heuristic)");
}

// "1,2,5" -> "[1, 2, 5]" (a YAML list for schema.Set).
std::string YamlList(const std::string& csv) {
  std::string out = "[";
  std::stringstream in(csv);
  std::string item;
  for (bool first = true; std::getline(in, item, ','); first = false)
    out += (first ? "" : ", ") + item;
  return out + "]";
}

mv::ExperimentOptions StudyOptions(const RunConfig& run, const StudyConfig& c) {
  mv::ExperimentOptions x;
  x.run = run.o;
  for (const double k : c.ks) {
    if (k != static_cast<int>(k))
      throw core::Error(fmt::format("experiment.k: {} is not a whole number of pairs", k));
    x.ks.push_back(static_cast<int>(k));
  }
  x.fusions.clear();
  for (const std::string& f : c.fusions) {
    if (f != "median" && f != "adaptive")
      throw core::Error("experiment.fusions: '" + f + "': use median and/or adaptive");
    x.fusions.push_back(f == "median" ? stages::fusion::FusionMethod::kMedian
                                      : stages::fusion::FusionMethod::kAdaptive);
  }
  x.selections = c.selections;
  return x;
}

void PrintRows(const mv::ExperimentResult& r) {
  std::printf("%s", mv::StudyCsv(r.rows).c_str());
  std::printf("study: %zu DSMs in %.1f s\n", r.rows.size(), r.wall_seconds);
}

// The seed's Table 1 (RMSE, metres) at K = 1, 2, 5, 10: region -> fusion -> values.
struct SeedRow {
  const char* region;
  const char* fusion;
  double k1, k2, k5, k10;
};
constexpr SeedRow kSeedTable1[] = {
    {"region1", "adaptive", 2.617, 2.528, 2.513, 2.541},
    {"region1", "median", 2.620, 2.687, 2.562, 2.563},
    {"region2", "adaptive", 5.429, 4.816, 4.530, 4.556},
    {"region2", "median", 5.146, 4.951, 4.836, 4.628},
};

// table1.md: per region and fusion, our RMSE at every K (of all cells, of the study's common
// cells, and of every truth cell with the holes filled) beside the seed's at 1, 2, 5, 10.
std::string Table1Markdown(const std::vector<std::pair<std::string, mv::ExperimentResult>>& runs) {
  std::string md =
      "| region | fusion | source | K=1 | K=2 | K=3 | K=4 | K=5 | K=6 | K=7 | K=8 | K=9 | K=10 |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  for (const auto& [region, r] : runs)
    for (const char* fusion : {"adaptive", "median"}) {
      for (const auto& [label, value] :
           {std::pair<const char*, double mv::StudyRow::*>{"", &mv::StudyRow::rmse},
            {", common cells", &mv::StudyRow::rmse_common},
            {", holes filled", &mv::StudyRow::rmse_filled}}) {
        std::string ours = fmt::format("| {} | {} | sat2dsm{} |", region, fusion, label);
        for (int k = 1; k <= 10; ++k) {
          std::string cell = " |";
          for (const mv::StudyRow& row : r.rows)
            if (row.k == k && row.fusion == fusion) cell = fmt::format(" {:.3f} |", row.*value);
          ours += cell;
        }
        md += ours + "\n";
      }
      for (const SeedRow& s : kSeedTable1)
        if (region == s.region && std::string(fusion) == s.fusion)
          md += fmt::format("| {} | {} | seed | {:.3f} | {:.3f} | | | {:.3f} | | | | | {:.3f} |\n",
                            region, fusion, s.k1, s.k2, s.k5, s.k10);
    }
  return md;
}

// --preset table1: region1 and region2 simulated (or reused when DIR/<region>/scene holds one),
// each studied at K = 1 .. 10 with both fusions and the learned selection at 0.5 m.
int RunTable1(const std::string& out, int seed, RunConfig& base, const StudyConfig& study,
              const tiling::EngineOptions& eo) {
  std::vector<std::pair<std::string, mv::ExperimentResult>> runs;
  for (const std::string region : {"region1", "region2"}) {
    const fs::path folder = fs::path(out) / region, scene = folder / "scene";
    if (!fs::exists(scene / "scene.json")) {
      simulation::SimulationOptions so;
      so.preset = region;
      so.seed = seed;
      so.out_dir = scene.string();
      core::LogInfo("experiment", "simulating {} seed {} into {}", region, seed, so.out_dir);
      core::Result<simulation::ScenePlan> plan = simulation::PlanScene(so);
      if (!plan.ok()) throw core::Error(plan.message());
      simulation::WriteScene(*plan, {}).ThrowIfError();
    }
    RunConfig c = base;
    c.o.images.clear();
    for (int v = 1; fs::exists(scene / fmt::format("img_{:02d}.tif", v)); ++v)
      c.o.images.push_back((scene / fmt::format("img_{:02d}.tif", v)).string());
    c.o.truth = (scene / "truth_dsm.tif").string();
    c.o.lidar_sample = (scene / "truth_sample.tif").string();
    if (c.o.resolution == 0) c.o.resolution = 0.5;
    c.o.out_dir = folder.string();
    mv::ExperimentOptions x = StudyOptions(c, study);
    if (x.selections.empty()) x.selections = {"learned"};
    const mv::ExperimentResult r = mv::RunExperiment(x, eo).value();
    runs.emplace_back(region, r);
  }
  const std::string md = Table1Markdown(runs);
  core::WriteFileAtomic((fs::path(out) / "table1.md").string(), md).ThrowIfError();
  std::printf("%s", md.c_str());
  return 0;
}

}  // namespace

void RegisterExperimentCommand(CLI::App& app, CommandContext& ctx) {
  CLI::App* sub = app.add_subcommand(
      "experiment",
      "the seed's study: RMSE of the fused DSM against the number of pairs K, for the median and "
      "the adaptive median (table.csv, table.json)");
  struct Args {
    ConfigArgs config;
    std::string k, fusions, selections, preset;
    int seed = 1;
    bool replot = false;
  };
  auto a = std::make_shared<Args>();
  AddConfigArgs(sub, a->config, "configs/experiment/", {"--fusion", "--pairs"});
  sub->add_option("--k", a->k, "K values, e.g. 1,2,3,5,10 (default 1 .. 10)");
  sub->add_option("--fusion", a->fusions, "fusions compared (default median,adaptive)");
  sub->add_option("--selection", a->selections,
                  "heuristic and/or learned (default: learned with --lidar-sample)");
  sub->add_option("--preset", a->preset,
                  "table1: simulate region1 and region2 (--seed) and study K = 1 .. 10 in --out");
  sub->add_option("--seed", a->seed, "the preset's simulation seed")->capture_default_str();
  sub->add_flag("--replot", a->replot,
                "only redraw figure5.svg and report.html of the study in --out from its "
                "table.json (with --preset table1: of both regions)");

  SetRunner(sub, ctx, [a] {
    RunConfig c;
    StudyConfig study;
    core::ConfigSchema schema;
    DeclareRunKeys(schema, c);
    DeclareStudyKeys(schema, study);
    if (a->config.help_config) {
      std::printf("%s", schema.MarkdownTable().c_str());
      return 0;
    }
    ApplyConfigArgs(a->config, schema, c, [&] {
      const std::pair<const std::string*, const char*> flags[] = {
          {&a->k, "experiment.k"},
          {&a->fusions, "experiment.fusions"},
          {&a->selections, "experiment.selections"}};
      for (const auto& [value, key] : flags)
        if (!value->empty()) schema.Set(std::string(key) + "=" + YamlList(*value)).ThrowIfError();
    });
    if (a->config.print_config) {
      std::printf("%s", schema.ToYaml().c_str());
      return 0;
    }
    FinishRunConfig(c);
    const tiling::EngineOptions e = ToEngineOptions(c.engine, "experiment");
    if (a->replot) {
      if (c.o.out_dir.empty()) throw core::Error("experiment --replot needs --out DIR");
      std::vector<std::string> dirs = {c.o.out_dir};
      if (a->preset == "table1")
        dirs = {(fs::path(c.o.out_dir) / "region1").string(),
                (fs::path(c.o.out_dir) / "region2").string()};
      for (const std::string& d : dirs) {
        std::ifstream f(fs::path(d) / "table.json");
        if (!f) throw core::Error(d + "/table.json: cannot read it; run the study first");
        mv::WriteStudyFigures(d, nlohmann::json::parse(f, nullptr, true)).ThrowIfError();
        std::printf("%s/figure5.svg, %s/report.html\n", d.c_str(), d.c_str());
      }
      return 0;
    }
    if (!a->preset.empty()) {
      if (a->preset != "table1")
        throw core::Error("experiment --preset '" + a->preset + "': the one preset is table1");
      if (c.o.out_dir.empty()) throw core::Error("experiment --preset table1 needs --out DIR");
      return RunTable1(c.o.out_dir, a->seed, c, study, e);
    }
    const mv::ExperimentResult r = mv::RunExperiment(StudyOptions(c, study), e).value();
    core::WriteFileAtomic((fs::path(c.o.out_dir) / "config.yaml").string(), schema.ToYaml())
        .ThrowIfError();
    PrintRows(r);
    return 0;
  });
}

}  // namespace sat2dsm::apps

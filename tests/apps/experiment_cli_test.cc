// sat2dsm experiment on the README's scene (200 m, 4 views with biased RPCs, seed 2; two pairs in
// the 10-30 degree range): the study's per-K DSMs are the ones `run --pairs K` makes, bit for
// bit, for both fusions and both selections; its table holds the evaluation of each; bad study
// settings are refused before anything is written.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/gdal_io.h"
#include "tests/apps/browser.h"
#include "tests/apps/run_scene.h"
#include "tests/pixel_bits.h"
#include "tests/test_support.h"

namespace sat2dsm {
namespace {

namespace fs = std::filesystem;

using Scene = testing::RunScene;
using testing::Seed2;

std::string Common(const Scene& s) {
  return s.images() + "--resolution 0.5 --lidar-sample " + s.path("truth_sample.tif") +
         " --truth " + s.path("truth_dsm.tif") + " --no-progress --memory-budget 1G ";
}

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  return nlohmann::json::parse(f);
}

const nlohmann::json& Row(const nlohmann::json& table, int k, const std::string& fusion,
                          const std::string& selection) {
  for (const nlohmann::json& r : table["rows"])
    if (r["k"] == k && r["fusion"] == fusion && r["selection"] == selection) return r;
  throw std::runtime_error("no row");
}

// The common cells (every DSM of the study has a height there) and each row's RMSE over them,
// recomputed from `sat2dsm eval`'s own error maps of the four learned DSMs (the heuristic rows
// are the same pairs on the README scene).
void ExpectCommonCellsAsEvalsErrorMaps(const Scene& s, const std::string& study,
                                       const std::string& out, const nlohmann::json& t) {
  std::vector<std::vector<float>> errors;
  const std::vector<std::pair<int, std::string>> learned = {
      {1, "median"}, {1, "adaptive"}, {2, "median"}, {2, "adaptive"}};
  for (const auto& [k, fusion] : learned) {
    const std::string png = out + "/eval_k" + std::to_string(k) + fusion;
    const testing::CommandResult r =
        testing::RunCli(fmt::format("eval {}/learned/dsm_k0{}_{}.tif {} --png {} --json {}.json",
                                    study, k, fusion, s.path("truth_dsm.tif"), png, png));
    ASSERT_EQ(r.exit_code, 0) << r.out;
    // Every truth cell, the holes filled: `sat2dsm eval --fill-holes` on the same DSM.
    const testing::CommandResult f = testing::RunCli(
        fmt::format("eval {}/learned/dsm_k0{}_{}.tif {} --fill-holes 200 --json {}_filled.json",
                    study, k, fusion, s.path("truth_dsm.tif"), png));
    ASSERT_EQ(f.exit_code, 0) << f.out;
    const nlohmann::json filled = ReadJson(png + "_filled.json");
    const nlohmann::json& row = Row(t, k, fusion, "learned");
    EXPECT_NEAR(row["rmse_filled_m"].get<double>(), filled["rmse"].get<double>(), 1e-9);
    EXPECT_EQ(filled["nodata_fraction"], 0.0);  // 200 cells reach every hole of this scene
    // The holes cost: filled from their surroundings they are mostly wrong (occluded ground
    // beside walls takes the roof's or the far ground's height). Measured +0.925 to +0.955 m.
    EXPECT_GT(row["rmse_filled_m"].get<double>(), row["rmse_m"].get<double>() + 0.8);
    const core::Dataset d = core::Dataset::Open(png + "/error.tif").value();
    const core::Raster<float> e = d.ReadFloat(d.full_window(), 1, std::nanf(""));
    errors.emplace_back(e.values().begin(), e.values().end());
  }
  size_t common = 0;
  std::vector<double> sse(errors.size(), 0);
  for (size_t c = 0; c < errors[0].size(); ++c) {
    bool all = true;
    for (const std::vector<float>& e : errors) all = all && std::isfinite(e[c]);
    if (!all) continue;
    ++common;
    for (size_t i = 0; i < errors.size(); ++i) sse[i] += double(errors[i][c]) * errors[i][c];
  }
  EXPECT_EQ(t["common_cells"].get<size_t>(), common);
  for (size_t i = 0; i < errors.size(); ++i)
    EXPECT_NEAR(Row(t, learned[i].first, learned[i].second, "learned")["rmse_common_m"],
                std::sqrt(sse[i] / static_cast<double>(common)), 1e-4)
        << learned[i].second << " K = " << learned[i].first;
}

// The study's figures, report.html (also in a real browser) and table.csv, for the 8-DSM study of
// PerKDsmsAreTheRunsOfThoseK (`t`: its table.json; `work`: a folder for the browser).
void ExpectStudyFiguresReportAndCsv(const std::string& study, const fs::path& work,
                                    const nlohmann::json& t) {
  // figure5.svg: one line per (fusion, selection), 2 points each; report.html: the figure, the
  // table (8 rows) and the run sections of the best DSM (the lowest RMSE of the table; measured
  // K = 2 adaptive, 0.915 m, against K = 1 adaptive 0.920 m; with the parabola fit K = 2
  // median, 0.905 m, against K = 2 adaptive 0.906 m, so taken from the table).
  std::ifstream svg_file(study + "/figure5.svg"), html_file(study + "/report.html");
  const std::string svg((std::istreambuf_iterator<char>(svg_file)),
                        std::istreambuf_iterator<char>()),
      html((std::istreambuf_iterator<char>(html_file)), std::istreambuf_iterator<char>());
  size_t lines_drawn = 0;
  for (size_t at = svg.find("<polyline"); at != std::string::npos;
       at = svg.find("<polyline", at + 1))
    ++lines_drawn;
  EXPECT_EQ(lines_drawn, 4u) << svg;
  EXPECT_TRUE(fs::exists(fs::path(study) / "figure5_common.svg"));
  EXPECT_NE(html.find("<h2>RMSE against the number of images fused</h2>"), std::string::npos);
  size_t table_rows = 0;
  for (size_t at = html.find("<tr><td>"); at != std::string::npos;
       at = html.find("<tr><td>", at + 1))
    ++table_rows;
  EXPECT_GE(table_rows, 8u);
  const nlohmann::json* best = &t["rows"][0];
  for (const nlohmann::json& row : t["rows"])
    if (row["rmse_m"].get<double>() < (*best)["rmse_m"].get<double>()) best = &row;
  char best_name[64];
  std::snprintf(best_name, sizeof best_name, "/%s/dsm_k%02d_%s.tif",
                (*best)["selection"].get<std::string>().c_str(), (*best)["k"].get<int>(),
                (*best)["fusion"].get<std::string>().c_str());
  EXPECT_NE(html.find("One DSM of the study: " + study + best_name), std::string::npos)
      << best_name;
  // The page in a real browser: no script or load error, the figure and the table in the DOM it
  // built, a screenshot that is not blank.
  if (fs::exists(testing::kChromium)) {
    const testing::RenderedPage p = testing::RenderInChromium(study + "/report.html", work);
    EXPECT_EQ(p.log.find("Uncaught"), std::string::npos) << p.log;
    EXPECT_EQ(p.log.find(":CONSOLE"), std::string::npos) << p.log;
    EXPECT_EQ(p.log.find("ERR_"), std::string::npos) << p.log;
    EXPECT_NE(p.dom.find("<h2>RMSE against the number of images fused</h2>"), std::string::npos);
    EXPECT_EQ(testing::CountOf(p.dom, "<polyline"), 8);  // the figure of all and of common cells
    EXPECT_GE(testing::CountOf(p.dom, "<tr><td>"), 8);
    // Figure 5 of all and of the common cells and the best DSM's run sections (error map colour
    // bar, histogram, pair graph, time bars): measured 8.
    EXPECT_EQ(testing::CountOf(p.dom, "<svg"), 8);
    // Not blank. Measured: grey stddev 48.8, 504 colours (5 bits a channel); margins a third.
    ASSERT_TRUE(p.screenshot) << p.log;
    EXPECT_EQ(p.width, 1280);
    EXPECT_GT(p.grey_stddev, 32);
    EXPECT_GT(p.colours, 336u);
  }

  // table.csv: a header and one line per DSM.
  std::ifstream csv(study + "/table.csv");
  std::string line;
  std::getline(csv, line);
  EXPECT_EQ(line,
            "k,fusion,selection,rmse_m,mean_m,nmad_m,within_0.5m,within_1m,within_2m,nodata,"
            "rmse_common_m,within_1m_common,rmse_vertical_m,rmse_filled_m,pairs");
  int lines = 0;
  while (std::getline(csv, line)) ++lines;
  EXPECT_EQ(lines, 8);
}

TEST(ExperimentCli, PerKDsmsAreTheRunsOfThoseK) {
  const Scene& s = Seed2();
  testing::TempDir out;
  const std::string study = out / "study";
  testing::CommandResult r = testing::RunCli("experiment " + Common(s) + "--out " + study +
                                             " --k 1,2 --selection learned,heuristic");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("study: 8 DSMs in "), std::string::npos) << r.out;
  for (const std::string f :
       {"table.csv", "table.json", "figure5.svg", "report.html", "config.yaml",
        "learned/pairs.json", "learned/layers/01_img_02_img_03.tif", "learned/rpc/orientation.json",
        "heuristic/rpc/orientation.json", "learned/dsm_k01_median.tif",
        "learned/dsm_k02_adaptive.tif", "heuristic/dsm_k02_median.tif",
        "learned/count_k02_adaptive.tif"})
    EXPECT_TRUE(fs::exists(fs::path(study) / f)) << f;
  EXPECT_FALSE(fs::exists(fs::path(study) / "work"));

  // The same K, fusion and selection through `run` (its defaults: learned with the sample). The
  // heuristic study's orientation ties the learned one's 8 candidates: the same key for run.
  struct Case {
    std::string args, study_dsm;
  };
  const std::vector<Case> cases = {
      {"--pairs 2", "learned/dsm_k02_adaptive.tif"},
      {"--pairs 1 --fusion median", "learned/dsm_k01_median.tif"},
      {"--pairs 2 --ranking heuristic --fusion median --set pairs.oriented_candidates=8",
       "heuristic/dsm_k02_median.tif"},
  };
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::string run = out / ("run" + std::to_string(i));
    r = testing::RunCli("run " + Common(s) + "--out " + run + " " + cases[i].args);
    ASSERT_EQ(r.exit_code, 0) << r.out;
    const std::vector<uint32_t> a = testing::PixelBits(run + "/dsm.tif"),
                                b = testing::PixelBits(study + "/" + cases[i].study_dsm);
    ASSERT_EQ(a.size(), b.size()) << cases[i].args;
    size_t differ = 0;
    for (size_t c = 0; c < a.size(); ++c) differ += a[c] != b[c] ? 1 : 0;
    EXPECT_EQ(differ, 0u) << cases[i].args << ": " << differ << " of " << a.size()
                          << " cells differ";
    // The table's figures are the run's accuracy of that DSM.
    const nlohmann::json acc = ReadJson(run + "/report.json")["accuracy"];
    const std::string fusion =
        cases[i].args.find("median") != std::string::npos ? "median" : "adaptive";
    const std::string sel =
        cases[i].args.find("heuristic") != std::string::npos ? "heuristic" : "learned";
    const int k = cases[i].args.find("--pairs 1") != std::string::npos ? 1 : 2;
    const nlohmann::json table = ReadJson(study + "/table.json");
    const nlohmann::json& row = Row(table, k, fusion, sel);
    EXPECT_DOUBLE_EQ(row["rmse_m"].get<double>(), acc["rmse"].get<double>());
    EXPECT_DOUBLE_EQ(row["within_1m"].get<double>(), acc["completeness_1m"].get<double>());
  }

  // Against the simulator's truth: K = 2 adaptive is the README's main job (rmse 0.915 m,
  // nmad 0.213 m, 80.9% within 1 m); K = 1 median is the best pair alone (measured 0.927 m,
  // 0.320 m). The adaptive median is below the median in NMAD at both K (measured 0.214 vs
  // 0.320 m at K = 1, 0.213 vs 0.342 m at K = 2) and in RMSE (0.921 vs 0.927, 0.915 vs 0.926
  // m). With the guide as sampled (fusion.guide_sigma 0): 0.915 / 0.227 m / 80.7%, at K = 1
  // 0.920 / 0.229 m. With the parabola sub-pixel fit: 0.906 / 0.296 m / 80.7%, best pair 0.913 /
  // 0.346 m, median at K = 2 0.905 / 0.361 m. Before the unconfirmed raised cells became no data
  // and the step guard (fusion.raised_step_m 0, fusion.step_guard_m 0): 1.029 / 0.298 m / 81.6%,
  // median 0.991 m; before the fill was decided on the median surface (the adaptive heights' own
  // fill): 1.041 / 0.296 m / 81.9%; with the fill across steps
  // (fusion.fill_max_step_m 0) 1.161 / 0.316 m / 82.1% and 1.053 / 0.349 m; before run's
  // confidence filter near steps 1.433 / 0.329 m / 84.0% and 1.399 / 0.376 m.
  const nlohmann::json t = ReadJson(study + "/table.json");
  for (const nlohmann::json& row : t["rows"])
    std::printf(
        "K = %d %s %s: rmse %.3f nmad %.3f within 1 m %.1f%%, common cells rmse %.3f, dz only "
        "rmse %.3f, holes filled rmse %.3f\n",
        row["k"].get<int>(), row["fusion"].get<std::string>().c_str(),
        row["selection"].get<std::string>().c_str(), row["rmse_m"].get<double>(),
        row["nmad_m"].get<double>(), 100 * row["within_1m"].get<double>(),
        row["rmse_common_m"].get<double>(), row["rmse_vertical_m"].get<double>(),
        row["rmse_filled_m"].get<double>());
  const nlohmann::json& k2 = Row(t, 2, "adaptive", "learned");
  EXPECT_NEAR(k2["rmse_m"].get<double>(), 0.915, 0.05);
  EXPECT_NEAR(k2["nmad_m"].get<double>(), 0.213, 0.03);
  EXPECT_NEAR(k2["within_1m"].get<double>(), 0.809, 0.01);
  EXPECT_NEAR(Row(t, 1, "median", "learned")["rmse_m"].get<double>(), 0.927, 0.05);
  EXPECT_NEAR(Row(t, 1, "median", "learned")["nmad_m"].get<double>(), 0.320, 0.03);
  for (const int k : {1, 2})
    EXPECT_LT(Row(t, k, "adaptive", "learned")["nmad_m"].get<double>() + 0.03,
              Row(t, k, "median", "learned")["nmad_m"].get<double>())
        << "K = " << k;
  EXPECT_EQ(k2["pairs"].size(), 2u);

  ExpectCommonCellsAsEvalsErrorMaps(s, study, out.path(), t);
  // On those cells the second pair lowers the RMSE of the adaptive fusion, run's default, only a
  // little on this 2-pair scene: measured 0.834 -> 0.829 m (0.834 -> 0.830 m with the guide as
  // sampled; 0.825 -> 0.827 m with the parabola
  // fit; 0.833 -> 0.835 m before the raised-cell rule and the step guard; both fusions have the
  // same cells, so the common cells are the median's: 0.794 -> 0.805 m when the adaptive fill was
  // its own; 1.062 -> 1.033 m when the fill bridged steps). Bounds 0.03 m: the asan preset's build
  // (other float contraction, so slightly other disparities) moves these figures by about 0.015 m.
  EXPECT_NEAR(Row(t, 1, "adaptive", "learned")["rmse_common_m"].get<double>(), 0.834, 0.03);
  EXPECT_NEAR(Row(t, 2, "adaptive", "learned")["rmse_common_m"].get<double>(), 0.829, 0.03);
  // With the vertical offset only (no DSM takes its own horizontal shift) the adaptive median is
  // below the median at both K: measured 0.928 / 0.952 m (K = 1) and 0.917 / 0.942 m (K = 2)
  // (with the parabola fit 0.921 / 0.936 and 0.906 / 0.921 m, where eval's least squares had
  // them level: 0.911 / 0.913, 0.906 / 0.905 m).
  for (const int k : {1, 2})
    EXPECT_LT(Row(t, k, "adaptive", "learned")["rmse_vertical_m"].get<double>() + 0.008,
              Row(t, k, "median", "learned")["rmse_vertical_m"].get<double>())
        << "K = " << k;
  EXPECT_NEAR(Row(t, 2, "adaptive", "learned")["rmse_vertical_m"].get<double>(), 0.917, 0.03);
  // On every truth cell (holes filled, as the seed scores "all the points") the second pair
  // fills holes the first left: measured 1.882 -> 1.840 m (adaptive), 1.873 -> 1.836 m (median).
  for (const char* fusion : {"adaptive", "median"})
    EXPECT_LT(Row(t, 2, fusion, "learned")["rmse_filled_m"].get<double>() + 0.015,
              Row(t, 1, fusion, "learned")["rmse_filled_m"].get<double>())
        << fusion;
  EXPECT_NEAR(Row(t, 2, "adaptive", "learned")["rmse_filled_m"].get<double>(), 1.840, 0.05);

  ExpectStudyFiguresReportAndCsv(study, out.path(), t);
}

TEST(ExperimentCli, RefusesBadStudiesBeforeWriting) {
  const Scene& s = Seed2();
  testing::TempDir out;
  struct Case {
    std::string args, message;
  };
  const std::string truth = " --truth " + s.path("truth_dsm.tif");
  const std::vector<Case> cases = {
      {s.images() + "--k 0,2" + truth, "experiment: --k 0: each K must be 1 or more"},
      {s.images() + "--k 1.5" + truth, "experiment.k: 1.5 is not a whole number of pairs"},
      {s.images() + "--fusion median,mean" + truth,
       "experiment.fusions: 'mean': use median and/or adaptive"},
      {s.images() + "--selection learned" + truth,
       "experiment: --selection learned needs --lidar-sample FILE"},
      {s.images() + "--k 1,2", "experiment: --truth TRUTH.tif is required"},
      {"--preset table2", "experiment --preset 'table2': the one preset is table1"},
  };
  for (const Case& c : cases) {
    const std::string dir = out / "x";
    const testing::CommandResult r = testing::RunCli("experiment " + c.args + " --out " + dir);
    EXPECT_NE(r.exit_code, 0) << c.args;
    EXPECT_NE(r.out.find(c.message), std::string::npos) << c.args << "\n" << r.out;
    EXPECT_FALSE(fs::exists(dir)) << c.args;
  }
}

TEST(ExperimentCli, ExampleConfigLoadsAndTheFlagsComeAfterIt) {
  // configs/experiment/study.yaml loads; --k (a flag) overrides its experiment.k, --set last.
  const std::string cfg = testing::SourcePath("configs/experiment/study.yaml");
  testing::CommandResult r = testing::RunCli("experiment --print-config --config " + cfg);
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("  k: [1, 2]\n"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("  selections: [\"learned\", \"heuristic\"]\n"), std::string::npos) << r.out;
  r = testing::RunCli("experiment --print-config --config " + cfg +
                      " --k 3,4 --set experiment.fusions=[median]");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("  k: [3, 4]\n"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("  fusions: [\"median\"]\n"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace sat2dsm

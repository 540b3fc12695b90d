// One input of the config fuzzer (tests/fuzz/fuzz_config.cc), shared with its GoogleTest
// (tests/core/config_fuzz_test.cc) so that the corpus and the kept crashers run through exactly the
// checks the fuzzer applies. The schema has every kind of key `sat2dsm run` declares (apps/run.cc),
// under run's own names so that configs/run/defaults.yaml and its variants reach deep into it.
#pragma once

#include <sstream>
#include <string>
#include <vector>

#include "core/config.h"

namespace sat2dsm::testing {

struct FuzzConfigValues {
  std::vector<std::string> images;
  std::string out;
  int band = 0;
  std::vector<double> aoi_utm, aoi_lonlat;
  int epsg = 0;
  double resolution = 0;
  int pairs = 5;
  std::vector<double> angle_range = {10, 30};
  double min_aoi_overlap = 0.5;
  std::string ranking, fusion = "adaptive";
  double gamma = 0.6;
  std::string on_error = "stop";
  bool keep_pair_dsms = false, progress = true;
};

inline void DeclareFuzzConfig(core::ConfigSchema& s, FuzzConfigValues& v) {
  s.Add("images", &v.images, "input images");
  s.Add("out", &v.out, "output folder");
  s.Add("band", &v.band, "0 = luminance, or a 1-based band",
        [](int b) { return b >= 0 ? "" : std::string("must be 0 (luminance) or more"); });
  s.Add("aoi.utm", &v.aoi_utm, "xmin ymin xmax ymax", 4);
  s.Add("aoi.lonlat", &v.aoi_lonlat, "lon_min lat_min lon_max lat_max", 4);
  s.Add("aoi.epsg", &v.epsg, "EPSG code");
  s.Add("resolution", &v.resolution, "metres per cell",
        [](double r) { return r >= 0 ? "" : std::string("must be >= 0"); });
  s.Add("pairs.count", &v.pairs, "K",
        [](int k) { return k >= 1 ? "" : std::string("must be 1 or more"); });
  s.Add("pairs.angle_range", &v.angle_range, "degrees", 2);
  s.Add("pairs.min_aoi_overlap", &v.min_aoi_overlap, "fraction");
  s.Add("pairs.ranking", &v.ranking, "ranking", {"", "heuristic", "learned"});
  s.Add("fusion.method", &v.fusion, "method", {"adaptive", "median"});
  s.Add("fusion.gamma", &v.gamma, "threshold",
        [](double g) { return g >= 0 && g <= 1 ? "" : std::string("must be in [0, 1]"); });
  s.Add("engine.on_tile_error", &v.on_error, "stop or nodata", {"stop", "nodata"});
  s.Add("keep_pair_dsms", &v.keep_pair_dsms, "keep");
  s.Add("progress", &v.progress, "progress");
}

// The input is YAML text for LoadYamlText; each of its lines `#set key=value` (a comment to YAML)
// is also applied as `--set key=value` afterwards. Returns "" or the broken invariant: no exception
// escapes; a refusal names its origin; the values obey their checks; and the effective config
// (ToYaml) loads into fresh defaults and prints the same again.
inline std::string CheckFuzzConfigInput(const std::string& text) {
  FuzzConfigValues v;
  core::ConfigSchema s;
  DeclareFuzzConfig(s, v);
  std::string loaded_ok;
  try {
    const core::Status st = s.LoadYamlText(text, "fuzz.yaml");
    if (!st.ok() && st.message().rfind("fuzz.yaml: ", 0) != 0)
      return "a refusal without its origin: " + st.message();
    std::istringstream lines(text);
    for (std::string line; std::getline(lines, line);) {
      if (line.rfind("#set ", 0) != 0) continue;
      const core::Status set = s.Set(line.substr(5));
      if (!set.ok() && set.message().rfind("--set", 0) != 0)
        return "a --set refusal not naming --set: " + set.message();
    }
  } catch (const std::exception& e) {
    return std::string("exception escaped the loader: ") + e.what();
  }
  if (v.band < 0 || v.pairs < 1 || v.resolution < 0 || !(v.gamma >= 0 && v.gamma <= 1))
    return "a value past its check";
  if ((!v.aoi_utm.empty() && v.aoi_utm.size() != 4) || v.angle_range.size() > 2 ||
      (v.angle_range.size() == 1))
    return "a list of the wrong length";
  const std::string effective = s.ToYaml();
  FuzzConfigValues w;
  core::ConfigSchema t;
  DeclareFuzzConfig(t, w);
  try {
    const core::Status st = t.LoadYamlText(effective, "effective");
    if (!st.ok()) return "the effective config does not load back: " + st.message();
  } catch (const std::exception& e) {
    return std::string("exception loading the effective config: ") + e.what();
  }
  if (t.ToYaml() != effective) return "the effective config changes when read back";
  return "";
}

}  // namespace sat2dsm::testing

// The scene simulator (issue 3): plans a multi-view acquisition over the procedural world, fits
// vendor-style RPCs to the rigorous pushbroom cameras, renders every view tile by tile by ray
// marching the surface, and streams images, truth DSM and metadata to disk.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/rpc.h"
#include "core/status.h"
#include "core/window.h"
#include "stages/simulation/geometry.h"
#include "stages/simulation/surface.h"

namespace sat2dsm::simulation {

using core::Result;
using core::Status;

struct SimulationOptions {
  std::string preset = "tiny";  // tiny, small, region1, region2, scene, or a FILE.json
  uint64_t seed = 1;
  std::string out_dir;    // created when missing
  int views = 0;          // number of images; 0 = the preset's default
  double size_m = 0;      // side of the square truth area, metres; 0 = preset default
  double gsd = 0.5;       // nadir ground sampling distance of the images, metres
  int threads = 0;        // worker threads; 0 = all cores. Never changes the output.
  int supersampling = 2;  // ray samples per pixel along each axis
  int tile_size = 512;    // render tile, pixels (multiple of 256)

  Status Validate() const;
};

// Preset names in the order they are documented.
const std::vector<std::string>& PresetNames();

// A scene preset: the size of the world and its character. The built-in ones are also shipped as
// configs/simulate/<name>.json; `--preset FILE.json` reads one in the same format (every key
// required, unknown keys rejected).
struct ScenePreset {
  std::string name;
  double size_m = 100;             // side of the square truth area, metres
  int views = 4;                   // number of images
  double terrain_slope = 0.02;     // terrain gradient magnitude, metres per metre
  double undulation_m = 1.5;       // amplitude of the terrain undulation, metres
  double midrise_fraction = 0.15;  // share of 4-7 storey buildings
  double tower_fraction = 0;       // share of built blocks holding one 30-45 m tower

  Status Validate(const std::string& where) const;
};

const std::vector<ScenePreset>& BuiltInPresets();
// A built-in preset by name, or the preset file when `name_or_file` ends in ".json".
Result<ScenePreset> ResolvePreset(const std::string& name_or_file);
Result<ScenePreset> ParsePresetJson(const std::string& text, const std::string& where);
// The preset in the file format (what configs/simulate/<name>.json holds).
std::string PresetToJson(const ScenePreset& preset);

struct Radiometry {
  double gain = 1600;          // DN per unit reflectance
  double dark = 40;            // DN offset
  double transmittance = 1;    // haze: multiplies the surface radiance
  double path = 0.01;          // haze: additive path radiance, reflectance units
  double sky = 0.18;           // share of diffuse sky light
  double psf_sigma_px = 0.5;   // Gaussian PSF, pixels
  double read_noise_dn = 1.5;  // noise sigma^2 = read^2 + shot * signal
  double shot = 0.05;
  bool hazy = false;
};

struct ViewPlan {
  std::string name;          // img_01, ...
  double unix_time = 0;      // acquisition (first line) UTC, seconds since 1970
  double off_nadir_deg = 0;  // at the satellite
  double zenith_deg = 0;     // of the line of sight at the scene centre
  double sat_azimuth_deg = 0, sat_elevation_deg = 0;  // seen from the scene centre
  double in_track_deg = 0, cross_track_deg = 0;
  double sun_azimuth_deg = 0, sun_elevation_deg = 0;
  double scan_azimuth_deg = 0;  // direction of satellite motion (image rows)
  double altitude_m = 0;        // of the orbit
  PushbroomCamera camera;       // the truth geometry (unbiased)
  int64_t width = 0, height = 0;
  core::RpcCoefficients rpc_true;             // cubic RPC fitted to `camera`
  core::RpcCoefficients rpc_written;          // rpc_true with the pointing bias folded in
  double bias_col = 0, bias_row = 0;          // written RPC = true RPC + bias, pixels
  double fit_rms_px = 0, fit_max_px = 0;      // on the fit grid
  double check_rms_px = 0, check_max_px = 0;  // on an independent check grid
  DateState date;
  Radiometry radiometry;
};

struct ScenePlan {
  SimulationOptions options;
  ScenePreset preset;  // what options.preset resolved to
  SurfaceParams surface;
  int epsg = 32611;
  Geodetic centre;                                           // scene centre (lon, lat, base height)
  double truth_x_min = 0, truth_y_max = 0, truth_res = 0.5;  // UTM metres
  int64_t truth_width = 0, truth_height = 0;
  core::Window sample_window;           // truth_sample.tif within truth_dsm.tif, DSM pixels
  double h_min = 0, h_max = 0;          // bounds of the surface anywhere a view sees, metres
  double rpc_h_min = 0, rpc_h_max = 0;  // height range the RPCs were fitted over
  std::vector<ViewPlan> views;
  Eigen::MatrixXd intersection_deg;  // pairwise angles between lines of sight at the centre
  double min_intersection_deg = 0, max_intersection_deg = 0;
};

// The planning pass: every scene-wide decision (geometry, dates, radiometry, RPC fits).
Result<ScenePlan> PlanScene(const SimulationOptions& options);

// Renders `window` (image pixels; may extend past the image) of view `view` as 11-bit DNs.
// Deterministic: the value of a pixel depends only on the plan and its position in the tiling of
// `window`'s origin-aligned tile grid.
core::Raster<uint16_t> RenderViewWindow(const ScenePlan& plan, int view,
                                        const core::Window& window);

// Truth DSM values of `window` (DSM pixels of the truth grid), ellipsoidal metres.
core::Raster<float> RenderTruthWindow(const ScenePlan& plan, const core::Window& window);

// Progress callback: (done, total) work units.
using ProgressFn = std::function<void(int64_t, int64_t)>;

// Writes img_XX.tif (+ .RPB, .IMD), truth_dsm.tif, truth_sample.tif and scene.json into
// options.out_dir, streaming tile by tile with bounded memory.
Status WriteScene(const ScenePlan& plan, const ProgressFn& progress = nullptr);

// PlanScene + WriteScene.
Status Simulate(const SimulationOptions& options, const ProgressFn& progress = nullptr);

}  // namespace sat2dsm::simulation

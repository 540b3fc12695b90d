// Multi-pair median fusion through the tiling engine.
#include "stages/fusion/fusion.h"

#include <fmt/format.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "tiling/raster_source.h"

namespace sat2dsm::stages::fusion {

namespace {

constexpr float kNan = std::numeric_limits<float>::quiet_NaN();

// What every "not on one grid" error ends with: how to make DSMs that share a grid.
const char kOneGridHint[] =
    "the DSMs to fuse must be on one grid: make them with the same "
    "`sat2dsm dsm --aoi-utm XMIN YMIN XMAX YMAX --epsg N --resolution M`";

std::string FormatTransform(const core::GeoTransform& gt) {
  return fmt::format("({}, {}, {}, {}, {}, {})", gt.c[0], gt.c[1], gt.c[2], gt.c[3], gt.c[4],
                     gt.c[5]);
}

// Two geotransforms are the same grid when every coefficient agrees to 1e-9 relative; the
// rotation terms (usually 0) are measured against the pixel size.
bool SameTransform(const core::GeoTransform& a, const core::GeoTransform& b) {
  const double scale = std::max(std::fabs(a.c[1]), std::fabs(a.c[5]));
  for (size_t k = 0; k < 6; ++k) {
    const double tol = 1e-9 * std::max({std::fabs(a.c[k]), std::fabs(b.c[k]), scale});
    if (!(std::fabs(a.c[k] - b.c[k]) <= tol)) return false;
  }
  return true;
}

std::string CrsName(const core::Dataset& ds) {
  if (const int epsg = ds.epsg(); epsg != 0) return "EPSG:" + std::to_string(epsg);
  OGRSpatialReference srs(ds.projection_wkt().c_str());
  const char* name = srs.GetName();
  return name ? std::string("'") + name + "'" : std::string("an unnamed CRS");
}

}  // namespace

core::Status FusionOptions::Validate() const {
  if (inputs.size() < 2)
    return core::Status::Failure("fuse: give at least 2 input DSMs (got " +
                                 std::to_string(inputs.size()) + ")");
  if (out.empty()) return core::Status::Failure("fuse: --out FUSED.tif is required");
  const int n = static_cast<int>(inputs.size());
  if (min_count < 1 || min_count > n)
    return core::Status::Failure("--min-count " + std::to_string(min_count) +
                                 ": give a number of inputs from 1 to " + std::to_string(n));
  std::error_code ec;
  const std::filesystem::path out_path = std::filesystem::weakly_canonical(out, ec);
  for (size_t i = 0; i < inputs.size(); ++i) {
    std::error_code ec_in;
    if (!ec && std::filesystem::weakly_canonical(inputs[i], ec_in) == out_path && !ec_in)
      return core::Status::Failure("fuse: --out " + out + " is also input " +
                                   std::to_string(i + 1) + "; write the fused DSM to a new file");
  }
  return core::Status::Ok();
}

float MedianOf(std::span<float> v) {
  const size_t n = v.size();
  if (n == 0) return kNan;
  if (n <= 32) {
    // Insertion sort: the typical handful of pairs per cell.
    for (size_t i = 1; i < n; ++i) {
      const float x = v[i];
      size_t j = i;
      for (; j > 0 && v[j - 1] > x; --j) v[j] = v[j - 1];
      v[j] = x;
    }
    if (n % 2 == 1) return v[n / 2];
    return static_cast<float>(0.5 * (static_cast<double>(v[n / 2 - 1]) + v[n / 2]));
  }
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(n / 2);
  std::nth_element(v.begin(), mid, v.end());
  if (n % 2 == 1) return *mid;
  const float below = *std::max_element(v.begin(), mid);
  return static_cast<float>(0.5 * (static_cast<double>(below) + *mid));
}

FusionCounts::FusionCounts(size_t inputs) : histogram_(inputs + 1), input_valid_(inputs) {}

std::vector<int64_t> FusionCounts::histogram() const {
  std::vector<int64_t> h;
  for (const auto& x : histogram_) h.push_back(x.load());
  return h;
}

std::vector<int64_t> FusionCounts::input_valid_cells() const {
  std::vector<int64_t> v;
  for (const auto& x : input_valid_) v.push_back(x.load());
  return v;
}

int64_t FusionCounts::valid_cells() const { return valid_.load(); }

void FusionCounts::Add(std::span<const int64_t> histogram, std::span<const int64_t> input_valid,
                       int64_t valid) {
  for (size_t k = 0; k < histogram.size() && k < histogram_.size(); ++k)
    histogram_[k] += histogram[k];
  for (size_t k = 0; k < input_valid.size() && k < input_valid_.size(); ++k)
    input_valid_[k] += input_valid[k];
  valid_ += valid;
}

MedianFusionStage::MedianFusionStage(std::vector<int> sources, core::Window extent, int min_count,
                                     FusionCounts* counts)
    : sources_(std::move(sources)), extent_(extent), min_count_(min_count), counts_(counts) {}

std::vector<tiling::SourceRequest> MedianFusionStage::Footprint(const core::Window& out) const {
  std::vector<tiling::SourceRequest> req(sources_.size());
  for (size_t i = 0; i < sources_.size(); ++i) {
    req[i].source = sources_[i];
    req[i].core = out.Intersect(extent_);
    req[i].halo = 0;  // per cell: no neighbours read
    req[i].bounds = extent_;
  }
  return req;
}

void MedianFusionStage::Process(std::span<const core::Raster<float>> inputs,
                                core::Raster<float>& out, tiling::Scratch& /*scratch*/) const {
  const core::Window& w = out.window();
  const size_t n = inputs.size();
  std::vector<int64_t> histogram(n + 1, 0), input_valid(n, 0);
  int64_t valid = 0;
  std::vector<float> values(n);
  std::vector<const float*> rows(n);
  for (int64_t y = w.y0; y < w.y1(); ++y) {
    for (size_t i = 0; i < n; ++i) {
      const core::Raster<float>& r = inputs[i];
      const core::Window& rw = r.window();
      // Each input holds exactly this window (the footprint is the output window itself); a
      // raster that does not cover the row (an empty request) has no values there.
      rows[i] = (!r.empty() && y >= rw.y0 && y < rw.y1() && rw.x0 <= w.x0 && rw.x1() >= w.x1())
                    ? r.row(y - rw.y0) + (w.x0 - rw.x0)
                    : nullptr;
    }
    float* dst = out.row(y - w.y0);
    for (int64_t x = 0; x < w.width; ++x) {
      size_t k = 0;
      for (size_t i = 0; i < n; ++i) {
        if (rows[i] == nullptr) continue;
        const float v = rows[i][x];
        if (std::isfinite(v)) {
          values[k++] = v;
          ++input_valid[i];
        }
      }
      ++histogram[k];
      if (static_cast<int>(k) >= min_count_) {
        dst[x] = MedianOf(std::span<float>(values.data(), k));
        ++valid;
      } else {
        dst[x] = kNan;
      }
    }
  }
  if (counts_ != nullptr) counts_->Add(histogram, input_valid, valid);
}

tiling::Pipeline FusionSetup::pipeline() const {
  tiling::Pipeline p;
  p.branches = {stage.get()};
  return p;
}

core::Result<FusionSetup> PrepareFusion(const FusionOptions& o, const tiling::EngineOptions& eo) {
  if (core::Status st = o.Validate(); !st.ok()) return st;
  FusionSetup setup;
  // First: the engine holds GDAL's block cache within the memory plan from here on.
  setup.engine = std::make_unique<tiling::Engine>(eo);
  std::vector<std::unique_ptr<tiling::RasterSource>> sources;
  for (const std::string& path : o.inputs) {
    core::Result<std::unique_ptr<tiling::RasterSource>> s =
        tiling::RasterSource::Open(path, 1, eo.block_size);
    if (!s.ok()) return s.status();
    const core::Dataset& ds = (*s)->dataset();
    if (!ds.has_geotransform())
      return core::Status::Failure(path +
                                   ": the DSM has no geotransform (it must be georeferenced)");
    if (ds.projection_wkt().empty())
      return core::Status::Failure(path +
                                   ": the DSM has no CRS; assign its grid's (gdal_edit.py "
                                   "-a_srs EPSG:N " +
                                   path + ")");
    sources.push_back(std::move(s).value());
  }
  const core::Dataset& first = sources[0]->dataset();
  const OGRSpatialReference first_srs(first.projection_wkt().c_str());
  for (size_t i = 1; i < sources.size(); ++i) {
    const core::Dataset& ds = sources[i]->dataset();
    if (ds.width() != first.width() || ds.height() != first.height())
      return core::Status::Failure(fmt::format("{} is {} x {} cells but {} is {} x {}: {}",
                                               ds.path(), ds.width(), ds.height(), first.path(),
                                               first.width(), first.height(), kOneGridHint));
    if (!SameTransform(first.geotransform(), ds.geotransform()))
      return core::Status::Failure(fmt::format("{} has the geotransform {} but {} has {}: {}",
                                               ds.path(), FormatTransform(ds.geotransform()),
                                               first.path(), FormatTransform(first.geotransform()),
                                               kOneGridHint));
    const OGRSpatialReference srs(ds.projection_wkt().c_str());
    if (!srs.IsSame(&first_srs))
      return core::Status::Failure(fmt::format("{} is in {} but {} is in {}: {}", ds.path(),
                                               CrsName(ds), first.path(), CrsName(first),
                                               kOneGridHint));
  }
  setup.grid.transform = first.geotransform();
  setup.grid.width = first.width();
  setup.grid.height = first.height();
  setup.grid.epsg = first.epsg();
  setup.grid.wkt = first.projection_wkt();
  std::vector<int> ids;
  for (auto& s : sources) ids.push_back(setup.engine->AddSource(std::move(s)));
  setup.counts = std::make_unique<FusionCounts>(ids.size());
  setup.stage = std::make_unique<MedianFusionStage>(std::move(ids), setup.grid.full_window(),
                                                    o.min_count, setup.counts.get());
  core::LogInfo(
      "fuse", "{} DSMs on a {} x {} grid at {} m ({}), median of >= {} values", o.inputs.size(),
      setup.grid.width, setup.grid.height, setup.grid.transform.PixelSizeX(),
      setup.grid.epsg ? "EPSG " + std::to_string(setup.grid.epsg) : "its CRS", o.min_count);
  return setup;
}

core::Result<FusionRun> RunFusion(const FusionOptions& o, const tiling::EngineOptions& eo) {
  core::Result<FusionSetup> setup = PrepareFusion(o, eo);
  if (!setup.ok()) return setup.status();
  tiling::WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  wo.metadata["SAT2DSM_PRODUCT"] = "dsm";
  {
    // Heights keep the inputs' reference (what `sat2dsm dsm` wrote into them).
    const auto md = setup->engine->source(0).dataset().metadata();
    if (auto it = md.find("SAT2DSM_HEIGHTS"); it != md.end())
      wo.metadata["SAT2DSM_HEIGHTS"] = it->second;
  }
  wo.metadata["SAT2DSM_FUSION"] =
      fmt::format("median of {} DSMs, at least {} values per cell", o.inputs.size(), o.min_count);
  std::string names;
  for (const std::string& p : o.inputs)
    names += (names.empty() ? "" : ",") + std::filesystem::path(p).filename().string();
  wo.metadata["SAT2DSM_INPUTS"] = names;
  core::Result<tiling::RunReport> r =
      setup->engine->RunToFile(setup->pipeline(), setup->grid, o.out, wo);
  if (!r.ok()) return r.status();
  // The product is in place; until its report is too, a failure must not leave it looking done.
  core::RemoveUnlessKept product(o.out);
  FusionRun run;
  run.report = *r;
  run.cells = setup->grid.width * setup->grid.height;
  run.valid_cells = setup->counts->valid_cells();
  run.input_valid_cells = setup->counts->input_valid_cells();
  run.count_histogram = setup->counts->histogram();

  nlohmann::json j = r->ToJson();
  j["command"] = "fuse";
  j["out"] = o.out;
  j["method"] = "median";
  j["min_count"] = o.min_count;
  nlohmann::json inputs = nlohmann::json::array();
  for (size_t i = 0; i < o.inputs.size(); ++i)
    inputs.push_back({{"path", o.inputs[i]}, {"valid_cells", run.input_valid_cells[i]}});
  j["inputs"] = inputs;
  j["grid"] = {{"width", setup->grid.width},
               {"height", setup->grid.height},
               {"epsg", setup->grid.epsg},
               {"resolution_m", setup->grid.transform.PixelSizeX()}};
  j["cells"] = run.cells;
  j["valid_cells"] = run.valid_cells;
  j["valid_fraction"] =
      run.cells > 0 ? static_cast<double>(run.valid_cells) / static_cast<double>(run.cells) : 0.0;
  // count_histogram[k]: cells where exactly k inputs had a value (tiles that failed under
  // --on-tile-error nodata are not counted).
  j["count_histogram"] = run.count_histogram;
  run.json = j;
  if (core::Status st = tiling::WriteReportJson(o.report, o.out, j); !st.ok()) return st;
  product.Keep();
  return run;
}

}  // namespace sat2dsm::stages::fusion

// Multi-pair median and adaptive median fusion through the tiling engine.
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
const char kGuideGridHint[] =
    "the guide must be on the DSMs' grid: make it with `sat2dsm ortho IMAGE --dem DSM.tif "
    "--aoi-utm XMIN YMIN XMAX YMAX --epsg N --resolution M` of the DSMs' grid";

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

// `ds` on `first`'s grid: same size, geotransform (SameTransform) and CRS; `hint` ends the error.
core::Status CheckSameGrid(const core::Dataset& ds, const core::Dataset& first, const char* hint) {
  if (ds.width() != first.width() || ds.height() != first.height())
    return core::Status::Failure(fmt::format("{} is {} x {} cells but {} is {} x {}: {}", ds.path(),
                                             ds.width(), ds.height(), first.path(), first.width(),
                                             first.height(), hint));
  if (!SameTransform(first.geotransform(), ds.geotransform()))
    return core::Status::Failure(fmt::format("{} has the geotransform {} but {} has {}: {}",
                                             ds.path(), FormatTransform(ds.geotransform()),
                                             first.path(), FormatTransform(first.geotransform()),
                                             hint));
  const OGRSpatialReference first_srs(first.projection_wkt().c_str());
  const OGRSpatialReference srs(ds.projection_wkt().c_str());
  if (!srs.IsSame(&first_srs))
    return core::Status::Failure(fmt::format("{} is in {} but {} is in {}: {}", ds.path(),
                                             CrsName(ds), first.path(), CrsName(first), hint));
  return core::Status::Ok();
}

// Band `band` of `path` as an engine source, georeferenced (geotransform and CRS); `what`
// ("DSM", "guide") names the raster in the errors.
core::Result<std::unique_ptr<tiling::RasterSource>> OpenGeoreferenced(const std::string& path,
                                                                      int band, int64_t block,
                                                                      const std::string& what) {
  core::Result<std::unique_ptr<tiling::RasterSource>> s =
      tiling::RasterSource::Open(path, band, block);
  if (!s.ok()) return s.status();
  const core::Dataset& ds = (*s)->dataset();
  if (!ds.has_geotransform())
    return core::Status::Failure(path + ": the " + what +
                                 " has no geotransform (it must be georeferenced)");
  if (ds.projection_wkt().empty())
    return core::Status::Failure(path + ": the " + what +
                                 " has no CRS; assign its grid's (gdal_edit.py -a_srs EPSG:N " +
                                 path + ")");
  return s;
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
  if (method == FusionMethod::kMedian && !guide.empty())
    return core::Status::Failure("fuse: --guide " + guide +
                                 " is used only with --fusion adaptive (the median needs none)");
  if (method == FusionMethod::kAdaptive) {
    if (guide.empty())
      return core::Status::Failure(
          "fuse: --fusion adaptive needs --guide ORTHO.tif (an orthophoto on the DSMs' grid, "
          "e.g. `sat2dsm ortho IMAGE --dem DSM.tif` with the DSMs' --aoi-utm, --epsg and "
          "--resolution)");
    AdaptiveMedianOptions a = adaptive;
    a.min_count = min_count;
    if (core::Status st = a.Validate(); !st.ok()) return st;
  }
  return core::Status::Ok();
}

namespace {

// Branchless Lomuto partition of a[0, n): the x with less(x) first; returns their number. No
// branch depends on the data, so the noisy heights of a window cost no mispredictions.
template <typename Less>
size_t Partition(float* a, size_t n, Less less) {
  size_t j = 0;
  for (size_t i = 0; i < n; ++i) {
    const float x = a[i];
    a[i] = a[j];
    a[j] = x;
    j += less(x) ? 1 : 0;
  }
  return j;
}

// The k-th smallest of a[0, n) (0-based); reorders a so that a[i] <= a[k] <= a[j] for i < k < j.
// Quickselect with branchless partitions: the first pivot is `hint` when finite (it need not be
// one of the values), then the median of three; a target within 3 of either end of the range is
// finished by min/max extraction, small ranges by insertion sort.
float SelectKth(float* a, size_t n, size_t k, float hint) {
  size_t lo = 0, hi = n;  // a[lo, hi) holds rank k; everything left <= it <= everything right
  for (int level = 0; hi - lo > 16; ++level) {
    if (k - lo <= 3) {  // the (k - lo)-th smallest: pull the minima to the front
      for (; lo < k; ++lo) {
        size_t m = lo;
        for (size_t i = lo + 1; i < hi; ++i) m = a[i] < a[m] ? i : m;
        std::swap(a[lo], a[m]);
      }
      size_t m = lo;
      for (size_t i = lo + 1; i < hi; ++i) m = a[i] < a[m] ? i : m;
      std::swap(a[lo], a[m]);
      return a[k];
    }
    if (hi - 1 - k <= 3) {  // near the top: the maxima to the back
      for (size_t top = hi; top > k; --top) {
        size_t m = lo;
        for (size_t i = lo + 1; i < top; ++i) m = a[i] > a[m] ? i : m;
        std::swap(a[top - 1], a[m]);
      }
      return a[k];
    }
    if (level >= 24) {  // adversarial pivots: give up on them
      std::nth_element(a + lo, a + k, a + hi);
      return a[k];
    }
    const bool from_hint = level == 0 && std::isfinite(hint);
    float p = hint;
    if (!from_hint) {
      const float x = a[lo], y = a[lo + (hi - lo) / 2], z = a[hi - 1];
      p = std::max(std::min(x, y), std::min(std::max(x, y), z));
    }
    const size_t j = lo + Partition(a + lo, hi - lo, [p](float x) { return x < p; });
    if (k < j) {
      hi = j;
      continue;
    }
    if (from_hint) {  // the hint need not be a value: no "equal" block
      lo = j;
      continue;
    }
    // p is one of a[lo, hi): a[j, e) == p is not empty, so every level makes progress.
    const size_t e = j + Partition(a + j, hi - j, [p](float x) { return x <= p; });
    if (k < e) return p;
    lo = e;
  }
  for (size_t i = lo + 1; i < hi; ++i) {
    const float x = a[i];
    size_t j = i;
    for (; j > lo && a[j - 1] > x; --j) a[j] = a[j - 1];
    a[j] = x;
  }
  return a[k];
}

}  // namespace

float MedianOf(std::span<float> v, float hint) {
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
  const size_t k = (n - 1) / 2;  // the lower middle
  const float below = SelectKth(v.data(), n, k, hint);
  if (n % 2 == 1) return below;
  float above = v[k + 1];  // the upper middle: the least of what SelectKth left above rank k
  for (size_t i = k + 2; i < n; ++i) above = v[i] < above ? v[i] : above;
  return static_cast<float>(0.5 * (static_cast<double>(below) + above));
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

AdaptiveFusionStage::AdaptiveFusionStage(std::vector<int> layers, std::vector<int> guide,
                                         core::Window extent, AdaptiveMedianOptions options,
                                         FusionCounts* counts)
    : layers_(std::move(layers)),
      guide_(std::move(guide)),
      extent_(extent),
      options_(options),
      counts_(counts) {}

std::vector<tiling::SourceRequest> AdaptiveFusionStage::Footprint(const core::Window& out) const {
  std::vector<tiling::SourceRequest> req;
  for (const std::vector<int>* ids : {&layers_, &guide_})
    for (int id : *ids) {
      tiling::SourceRequest r;
      r.source = id;
      r.core = out.Intersect(extent_);
      r.halo = options_.radius;  // the window of eq. 3 around every output cell
      r.bounds = extent_;
      req.push_back(r);
    }
  return req;
}

size_t AdaptiveFusionStage::ScratchBytes(const core::Window& out) const {
  return AdaptiveMedianScratchBytes(out, layers_.size(), guide_.size(), options_.radius) +
         static_cast<size_t>(out.area()) * sizeof(float);
}

void AdaptiveFusionStage::Process(std::span<const core::Raster<float>> inputs,
                                  core::Raster<float>& out, tiling::Scratch& scratch) const {
  const size_t k_layers = layers_.size();
  if (k_layers == 0 || k_layers > 255 || inputs.size() != k_layers + guide_.size())
    throw core::Error("internal: AdaptiveFusionStage got " + std::to_string(inputs.size()) +
                      " inputs for " + std::to_string(k_layers) + " DSMs and " +
                      std::to_string(guide_.size()) + " guide bands");
  const std::span<const core::Raster<float>> layers = inputs.first(k_layers);
  const std::span<const core::Raster<float>> guide = inputs.subspan(k_layers);
  const core::Window& w = out.window();
  if (layers[0].empty() || !layers[0].window().Contains(w)) {
    // Not on the grid (the footprint is empty): no values.
    std::fill(out.values().begin(), out.values().end(), kNan);
    return;
  }
  core::Raster<float> count(w);
  AdaptiveMedian(layers, guide, options_, out, &count, scratch);
  if (counts_ == nullptr) return;
  std::vector<int64_t> histogram(layers.size() + 1, 0), input_valid(layers.size(), 0);
  int64_t valid = 0;
  for (size_t i = 0; i < out.size(); ++i) {
    ++histogram[static_cast<size_t>(count.data()[i])];
    valid += std::isfinite(out.data()[i]) ? 1 : 0;
  }
  for (size_t k = 0; k < k_layers; ++k) {
    const core::Raster<float>& r = layers[k];
    for (int64_t y = w.y0; y < w.y1(); ++y) {
      const float* row = r.row(y - r.window().y0) + (w.x0 - r.window().x0);
      for (int64_t x = 0; x < w.width; ++x) input_valid[k] += std::isfinite(row[x]) ? 1 : 0;
    }
  }
  counts_->Add(histogram, input_valid, valid);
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
  std::vector<std::unique_ptr<tiling::RasterSource>> sources, guide;
  for (const std::string& path : o.inputs) {
    core::Result<std::unique_ptr<tiling::RasterSource>> src =
        OpenGeoreferenced(path, 1, eo.block_size, "DSM");
    if (!src.ok()) return src.status();
    sources.push_back(std::move(src).value());
  }
  const core::Dataset& first = sources[0]->dataset();
  for (size_t i = 1; i < sources.size(); ++i)
    if (core::Status st = CheckSameGrid(sources[i]->dataset(), first, kOneGridHint); !st.ok())
      return st;
  if (o.method == FusionMethod::kAdaptive) {
    for (int band = 1;; ++band) {
      core::Result<std::unique_ptr<tiling::RasterSource>> src =
          OpenGeoreferenced(o.guide, band, eo.block_size, "guide");
      if (!src.ok()) return src.status();
      const int bands = src.value()->dataset().bands();
      guide.push_back(std::move(src).value());
      if (band >= bands) break;
    }
    if (core::Status st = CheckSameGrid(guide[0]->dataset(), first, kGuideGridHint); !st.ok())
      return st;
  }
  setup.grid.transform = first.geotransform();
  setup.grid.width = first.width();
  setup.grid.height = first.height();
  setup.grid.epsg = first.epsg();
  setup.grid.wkt = first.projection_wkt();
  std::vector<int> ids;
  for (auto& s : sources) ids.push_back(setup.engine->AddSource(std::move(s)));
  setup.counts = std::make_unique<FusionCounts>(ids.size());
  if (o.method == FusionMethod::kMedian) {
    setup.stage = std::make_unique<MedianFusionStage>(std::move(ids), setup.grid.full_window(),
                                                      o.min_count, setup.counts.get());
  } else {
    // Scene-wide guide range (a per-tile one would seam): sigma_c is given on a 0..255 scale.
    std::vector<core::BandWindow> bands;
    for (int b = 1; b <= static_cast<int>(guide.size()); ++b)
      bands.push_back({o.guide, b, setup.grid.full_window()});
    if (core::Status st =
            core::SampledPercentiles(bands, 0.005, 0.995, &setup.guide_lo, &setup.guide_hi);
        !st.ok())
      return st;
    if (!(setup.guide_hi > setup.guide_lo))
      return core::Status::Failure(fmt::format(
          "{}: the guide is flat (grey levels {} .. {}): it cannot steer the adaptive median; "
          "use --fusion median",
          o.guide, setup.guide_lo, setup.guide_hi));
    AdaptiveMedianOptions a = o.adaptive;
    a.min_count = o.min_count;
    a.sigma_c = o.adaptive.sigma_c * (setup.guide_hi - setup.guide_lo) / 255.0;
    setup.guide_sigma_c = a.sigma_c;
    setup.guide_bands = static_cast<int>(guide.size());
    std::vector<int> guide_ids;
    for (auto& g : guide) guide_ids.push_back(setup.engine->AddSource(std::move(g)));
    setup.stage = std::make_unique<AdaptiveFusionStage>(
        std::move(ids), std::move(guide_ids), setup.grid.full_window(), a, setup.counts.get());
  }
  core::LogInfo("fuse", "{} DSMs on a {} x {} grid at {} m ({}), {} of >= {} values",
                o.inputs.size(), setup.grid.width, setup.grid.height,
                setup.grid.transform.PixelSizeX(),
                setup.grid.epsg ? "EPSG " + std::to_string(setup.grid.epsg) : "its CRS",
                o.method == FusionMethod::kMedian ? "median" : "adaptive median", o.min_count);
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
  const bool adaptive = o.method == FusionMethod::kAdaptive;
  const AdaptiveMedianOptions& a = o.adaptive;
  wo.metadata["SAT2DSM_FUSION"] =
      adaptive ? fmt::format(
                     "adaptive median of {} DSMs guided by {} (radius {}, sigma_s {}, "
                     "sigma_c {}, gamma {}), at least {} values per cell",
                     o.inputs.size(), std::filesystem::path(o.guide).filename().string(), a.radius,
                     a.sigma_s, a.sigma_c, a.gamma, o.min_count)
               : fmt::format("median of {} DSMs, at least {} values per cell", o.inputs.size(),
                             o.min_count);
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
  j["method"] = adaptive ? "adaptive" : "median";
  j["min_count"] = o.min_count;
  if (adaptive)
    j["adaptive"] = {{"guide", o.guide},
                     {"guide_bands", setup->guide_bands},
                     {"radius", a.radius},
                     {"sigma_s", a.sigma_s},
                     {"sigma_c", a.sigma_c},
                     {"gamma", a.gamma},
                     // sigma_c is on a 0..255 scale of the guide's 0.5 / 99.5 percentiles
                     {"guide_range", {setup->guide_lo, setup->guide_hi}},
                     {"sigma_c_guide_units", setup->guide_sigma_c}};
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

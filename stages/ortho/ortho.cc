// Orthorectification through the tiling engine.
#include "stages/ortho/ortho.h"

#include <fmt/format.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <cmath>
#include <filesystem>
#include <limits>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc_io.h"
#include "tiling/layer_stack.h"

namespace sat2dsm::stages::ortho {

namespace {
constexpr float kNan = std::numeric_limits<float>::quiet_NaN();
}

int64_t KernelRadius(Resampling r) { return r == Resampling::kBilinear ? 1 : 1; }

core::Result<Resampling> ParseResampling(const std::string& name) {
  if (name == "bilinear") return Resampling::kBilinear;
  if (name == "nearest") return Resampling::kNearest;
  return core::Status::Failure("--resampling '" + name + "': use bilinear or nearest");
}

core::Status OrthoOptions::Validate() const {
  if (image.empty()) return core::Status::Failure("ortho: IMAGE is required");
  if (dem.empty()) return core::Status::Failure("ortho: --dem DEM.tif is required");
  if (out.empty()) return core::Status::Failure("ortho: --out ORTHO.tif is required");
  if (resolution < 0 || !std::isfinite(resolution))
    return core::Status::Failure("--resolution must be a positive number of metres");
  if (aoi && epsg == 0)
    return core::Status::Failure("--aoi-utm needs --epsg N (the UTM zone of the AOI, e.g. 32740)");
  if (band < 0) return core::Status::Failure("--band must be 0 (the luminance) or a 1-based band");
  return core::Status::Ok();
}

OrthoStage::OrthoStage(Geometry geometry, Resampling resampling)
    : g_(std::move(geometry)), resampling_(resampling) {
  plan_lonlat_ = std::make_unique<tiling::CrsTransform>(g_.grid.wkt);
  plan_dem_ = std::make_unique<tiling::CrsTransform>(g_.grid.wkt, g_.dem_wkt);
}

std::vector<tiling::SourceRequest> OrthoStage::Footprint(const core::Window& out) const {
  std::lock_guard<std::mutex> lock(plan_mutex_);
  std::vector<tiling::SourceRequest> req(2);
  req[0] = tiling::RpcFootprint(g_.camera, g_.grid, *plan_lonlat_, out, g_.h_min, g_.h_max,
                                KernelRadius(resampling_), g_.image_extent, g_.image_source);
  req[1] = tiling::RasterFootprint(g_.dem_transform, g_.dem_extent, g_.grid, *plan_dem_, out,
                                   /*kernel_radius=*/1, g_.dem_source);
  return req;
}

size_t OrthoStage::ScratchBytes(const core::Window& out) const {
  return static_cast<size_t>(out.width) * 8 * sizeof(double);
}

namespace {

// Value of `r` at whole pixel (x, y) of the full grid it was cut from; NaN outside it.
inline float At(const core::Raster<float>& r, int64_t x, int64_t y) {
  const core::Window& w = r.window();
  if (x < w.x0 || y < w.y0 || x >= w.x1() || y >= w.y1()) return kNan;
  return r(x - w.x0, y - w.y0);
}

// Bilinear for the DEM: every neighbour with a non-zero weight must have a value (GDAL's RPC DEM
// interpolation fails the point otherwise); neighbours of zero weight are ignored, so a pixel
// centre of the DEM's own grid reads exactly its cell even next to a hole.
inline double DemBilinear(const core::Raster<float>& dem, double c, double r) {
  const double u = c - 0.5, v = r - 0.5;
  if (!std::isfinite(u) || !std::isfinite(v)) return std::numeric_limits<double>::quiet_NaN();
  const double fu = std::floor(u), fv = std::floor(v);
  const int64_t x0 = static_cast<int64_t>(fu), y0 = static_cast<int64_t>(fv);
  const double ax = u - fu, ay = v - fv;
  const double w[4] = {(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay};
  const int64_t xs[4] = {x0, x0 + 1, x0, x0 + 1}, ys[4] = {y0, y0, y0 + 1, y0 + 1};
  double acc = 0;
  for (int k = 0; k < 4; ++k) {
    if (w[k] == 0) continue;
    acc += w[k] * At(dem, xs[k], ys[k]);  // NaN propagates
  }
  return acc;
}

}  // namespace

float Bilinear(const core::Raster<float>& img, const core::Window& extent, double c, double r) {
  if (!(c >= extent.x0 && r >= extent.y0 && c < extent.x1() && r < extent.y1())) return kNan;
  const double u = c - 0.5, v = r - 0.5;
  const double fu = std::floor(u), fv = std::floor(v);
  const int64_t x0 = static_cast<int64_t>(fu), y0 = static_cast<int64_t>(fv);
  const double ax = u - fu, ay = v - fv;
  const double w[4] = {(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay};
  const float p[4] = {At(img, x0, y0), At(img, x0 + 1, y0), At(img, x0, y0 + 1),
                      At(img, x0 + 1, y0 + 1)};
  double acc = 0, wsum = 0;
  for (int k = 0; k < 4; ++k) {
    if (std::isnan(p[k]) || w[k] == 0) continue;
    acc += w[k] * p[k];
    wsum += w[k];
  }
  if (wsum <= 1e-9) return kNan;
  return static_cast<float>(acc / wsum);
}

void OrthoStage::Process(std::span<const core::Raster<float>> inputs, core::Raster<float>& out,
                         tiling::Scratch& scratch) const {
  const core::Raster<float>& img = inputs[0];
  const core::Raster<float>& dem = inputs[1];
  const core::Window& w = out.window();
  if (img.empty() || dem.empty()) {
    std::fill(out.values().begin(), out.values().end(), kNan);
    return;
  }
  const tiling::CrsTransform& lonlat = scratch.Object<tiling::CrsTransform>(
      &plan_lonlat_, [&] { return std::make_unique<tiling::CrsTransform>(g_.grid.wkt); });
  const tiling::CrsTransform& to_dem = scratch.Object<tiling::CrsTransform>(
      &plan_dem_, [&] { return std::make_unique<tiling::CrsTransform>(g_.grid.wkt, g_.dem_wkt); });
  const size_t n = static_cast<size_t>(w.width);
  std::vector<double>& lon = scratch.Doubles(0);
  std::vector<double>& lat = scratch.Doubles(1);
  std::vector<double>& dx = scratch.Doubles(2);
  std::vector<double>& dy = scratch.Doubles(3);
  std::vector<double>& h = scratch.Doubles(4);
  std::vector<double>& col = scratch.Doubles(5);
  std::vector<double>& row = scratch.Doubles(6);
  for (auto* v : {&lon, &lat, &dx, &dy, &h, &col, &row}) v->resize(n);
  int64_t outside_footprint = 0;
  const core::Window& have = img.window();
  for (int64_t y = w.y0; y < w.y1(); ++y) {
    for (size_t i = 0; i < n; ++i) {
      g_.grid.PixelCentre(w.x0 + static_cast<int64_t>(i), y, lon[i], lat[i]);
      dx[i] = lon[i];
      dy[i] = lat[i];
    }
    lonlat.Transform(n, lon.data(), lat.data());
    to_dem.Transform(n, dx.data(), dy.data());
    for (size_t i = 0; i < n; ++i) {
      double c = 0, r = 0;
      if (std::isfinite(dx[i]) && std::isfinite(dy[i])) {
        g_.dem_transform.GeoToPixel(dx[i], dy[i], c, r);
        h[i] = DemBilinear(dem, c, r);
      } else {
        h[i] = std::numeric_limits<double>::quiet_NaN();
      }
      // NaN heights stay NaN through the projection and give NaN pixels below.
    }
    g_.camera.Project(lon.data(), lat.data(), h.data(), n, col.data(), row.data());
    float* dst = out.row(y - w.y0);
    for (size_t i = 0; i < n; ++i) {
      const double c = col[i], r = row[i];
      if (!std::isfinite(c) || !std::isfinite(r)) {
        dst[i] = kNan;
        continue;
      }
      if (resampling_ == Resampling::kBilinear) {
        const int64_t x0 = static_cast<int64_t>(std::floor(c - 0.5)),
                      y0 = static_cast<int64_t>(std::floor(r - 0.5));
        const core::Window support{x0, y0, 2, 2};
        if (!have.Contains(support.Intersect(g_.image_extent))) ++outside_footprint;
        dst[i] = Bilinear(img, g_.image_extent, c, r);
      } else {
        if (!(c >= 0 && r >= 0 && c < g_.image_extent.x1() && r < g_.image_extent.y1())) {
          dst[i] = kNan;
          continue;
        }
        const int64_t px = static_cast<int64_t>(std::floor(c)),
                      py = static_cast<int64_t>(std::floor(r));
        if (!have.Contains(px, py)) ++outside_footprint;
        dst[i] = At(img, px, py);
      }
    }
  }
  if (outside_footprint > 0)
    core::LogDebug("ortho", "window {}: {} pixels need image pixels outside the footprint {}", w.x0,
                   outside_footprint, have.x0);
}

core::Result<OrthoSetup> PrepareOrtho(const OrthoOptions& o, const tiling::EngineOptions& eo) {
  core::Status st = o.Validate();
  if (!st.ok()) return st;
  OrthoSetup setup;
  // First: the engine holds GDAL's block cache within the memory plan from here on (the DEM's
  // min/max scan below reads through it).
  setup.engine = std::make_unique<tiling::Engine>(eo);
  core::Result<core::RpcCamera> camera = core::LoadRpcCamera(o.image, o.orientation);
  if (!camera.ok()) return camera.status();
  core::Result<std::unique_ptr<tiling::RasterSource>> image =
      tiling::RasterSource::Open(o.image, o.all_bands ? 1 : o.band, eo.block_size);
  if (!image.ok()) return image.status();
  const int bands = o.all_bands ? (*image)->dataset().bands() : 1;
  core::Result<std::unique_ptr<tiling::RasterSource>> dem =
      tiling::RasterSource::Open(o.dem, 1, eo.block_size);
  if (!dem.ok()) return dem.status();
  const core::Dataset& dds = (*dem)->dataset();
  if (!dds.has_geotransform())
    return core::Status::Failure(o.dem +
                                 ": the DEM has no geotransform (it must be georeferenced)");
  const std::string dem_wkt = dds.projection_wkt();
  if (dem_wkt.empty())
    return core::Status::Failure(o.dem + ": the DEM has no CRS; assign one (gdal_edit.py -a_srs)");

  // Output grid: the AOI when given, else the DEM's own grid (resampled to --resolution).
  tiling::OutputGrid grid;
  const core::GeoTransform dgt = dds.geotransform();
  const int dem_epsg = dds.epsg();
  OGRSpatialReference dem_srs(dem_wkt.c_str());
  if (o.aoi) {
    double res = o.resolution;
    if (res == 0) {
      if (!dem_srs.IsProjected() || o.epsg != dem_epsg)
        return core::Status::Failure("--aoi-utm: give --resolution M (metres per pixel)");
      res = dgt.PixelSizeX();
    }
    core::Result<tiling::OutputGrid> g =
        tiling::GridFromAoi((*o.aoi)[0], (*o.aoi)[1], (*o.aoi)[2], (*o.aoi)[3], res, o.epsg);
    if (!g.ok()) return g.status();
    grid = *g;
  } else {
    if (!dem_srs.IsProjected())
      return core::Status::Failure(
          o.dem +
          ": the DEM is not in a projected CRS; give the output "
          "grid with --aoi-utm XMIN YMIN XMAX YMAX --epsg N --resolution M");
    if (!dgt.IsNorthUp())
      return core::Status::Failure(o.dem + ": the DEM grid is rotated; give --aoi-utm");
    if (o.epsg != 0 && o.epsg != dem_epsg)
      return core::Status::Failure("--epsg " + std::to_string(o.epsg) +
                                   " differs from the DEM's (" + std::to_string(dem_epsg) +
                                   "); give --aoi-utm in that CRS");
    if (o.resolution == 0 || o.resolution == dgt.PixelSizeX()) {
      grid.transform = dgt;
      grid.width = dds.width();
      grid.height = dds.height();
      grid.epsg = dem_epsg;
      grid.wkt = dem_wkt;
    } else {
      double x0, y0, x1, y1;
      dgt.PixelToGeo(0, 0, x0, y1);
      dgt.PixelToGeo(static_cast<double>(dds.width()), static_cast<double>(dds.height()), x1, y0);
      core::Result<tiling::OutputGrid> g =
          tiling::GridFromAoi(x0, y0, x1, y1, o.resolution, dem_epsg);
      if (!g.ok()) return g.status();
      grid = *g;
      grid.wkt = dem_wkt;
    }
  }

  // Scene height range (planning pass, once): the DEM's exact min/max.
  double minmax[2] = {0, 0};
  GDALRasterBand* band = dds.get()->GetRasterBand(1);
  if (band->ComputeRasterMinMax(FALSE, minmax) != CE_None || !std::isfinite(minmax[0]))
    return core::Status::Failure(o.dem + ": the DEM has no valid height");

  setup.grid = grid;
  const core::Window image_extent = (*image)->extent(), dem_extent = (*dem)->extent();
  // An output grid the image does not see would be written as nodata only: refuse it.
  if (tiling::RpcFootprint(*camera, grid, tiling::CrsTransform(grid.wkt), grid.full_window(),
                           minmax[0], minmax[1], 0, image_extent, 0)
          .core.empty())
    return core::Status::Failure(
        (o.aoi ? fmt::format("--aoi-utm {} {} {} {} (EPSG:{})", (*o.aoi)[0], (*o.aoi)[1],
                             (*o.aoi)[2], (*o.aoi)[3], o.epsg)
               : "the grid of --dem " + o.dem) +
        " lies outside the image " + o.image +
        " (no output pixel projects into it through its RPC at the DEM's heights); give an area "
        "the image covers");
  const int image_id = setup.engine->AddSource(std::move(image).value());
  const int dem_id = setup.engine->AddSource(std::move(dem).value());
  OrthoStage::Geometry geo{grid, *camera,    image_id, image_extent, dem_id,
                           dgt,  dem_extent, dem_wkt,  minmax[0],    minmax[1]};
  core::LogInfo("ortho", "grid {} x {} px at {} m (EPSG {}), heights {:.1f} .. {:.1f} m",
                grid.width, grid.height, grid.transform.PixelSizeX(), grid.epsg, geo.h_min,
                geo.h_max);
  for (int b = 2; b <= bands; ++b) {
    core::Result<std::unique_ptr<tiling::RasterSource>> s =
        tiling::RasterSource::Open(o.image, b, eo.block_size);
    if (!s.ok()) return s.status();
    OrthoStage::Geometry g = geo;
    g.image_source = setup.engine->AddSource(std::move(s).value());
    setup.band_stages.push_back(std::make_unique<OrthoStage>(std::move(g), o.resampling));
  }
  if (bands > 1) setup.stack = std::make_unique<tiling::LayerStack>(bands, "ortho_bands");
  setup.stage = std::make_unique<OrthoStage>(std::move(geo), o.resampling);
  return setup;
}

core::Result<tiling::RunReport> RunOrtho(const OrthoOptions& o, const tiling::EngineOptions& eo) {
  core::Result<OrthoSetup> setup = PrepareOrtho(o, eo);
  if (!setup.ok()) return setup.status();
  tiling::Pipeline pipeline;
  pipeline.branches = {setup->stage.get()};
  for (const auto& s : setup->band_stages) pipeline.branches.push_back(s.get());
  pipeline.fusion = setup->stack.get();
  tiling::WriterOptions wo;
  wo.nodata = std::numeric_limits<double>::quiet_NaN();
  wo.metadata["SAT2DSM_PRODUCT"] = "ortho";
  wo.metadata["SAT2DSM_SOURCE_IMAGE"] = std::filesystem::path(o.image).filename().string();
  wo.metadata["SAT2DSM_DEM"] = std::filesystem::path(o.dem).filename().string();
  // Several bands: one single-band layer file per band (<out>.band<k>.tif, the resume journal
  // with the first), then stacked into `out`.
  std::vector<std::string> paths = {o.out};
  if (pipeline.branches.size() > 1) {
    paths.clear();
    for (size_t k = 1; k <= pipeline.branches.size(); ++k)
      paths.push_back(o.out + ".band" + std::to_string(k) + ".tif");
  }
  core::Result<tiling::RunReport> r = setup->engine->RunToFiles(
      pipeline, setup->grid, paths, std::vector<tiling::WriterOptions>(paths.size(), wo));
  if (!r.ok()) return r;
  if (paths.size() > 1)
    if (core::Status st = tiling::StackAsCog(paths, o.out, wo); !st.ok()) return st;
  // The product is in place; until its report is too, a failure must not leave it looking done.
  core::RemoveUnlessKept product(o.out);
  nlohmann::json j = r->ToJson();
  j["command"] = "ortho";
  j["image"] = o.image;
  j["dem"] = o.dem;
  j["out"] = o.out;
  j["grid"] = {{"width", setup->grid.width},
               {"height", setup->grid.height},
               {"epsg", setup->grid.epsg},
               {"resolution_m", setup->grid.transform.PixelSizeX()}};
  if (core::Status st = tiling::WriteReportJson(o.report, o.out, j); !st.ok()) return st;
  product.Keep();
  return r;
}

}  // namespace sat2dsm::stages::ortho

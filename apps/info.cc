// sat2dsm info IMAGE...: what a user checks first about a set of images: size and bit depth, where
// the RPC came from and its validity, the ground footprint, the satellite's direction at the scene
// centre and, for several images, the pairwise intersection angles. Text or --json.
#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "apps/commands.h"
#include "core/gdal_io.h"
#include "core/rpc.h"
#include "core/rpc_io.h"
#include "stages/pairs/pairs.h"

namespace sat2dsm::apps {
namespace {

using nlohmann::json;
namespace pairs = stages::pairs;

struct ImageInfo {
  std::string path;
  // From the raster when GDAL opens it, else from the RPC file when it states the size.
  int64_t width = 0, height = 0;
  std::string size_from;  // "image", "rpc file" or "rpc normalisation box"
  std::optional<int> bands, bits;
  std::string data_type;
  std::optional<core::LoadedRpc> rpc;
  std::string rpc_error;
  std::optional<core::RpcCamera> camera;
  // Image box used for the footprint (GDAL convention): [col0, col1] x [row0, row1].
  double col0 = 0, col1 = 0, row0 = 0, row1 = 0;
  double h_min = 0, h_max = 0, h_centre = 0;  // metres
  std::optional<Eigen::Vector2d> centre_lonlat;
};

ImageInfo Inspect(const std::string& path) {
  ImageInfo info;
  info.path = path;
  core::Result<core::Dataset> ds = core::Dataset::Open(path);
  if (ds.ok()) {
    info.width = ds->width();
    info.height = ds->height();
    info.size_from = "image";
    info.bands = ds->bands();
    info.bits = ds->bit_depth();
    info.data_type = ds->data_type();
  }
  core::Result<core::LoadedRpc> rpc = core::LoadRpc(path);
  if (!rpc.ok()) {
    // A raster without an RPC is still described; anything else is an error for this file.
    if (!ds.ok()) throw core::Error(rpc.message());
    info.rpc_error = rpc.message();
    return info;
  }
  info.rpc = *rpc;
  info.camera.emplace(rpc->coefficients, path);
  const core::RpcCoefficients& c = rpc->coefficients;
  if (info.width == 0 && rpc->width > 0) {
    info.width = rpc->width;
    info.height = rpc->height;
    info.size_from = "rpc file";
  }
  if (info.width > 0) {
    info.col1 = static_cast<double>(info.width);
    info.row1 = static_cast<double>(info.height);
  } else {
    // Standalone RPC without a size: the RPC's normalisation box (the image it was fitted on).
    info.col0 = c.samp_off + 0.5 - std::abs(c.samp_scale);
    info.col1 = c.samp_off + 0.5 + std::abs(c.samp_scale);
    info.row0 = c.line_off + 0.5 - std::abs(c.line_scale);
    info.row1 = c.line_off + 0.5 + std::abs(c.line_scale);
    info.size_from = "rpc normalisation box";
  }
  info.h_min = info.camera->min_height();
  info.h_max = info.camera->max_height();
  info.h_centre = c.height_off;
  const core::LocalizeResult g = info.camera->Localize((info.col0 + info.col1) / 2,
                                                       (info.row0 + info.row1) / 2, info.h_centre);
  if (g.converged) info.centre_lonlat = Eigen::Vector2d(g.lon, g.lat);
  return info;
}

pairs::ImageBox Box(const ImageInfo& info) { return {info.col0, info.row0, info.col1, info.row1}; }

std::vector<std::optional<Eigen::Vector2d>> Footprint(const ImageInfo& info, double h) {
  return pairs::Footprint(*info.camera, Box(info), h);
}

struct PairInfo {
  size_t a, b;
  double lon, lat, h;
  double angle_deg;
  bool inside_both;
};

// For each pair, the angle at the centre of the overlap of the two footprints' lon/lat boxes (at
// the mean centre height); pairs whose footprints do not overlap get no angle.
std::vector<PairInfo> Pairs(const std::vector<ImageInfo>& images) {
  std::vector<PairInfo> out;
  for (size_t i = 0; i < images.size(); ++i)
    for (size_t j = i + 1; j < images.size(); ++j) {
      const ImageInfo &a = images[i], &b = images[j];
      if (!a.camera || !b.camera) continue;
      PairInfo p{i, j, core::kNaN, core::kNaN, (a.h_centre + b.h_centre) / 2, core::kNaN, false};
      const std::optional<pairs::Aoi> overlap =
          pairs::FootprintOverlap({*a.camera, *b.camera}, {Box(a), Box(b)}, p.h);
      if (overlap) {
        const Eigen::Vector2d c = overlap->Centre();
        p.lon = c.x(), p.lat = c.y();
        p.angle_deg = core::IntersectionAngleDeg(*a.camera, *b.camera, p.lon, p.lat, p.h);
        p.inside_both = Box(a).Contains(a.camera->Project(p.lon, p.lat, p.h)) &&
                        Box(b).Contains(b.camera->Project(p.lon, p.lat, p.h));
      }
      out.push_back(p);
    }
  return out;
}

json Nullable(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

json ToJson(const std::vector<ImageInfo>& images, const std::vector<PairInfo>& pairs) {
  json out;
  out["images"] = json::array();
  for (const ImageInfo& im : images) {
    json j;
    j["path"] = im.path;
    j["width"] = im.width > 0 ? json(im.width) : json(nullptr);
    j["height"] = im.height > 0 ? json(im.height) : json(nullptr);
    j["size_from"] = im.size_from.empty() ? json(nullptr) : json(im.size_from);
    j["bands"] = im.bands ? json(*im.bands) : json(nullptr);
    j["data_type"] = im.data_type.empty() ? json(nullptr) : json(im.data_type);
    j["bits_per_sample"] = im.bits ? json(*im.bits) : json(nullptr);
    if (!im.rpc) {
      j["rpc"] = nullptr;
      j["rpc_error"] = im.rpc_error;
      out["images"].push_back(j);
      continue;
    }
    const core::RpcCoefficients& c = im.rpc->coefficients;
    json rpc;
    rpc["source"] = im.rpc->source;
    rpc["file"] = im.rpc->file;
    rpc["height_range_m"] = {im.h_min, im.h_max};
    if (std::isfinite(c.min_lon))
      rpc["validity_lonlat"] = {{"min_lon", c.min_lon},
                                {"min_lat", c.min_lat},
                                {"max_lon", c.max_lon},
                                {"max_lat", c.max_lat}};
    else
      rpc["validity_lonlat"] = nullptr;
    rpc["err_bias_m"] = Nullable(c.err_bias);
    rpc["err_rand_m"] = Nullable(c.err_rand);
    j["rpc"] = rpc;
    json fp;
    fp["image_box"] = {im.col0, im.row0, im.col1, im.row1};
    fp["heights_m"] = {im.h_min, im.h_max};
    for (const auto& [key, h] :
         {std::pair{"at_min_height", im.h_min}, {"at_max_height", im.h_max}}) {
      json ring = json::array();
      for (const auto& p : Footprint(im, h))
        ring.push_back(p ? json::array({p->x(), p->y()}) : json(nullptr));
      fp[key] = ring;
    }
    j["footprint"] = fp;
    if (im.centre_lonlat) {
      const double lon = im.centre_lonlat->x(), lat = im.centre_lonlat->y();
      j["centre"] = {{"col", (im.col0 + im.col1) / 2},
                     {"row", (im.row0 + im.row1) / 2},
                     {"lon", lon},
                     {"lat", lat},
                     {"h", im.h_centre}};
      const pairs::LookAngles look = pairs::LookAt(*im.camera, lon, lat, im.h_centre);
      j["satellite"] = {{"azimuth_deg", look.azimuth_deg},
                        {"elevation_deg", look.elevation_deg},
                        {"incidence_deg", look.incidence_deg}};
      j["gsd_m"] = {{"col", look.gsd_m.x()}, {"row", look.gsd_m.y()}};
    } else {
      j["centre"] = j["satellite"] = j["gsd_m"] = nullptr;
    }
    out["images"].push_back(j);
  }
  out["pairs"] = json::array();
  for (const PairInfo& p : pairs)
    out["pairs"].push_back({{"a", p.a},
                            {"b", p.b},
                            {"intersection_angle_deg", Nullable(p.angle_deg)},
                            {"base_to_height", Nullable(pairs::BaseToHeight(p.angle_deg))},
                            {"at", {{"lon", p.lon}, {"lat", p.lat}, {"h", p.h}}},
                            {"inside_both", p.inside_both}});
  return out;
}

std::string LonLat(const std::optional<Eigen::Vector2d>& p) {
  if (!p) return "(not invertible)";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.9f %.9f", p->x(), p->y());
  return buf;
}

void PrintText(const std::vector<ImageInfo>& images, const std::vector<PairInfo>& pairs) {
  for (size_t i = 0; i < images.size(); ++i) {
    const ImageInfo& im = images[i];
    std::printf("[%zu] %s\n", i, im.path.c_str());
    if (im.size_from == "image")
      std::printf("  size:       %lld x %lld pixels, %d band(s), %s, %d bits per sample\n",
                  static_cast<long long>(im.width), static_cast<long long>(im.height), *im.bands,
                  im.data_type.c_str(), *im.bits);
    else if (im.width > 0)
      std::printf("  size:       %lld x %lld pixels (stated by the RPC file; no image read)\n",
                  static_cast<long long>(im.width), static_cast<long long>(im.height));
    else
      std::printf(
          "  size:       unknown (RPC file alone); footprint of the RPC normalisation box\n");
    if (!im.rpc) {
      std::printf("  RPC:        none (%s)\n", im.rpc_error.c_str());
      continue;
    }
    const core::RpcCoefficients& c = im.rpc->coefficients;
    std::printf("  RPC:        %s (%s)\n", im.rpc->source.c_str(), im.rpc->file.c_str());
    std::printf("  validity:   height %.1f .. %.1f m", im.h_min, im.h_max);
    if (std::isfinite(c.min_lon))
      std::printf("; lon %.6f .. %.6f, lat %.6f .. %.6f\n", c.min_lon, c.max_lon, c.min_lat,
                  c.max_lat);
    else
      std::printf(
          "; no lon/lat rectangle given (RPC centre %.6f %.6f, half-extent %.6f %.6f deg)\n",
          c.lon_off, c.lat_off, std::abs(c.lon_scale), std::abs(c.lat_scale));
    for (double h : {im.h_min, im.h_max}) {
      std::printf("  footprint at h = %.1f m (lon lat; UL UR LR LL):\n", h);
      const auto ring = Footprint(im, h);
      for (int k = 0; k < 4; ++k) std::printf("    %s\n", LonLat(ring[k]).c_str());
    }
    if (!im.centre_lonlat) {
      std::printf("  centre:     the RPC does not invert at the image centre\n");
      continue;
    }
    const double lon = im.centre_lonlat->x(), lat = im.centre_lonlat->y();
    std::printf("  centre:     %s at h = %.1f m\n", LonLat(im.centre_lonlat).c_str(), im.h_centre);
    const pairs::LookAngles look = pairs::LookAt(*im.camera, lon, lat, im.h_centre);
    std::printf("  satellite:  azimuth %.3f deg, elevation %.3f deg (incidence %.3f deg)\n",
                look.azimuth_deg, look.elevation_deg, look.incidence_deg);
    std::printf("  GSD:        %.3f m per column, %.3f m per row (at the centre)\n", look.gsd_m.x(),
                look.gsd_m.y());
  }
  if (!pairs.empty()) {
    std::printf(
        "pairwise intersection angles (at the centre of the overlap of the two footprints):\n");
    for (const PairInfo& p : pairs)
      if (!std::isfinite(p.angle_deg))
        std::printf("  [%zu]-[%zu]  no overlap: the footprints do not intersect\n", p.a, p.b);
      else
        std::printf("  [%zu]-[%zu]  %.3f deg  (B/H %.3f)%s\n", p.a, p.b, p.angle_deg,
                    pairs::BaseToHeight(p.angle_deg),
                    p.inside_both ? "" : "  warning: the point is outside one of the images");
  }
}

}  // namespace

void RegisterInfoCommand(CLI::App& app, CommandContext& ctx) {
  struct Args {
    std::vector<std::string> inputs;
    bool json = false;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "info",
      "Describe images (or standalone RPC files): size, bit depth, RPC source and validity, ground "
      "footprint at the RPC's min and max height, satellite azimuth/elevation at the scene "
      "centre, and for several inputs the pairwise intersection angles in degrees. Pixel "
      "convention: GDAL's, (0,0) = top-left corner of the first pixel.");
  sub->add_option("inputs", args->inputs,
                  "images (GeoTIFF/NITF/VRT/DIMAP... with an RPC) or RPC files (.RPB, _RPC.TXT, "
                  "DigitalGlobe .XML, DIMAP RPC_*.XML, OSSIM .geom, DFC2019 .json)")
      ->required();
  sub->add_flag("--json", args->json,
                "print one JSON object {images: [...], pairs: [...]} instead of text");
  SetRunner(sub, ctx, [args] {
    std::vector<ImageInfo> images;
    for (const std::string& p : args->inputs) images.push_back(Inspect(p));
    const std::vector<PairInfo> pairs = Pairs(images);
    if (args->json)
      std::printf("%s\n", ToJson(images, pairs).dump(2).c_str());
    else
      PrintText(images, pairs);
    return 0;
  });
}

}  // namespace sat2dsm::apps

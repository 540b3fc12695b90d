// RPC file formats. GDAL reads the image-borne ones; standalone sidecars are parsed here.
#include "core/rpc_io.h"

#include <cpl_conv.h>
#include <cpl_string.h>
#include <gdal.h>
#include <gdal_priv.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/gdal_io.h"

namespace sat2dsm::core {
namespace {

std::string Lower(std::string s) {
  for (char& ch : s) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return s;
}

bool ParseDouble(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str();
}

Result<std::array<double, 20>> ParseCoeffList(const std::string& text, const std::string& what) {
  std::array<double, 20> a{};
  std::istringstream is(text);
  for (int i = 0; i < 20; ++i) {
    std::string tok;
    if (!(is >> tok) || !ParseDouble(tok, a[i]))
      return Status::Failure(what + " has " + std::to_string(i) + " values, 20 are needed");
  }
  return a;
}

}  // namespace

Result<RpcCoefficients> RpcFromGdalMetadata(const std::map<std::string, std::string>& md,
                                            const std::string& source) {
  RpcCoefficients c;
  auto scalar = [&](const char* key, double& dst, bool required) -> Status {
    auto it = md.find(key);
    if (it == md.end()) {
      if (required) return Status::Failure(source + ": RPC " + key + " is missing");
      return Status::Ok();
    }
    if (!ParseDouble(it->second, dst))
      return Status::Failure(source + ": RPC " + key + " is not a number ('" + it->second + "')");
    return Status::Ok();
  };
  const std::pair<const char*, double*> required[] = {
      {"LINE_OFF", &c.line_off},     {"SAMP_OFF", &c.samp_off},     {"LAT_OFF", &c.lat_off},
      {"LONG_OFF", &c.lon_off},      {"HEIGHT_OFF", &c.height_off}, {"LINE_SCALE", &c.line_scale},
      {"SAMP_SCALE", &c.samp_scale}, {"LAT_SCALE", &c.lat_scale},   {"LONG_SCALE", &c.lon_scale},
      {"HEIGHT_SCALE", &c.height_scale}};
  for (const auto& [k, dst] : required) {
    Status s = scalar(k, *dst, true);
    if (!s.ok()) return s;
  }
  const std::pair<const char*, double*> optional[] = {
      {"MIN_LONG", &c.min_lon}, {"MIN_LAT", &c.min_lat},   {"MAX_LONG", &c.max_lon},
      {"MAX_LAT", &c.max_lat},  {"ERR_BIAS", &c.err_bias}, {"ERR_RAND", &c.err_rand}};
  for (const auto& [k, dst] : optional) {
    Status s = scalar(k, *dst, false);
    if (!s.ok()) return s;
  }
  const std::pair<const char*, std::array<double, 20>*> polys[] = {
      {"LINE_NUM_COEFF", &c.line_num},
      {"LINE_DEN_COEFF", &c.line_den},
      {"SAMP_NUM_COEFF", &c.samp_num},
      {"SAMP_DEN_COEFF", &c.samp_den}};
  for (const auto& [k, dst] : polys) {
    auto it = md.find(k);
    if (it == md.end()) return Status::Failure(source + ": RPC " + k + " is missing");
    Result<std::array<double, 20>> a = ParseCoeffList(it->second, source + ": RPC " + k);
    if (!a.ok()) return a.status();
    *dst = *a;
  }
  Status v = c.Validate(source);
  if (!v.ok()) return v;
  return c;
}

std::map<std::string, std::string> RpcToGdalMetadata(const RpcCoefficients& c) {
  std::map<std::string, std::string> md;
  auto num = [](double v) { return CPLSPrintf("%.18g", v); };
  md["LINE_OFF"] = num(c.line_off);
  md["SAMP_OFF"] = num(c.samp_off);
  md["LAT_OFF"] = num(c.lat_off);
  md["LONG_OFF"] = num(c.lon_off);
  md["HEIGHT_OFF"] = num(c.height_off);
  md["LINE_SCALE"] = num(c.line_scale);
  md["SAMP_SCALE"] = num(c.samp_scale);
  md["LAT_SCALE"] = num(c.lat_scale);
  md["LONG_SCALE"] = num(c.lon_scale);
  md["HEIGHT_SCALE"] = num(c.height_scale);
  auto list = [&](const std::array<double, 20>& a) {
    std::string s;
    for (double v : a) s += std::string(num(v)) + " ";
    return s;
  };
  md["LINE_NUM_COEFF"] = list(c.line_num);
  md["LINE_DEN_COEFF"] = list(c.line_den);
  md["SAMP_NUM_COEFF"] = list(c.samp_num);
  md["SAMP_DEN_COEFF"] = list(c.samp_den);
  if (std::isfinite(c.min_lon)) {
    md["MIN_LONG"] = num(c.min_lon);
    md["MIN_LAT"] = num(c.min_lat);
    md["MAX_LONG"] = num(c.max_lon);
    md["MAX_LAT"] = num(c.max_lat);
  }
  if (std::isfinite(c.err_bias)) md["ERR_BIAS"] = num(c.err_bias);
  if (std::isfinite(c.err_rand)) md["ERR_RAND"] = num(c.err_rand);
  return md;
}

Result<LoadedRpc> LoadRpc(const std::string& path) {
  Result<Dataset> ds = Dataset::Open(path);
  if (!ds.ok()) return ds.status();
  std::map<std::string, std::string> md = ds->metadata("RPC");
  if (md.empty())
    return Status::Failure(path + ": no RPC found (looked for GeoTIFF RPC tags, .RPB, _RPC.TXT, "
                           "NITF RPC00B and DIMAP metadata); give an image with an RPC");
  Result<RpcCoefficients> c = RpcFromGdalMetadata(md, path);
  if (!c.ok()) return c.status();
  LoadedRpc out;
  out.coefficients = *c;
  out.file = path;
  const std::string drv = GDALGetDriverShortName(ds->get()->GetDriver());
  out.source = drv == "NITF" ? "NITF RPC00B" : drv == "GTiff" ? "GeoTIFF RPC tags" : drv + " RPC metadata";
  char** files = ds->get()->GetFileList();
  for (int i = 0; files && files[i]; ++i) {
    const std::string f = Lower(files[i]);
    if (f.size() > 4 && f.substr(f.size() - 4) == ".rpb") out.source = ".RPB sidecar", out.file = files[i];
    if (f.size() > 8 && f.substr(f.size() - 8) == "_rpc.txt") out.source = "_RPC.TXT sidecar", out.file = files[i];
  }
  CSLDestroy(files);
  return out;
}

Result<RpcCamera> LoadRpcCamera(const std::string& path) {
  Result<LoadedRpc> r = LoadRpc(path);
  if (!r.ok()) return r.status();
  return RpcCamera(r->coefficients, path);
}

}  // namespace sat2dsm::core

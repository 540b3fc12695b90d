// RPC file formats. GDAL reads the image-borne ones and, through an in-memory dummy GeoTIFF that
// carries the sidecar under the name GDAL looks for, the standalone .RPB, _RPC.TXT, DigitalGlobe
// XML and Pleiades DIMAP v2 RPC XML files. OSSIM .geom, DIMAP v1 and DFC2019 JSON are parsed here.
#include "core/rpc_io.h"

#include <cpl_conv.h>
#include <cpl_minixml.h>
#include <cpl_string.h>
#include <cpl_vsi.h>
#include <gdal.h>
#include <gdal_priv.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

#include "core/file_io.h"
#include "core/gdal_io.h"
#include "core/log.h"

namespace sat2dsm::core {
namespace {

namespace fs = std::filesystem;

std::string Lower(std::string s) {
  for (char& ch : s) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return s;
}

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Parses the leading number of `s` (vendors append units: "+005124.00 pixels").
bool ParseDouble(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str();
}

// An image size (pixels) a file states: a whole number in [1, 2^31); anything else (negative,
// fractional, NaN, 1e300: the cast of which is undefined) is taken as not stated (0).
int64_t ImageSizePx(double v) {
  if (!(v >= 1 && v < 2147483648.0) || v != std::floor(v)) return 0;
  return static_cast<int64_t>(v);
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

Result<std::string> ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status::Failure(path + ": cannot read the file (check the path and permissions)");
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// A uniquely named /vsimem/ folder, removed with everything in it at destruction.
class MemDir {
 public:
  MemDir() {
    static std::atomic<uint64_t> counter{0};
    path_ = "/vsimem/sat2dsm_rpc_" + std::to_string(counter.fetch_add(1)) + "_" +
            std::to_string(reinterpret_cast<uintptr_t>(this));
    VSIMkdir(path_.c_str(), 0755);
  }
  ~MemDir() { VSIRmdirRecursive(path_.c_str()); }
  MemDir(const MemDir&) = delete;
  MemDir& operator=(const MemDir&) = delete;
  std::string operator/(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

Status WriteMemFile(const std::string& path, const std::string& bytes) {
  VSILFILE* f = VSIFOpenL(path.c_str(), "wb");
  if (!f) return Status::Failure("internal: cannot create " + path);
  const size_t n = VSIFWriteL(bytes.data(), 1, bytes.size(), f);
  VSIFCloseL(f);
  if (n != bytes.size()) return Status::Failure("internal: short write to " + path);
  return Status::Ok();
}

Result<std::string> ReadMemFile(const std::string& path) {
  vsi_l_offset size = 0;
  GByte* buf = VSIGetMemFileBuffer(path.c_str(), &size, FALSE);
  if (!buf) return Status::Failure("internal: GDAL did not write " + path);
  return std::string(reinterpret_cast<const char*>(buf), static_cast<size_t>(size));
}

// A 1x1 GeoTIFF GDAL will look beside for sidecars.
Status CreateDummyTiff(const std::string& path, char** options = nullptr,
                       const std::map<std::string, std::string>* rpc = nullptr) {
  InitGdal();
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  if (!drv) return Status::Failure("internal: GDAL has no GTiff driver");
  GDALDataset* ds = drv->Create(path.c_str(), 1, 1, 1, GDT_Byte, options);
  if (!ds) return Status::Failure("internal: cannot create " + path + ": " + CPLGetLastErrorMsg());
  if (rpc) {
    char** md = nullptr;
    for (const auto& [k, v] : *rpc) md = CSLSetNameValue(md, k.c_str(), v.c_str());
    ds->SetMetadata(md, "RPC");
    CSLDestroy(md);
  }
  GDALClose(ds);
  return Status::Ok();
}

// Reports the first required key absent from a sidecar text, so the error can name it.
Status CheckKeysPresent(const std::string& text, const std::string& path, const std::string& kind,
                        const std::vector<std::string>& keys, const std::string& sep) {
  const std::string low = Lower(text);
  for (const std::string& k : keys) {
    // The separator after the key keeps LINE_NUM_COEFF_1 from matching LINE_NUM_COEFF_10.
    if (low.find(Lower(k) + sep) == std::string::npos)
      return Status::Failure(path + ": " + kind + " RPC file has no " + k +
                             " (the RPC is incomplete)");
  }
  return Status::Ok();
}

std::vector<std::string> RpcTxtKeys() {
  std::vector<std::string> keys = {"LINE_OFF",   "SAMP_OFF",    "LAT_OFF",    "LONG_OFF",
                                   "HEIGHT_OFF", "LINE_SCALE",  "SAMP_SCALE", "LAT_SCALE",
                                   "LONG_SCALE", "HEIGHT_SCALE"};
  for (const char* p : {"LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF"})
    for (int i = 1; i <= 20; ++i) keys.push_back(std::string(p) + "_" + std::to_string(i));
  return keys;
}

std::vector<std::string> RpbKeys() {
  return {"lineOffset",  "sampOffset",  "latOffset",   "longOffset", "heightOffset",
          "lineScale",   "sampScale",   "latScale",    "longScale",  "heightScale",
          "lineNumCoef", "lineDenCoef", "sampNumCoef", "sampDenCoef"};
}

// Lets GDAL parse a standalone sidecar: it is copied into a /vsimem/ folder as `sidecar_name`
// beside a dummy GeoTIFF `dummy_name`, and the dummy's RPC domain is read.
Result<LoadedRpc> LoadSidecarThroughGdal(const std::string& path, const std::string& text,
                                         const std::string& dummy_name,
                                         const std::string& sidecar_name,
                                         const std::string& source) {
  MemDir dir;
  Status s = WriteMemFile(dir / sidecar_name, text);
  if (!s.ok()) return s;
  s = CreateDummyTiff(dir / dummy_name);
  if (!s.ok()) return s;
  std::map<std::string, std::string> md;
  {
    Result<Dataset> ds = Dataset::Open(dir / dummy_name);
    if (!ds.ok())
      return Status::Failure("internal: cannot reopen the in-memory dummy for " + path + ": " +
                             ds.message());
    md = ds->metadata("RPC");
  }
  if (md.empty())
    return Status::Failure(path + ": GDAL found no complete RPC in this " + source +
                           " (a required coefficient is missing or unreadable)");
  Result<RpcCoefficients> c = RpcFromGdalMetadata(md, path);
  if (!c.ok()) return c.status();
  LoadedRpc out;
  out.coefficients = *c;
  out.source = source;
  out.file = path;
  return out;
}

// ---- XML helpers (CPL minixml) ----

struct XmlTree {
  explicit XmlTree(CPLXMLNode* n) : root(n) {}
  ~XmlTree() {
    if (root) CPLDestroyXMLNode(root);
  }
  XmlTree(const XmlTree&) = delete;
  XmlTree& operator=(const XmlTree&) = delete;
  // The document element (skipping <?xml ...?> and comments).
  CPLXMLNode* Document() const {
    for (CPLXMLNode* n = root; n; n = n->psNext)
      if (n->eType == CXT_Element && n->pszValue[0] != '?') return n;
    return nullptr;
  }
  CPLXMLNode* root;
};

bool XmlNumber(const CPLXMLNode* node, const char* path, double& out) {
  const char* v = CPLGetXMLValue(node, path, nullptr);
  return v && ParseDouble(v, out);
}

// Pleiades/SPOT DIMAP v2 `RPC_*.XML`: GDAL's Pleiades reader parses it when it sits beside an
// image named IMG_<stem>_R1C1.*, and converts the 1-based image offsets. The validity rectangle
// and image size are read here.
Result<LoadedRpc> LoadDimapV2Rpc(const std::string& path, const std::string& text,
                                 const CPLXMLNode* doc) {
  // DIMAP v3 (Pleiades Neo) uses other tags and a half-pixel-based image convention; refuse it
  // rather than risk a silent 0.5 px error.
  const char* version = CPLGetXMLValue(doc, "Metadata_Identification.METADATA_FORMAT.version", "2");
  if (CPLAtof(version) >= 3)
    return Status::Failure(path + ": DIMAP v" + version +
                           " RPC XML is not supported (only DIMAP v2, e.g. Pleiades 1A/1B, SPOT "
                           "6/7); convert it to .RPB or give the image with its RPC");
  std::string stem = fs::path(path).stem().string();
  if (Lower(stem).rfind("rpc_", 0) == 0) stem = stem.substr(4);
  if (stem.empty()) stem = "image";
  Result<LoadedRpc> r = LoadSidecarThroughGdal(path, text, "IMG_" + stem + "_R1C1.tif",
                                               "RPC_" + stem + ".XML", "DIMAP v2 RPC XML");
  if (!r.ok()) return r;
  const CPLXMLNode* v = CPLGetXMLNode(doc, "Rational_Function_Model.Global_RFM.RFM_Validity");
  if (!v)
    return Status::Failure(path +
                           ": DIMAP RPC XML has no Rational_Function_Model."
                           "Global_RFM.RFM_Validity (offsets and scales)");
  double xml_line_off = kNaN, xml_samp_off = kNaN;
  XmlNumber(v, "LINE_OFF", xml_line_off);
  XmlNumber(v, "SAMP_OFF", xml_samp_off);
  RpcCoefficients& c = r->coefficients;
  // DIMAP image coordinates are 1-based (centre of the first pixel = 1). GDAL 3.x converts; an
  // older GDAL that returns the file's value unchanged is corrected here.
  if (c.line_off == xml_line_off && c.samp_off == xml_samp_off) {
    c.line_off -= 1;
    c.samp_off -= 1;
  }
  if (std::abs(c.line_off - (xml_line_off - 1)) > 1e-9 ||
      std::abs(c.samp_off - (xml_samp_off - 1)) > 1e-9)
    return Status::Failure(path +
                           ": GDAL's LINE_OFF/SAMP_OFF do not match the XML's minus 1; "
                           "cannot tell the pixel convention");
  double lon0, lat0, lon1, lat1;
  const CPLXMLNode* dom = CPLGetXMLNode(v, "Inverse_Model_Validity_Domain");
  if (dom && XmlNumber(dom, "FIRST_LON", lon0) && XmlNumber(dom, "FIRST_LAT", lat0) &&
      XmlNumber(dom, "LAST_LON", lon1) && XmlNumber(dom, "LAST_LAT", lat1)) {
    // Some SPOT6 files swap the lon/lat labels of the rectangle; a rectangle that does not contain
    // the RPC's own centre is not trusted.
    const bool contains = std::min(lon0, lon1) <= c.lon_off && c.lon_off <= std::max(lon0, lon1) &&
                          std::min(lat0, lat1) <= c.lat_off && c.lat_off <= std::max(lat0, lat1);
    if (contains) {
      c.min_lon = std::min(lon0, lon1), c.max_lon = std::max(lon0, lon1);
      c.min_lat = std::min(lat0, lat1), c.max_lat = std::max(lat0, lat1);
    } else {
      LogWarn("rpc",
              "{}: validity rectangle lon [{}, {}] lat [{}, {}] does not contain the RPC "
              "centre ({}, {}); ignored",
              path, lon0, lon1, lat0, lat1, c.lon_off, c.lat_off);
    }
  }
  double r0, c0, r1, c1;
  const CPLXMLNode* img = CPLGetXMLNode(v, "Direct_Model_Validity_Domain");
  if (img && XmlNumber(img, "FIRST_ROW", r0) && XmlNumber(img, "FIRST_COL", c0) &&
      XmlNumber(img, "LAST_ROW", r1) && XmlNumber(img, "LAST_COL", c1) && r0 == 1 && c0 == 1) {
    r->width = ImageSizePx(c1);
    r->height = ImageSizePx(r1);
  }
  return r;
}

// Pleiades DIMAP v1 product (<PHR_Dimap_Document>): 40-value F_COL / F_ROW lists (numerator then
// denominator) and A (scale) / B (offset) pairs; image offsets 1-based.
Result<LoadedRpc> LoadDimapV1(const std::string& path, const CPLXMLNode* doc) {
  const CPLXMLNode* rfm = CPLGetXMLNode(doc, "Geoposition.Rational_Sensor_Model.Global_RFM");
  if (!rfm)
    return Status::Failure(path +
                           ": DIMAP v1 document without Geoposition.Rational_Sensor_Model."
                           "Global_RFM: no RPC in it");
  RpcCoefficients c;
  auto list40 = [&](const char* key, std::array<double, 20>& num,
                    std::array<double, 20>& den) -> Status {
    const char* v = CPLGetXMLValue(rfm, (std::string("Inverse_Model.") + key).c_str(), nullptr);
    if (!v) return Status::Failure(path + ": DIMAP v1 RPC Inverse_Model." + key + " is missing");
    std::istringstream is(v);
    std::vector<double> vals;
    std::string tok;
    double d;
    while (is >> tok) {
      if (!ParseDouble(tok, d))
        return Status::Failure(path + ": DIMAP v1 RPC " + key + " has a non-number '" + tok + "'");
      vals.push_back(d);
    }
    if (vals.size() != 40)
      return Status::Failure(path + ": DIMAP v1 RPC " + key + " has " +
                             std::to_string(vals.size()) + " values, 40 are needed");
    std::copy(vals.begin(), vals.begin() + 20, num.begin());
    std::copy(vals.begin() + 20, vals.end(), den.begin());
    return Status::Ok();
  };
  Status s = list40("F_COL", c.samp_num, c.samp_den);
  if (!s.ok()) return s;
  s = list40("F_ROW", c.line_num, c.line_den);
  if (!s.ok()) return s;
  const std::tuple<const char*, double*, double*> ab[] = {{"Lon", &c.lon_scale, &c.lon_off},
                                                          {"Lat", &c.lat_scale, &c.lat_off},
                                                          {"Alt", &c.height_scale, &c.height_off},
                                                          {"Col", &c.samp_scale, &c.samp_off},
                                                          {"Row", &c.line_scale, &c.line_off}};
  for (const auto& [name, scale, off] : ab) {
    const std::string base = std::string("RFM_Validity.") + name;
    if (!XmlNumber(rfm, (base + ".A").c_str(), *scale) ||
        !XmlNumber(rfm, (base + ".B").c_str(), *off))
      return Status::Failure(path + ": DIMAP v1 RPC " + base + ".A/.B (scale/offset) is missing");
  }
  c.samp_off -= 1;  // 1-based -> RPC00B (centre of first pixel = 0)
  c.line_off -= 1;
  double lon0, lat0, lon1, lat1;
  if (XmlNumber(rfm, "RFM_Validity.Inverse_Model_Validity_Domain.FIRST_LON", lon0) &&
      XmlNumber(rfm, "RFM_Validity.Inverse_Model_Validity_Domain.FIRST_LAT", lat0) &&
      XmlNumber(rfm, "RFM_Validity.Inverse_Model_Validity_Domain.LAST_LON", lon1) &&
      XmlNumber(rfm, "RFM_Validity.Inverse_Model_Validity_Domain.LAST_LAT", lat1)) {
    c.min_lon = std::min(lon0, lon1), c.max_lon = std::max(lon0, lon1);
    c.min_lat = std::min(lat0, lat1), c.max_lat = std::max(lat0, lat1);
  }
  s = c.Validate(path);
  if (!s.ok()) return s;
  LoadedRpc out;
  out.coefficients = c;
  out.source = "DIMAP v1 XML";
  out.file = path;
  double r1, c1;
  if (XmlNumber(rfm, "RFM_Validity.Direct_Model_Validity_Domain.LAST_ROW", r1) &&
      XmlNumber(rfm, "RFM_Validity.Direct_Model_Validity_Domain.LAST_COL", c1)) {
    out.width = ImageSizePx(c1);
    out.height = ImageSizePx(r1);
  }
  return out;
}

// `open_product`: a DIMAP v2 product document is opened by GDAL from `path` with its images
// (LoadRpc); ParseRpcText reads no file and refuses it.
Result<LoadedRpc> LoadXml(const std::string& path, const std::string& text, bool open_product) {
  XmlTree tree(CPLParseXMLString(text.c_str()));
  const CPLXMLNode* doc = tree.Document();
  if (!doc)
    return Status::Failure(path + ": not a well-formed XML file (" +
                           std::string(CPLGetLastErrorMsg()) + ")");
  const std::string root = doc->pszValue;
  if (root == "Dimap_Document") {
    if (CPLGetXMLNode(doc, "Rational_Function_Model")) return LoadDimapV2Rpc(path, text, doc);
    // A DIMAP v2 product (DIM_*.XML): GDAL's DIMAP driver opens it with its images.
    if (!open_product)
      return Status::Failure(path +
                             ": DIMAP product document without Rational_Function_Model: its RPC "
                             "is read with the product's images; give the file (LoadRpc)");
    Result<Dataset> ds = Dataset::Open(path);
    if (!ds.ok())
      return Status::Failure(path +
                             ": DIMAP document without Rational_Function_Model, and GDAL "
                             "cannot open it as a product (" +
                             ds.message() + "); give the RPC_*.XML file or the image");
    std::map<std::string, std::string> md = ds->metadata("RPC");
    if (md.empty()) return Status::Failure(path + ": DIMAP product without an RPC");
    Result<RpcCoefficients> c = RpcFromGdalMetadata(md, path);
    if (!c.ok()) return c.status();
    LoadedRpc out;
    out.coefficients = *c;
    out.source = "DIMAP product";
    out.file = path;
    out.width = ds->width();
    out.height = ds->height();
    return out;
  }
  if (root == "PHR_Dimap_Document") return LoadDimapV1(path, doc);
  if (root == "isd") {
    if (!CPLGetXMLNode(doc, "RPB.IMAGE"))
      return Status::Failure(path +
                             ": DigitalGlobe XML without an RPB.IMAGE section: no RPC in it");
    Result<LoadedRpc> r =
        LoadSidecarThroughGdal(path, text, "image.tif", "image.XML", "DigitalGlobe XML");
    if (!r.ok()) return r;
    double w, h;
    if (XmlNumber(doc, "IMD.NUMCOLUMNS", w) && XmlNumber(doc, "IMD.NUMROWS", h)) {
      r->width = ImageSizePx(w);
      r->height = ImageSizePx(h);
    }
    return r;
  }
  std::string hint;
  if (root == "VRTDataset")
    hint = "; it is a GDAL VRT: give it a .vrt extension to read it as an image";
  return Status::Failure(path + ": unsupported RPC XML format (root element <" + root +
                         ">); supported XML: DIMAP v2 RPC_*.XML <Dimap_Document>, DIMAP v1 "
                         "<PHR_Dimap_Document>, DigitalGlobe <isd>" +
                         hint);
}

// OSSIM keyword list (.geom), e.g. written by OTB: "key:  value" lines, 0-based pixel centres
// like RPC00B. polynomial_format A is reordered to B.
Result<LoadedRpc> LoadOssimGeom(const std::string& path, const std::string& text) {
  std::map<std::string, std::string> kv;
  std::istringstream is(text);
  std::string line;
  while (std::getline(is, line)) {
    const size_t colon = line.find(':');
    if (colon == std::string::npos) continue;
    std::string key = line.substr(0, colon), value = line.substr(colon + 1);
    auto trim = [](std::string& s) {
      const size_t a = s.find_first_not_of(" \t\r"), b = s.find_last_not_of(" \t\r");
      s = a == std::string::npos ? "" : s.substr(a, b - a + 1);
    };
    trim(key);
    trim(value);
    kv[Lower(key)] = value;
  }
  auto num = [&](const std::string& key, double& dst) -> Status {
    auto it = kv.find(key);
    if (it == kv.end()) return Status::Failure(path + ": OSSIM .geom has no '" + key + "'");
    if (!ParseDouble(it->second, dst))
      return Status::Failure(path + ": OSSIM .geom '" + key + "' is not a number ('" + it->second +
                             "')");
    return Status::Ok();
  };
  const std::string format = kv.count("polynomial_format") ? kv["polynomial_format"] : "B";
  if (format != "A" && format != "B")
    return Status::Failure(path + ": OSSIM .geom polynomial_format '" + format +
                           "' is not RPC00A or RPC00B");
  RpcCoefficients c;
  const std::pair<const char*, double*> scalars[] = {
      {"line_off", &c.line_off},     {"samp_off", &c.samp_off},
      {"lat_off", &c.lat_off},       {"long_off", &c.lon_off},
      {"height_off", &c.height_off}, {"line_scale", &c.line_scale},
      {"samp_scale", &c.samp_scale}, {"lat_scale", &c.lat_scale},
      {"long_scale", &c.lon_scale},  {"height_scale", &c.height_scale}};
  for (const auto& [k, dst] : scalars) {
    Status s = num(k, *dst);
    if (!s.ok()) return s;
  }
  const std::pair<const char*, std::array<double, 20>*> polys[] = {{"line_num_coeff", &c.line_num},
                                                                   {"line_den_coeff", &c.line_den},
                                                                   {"samp_num_coeff", &c.samp_num},
                                                                   {"samp_den_coeff", &c.samp_den}};
  for (const auto& [prefix, arr] : polys) {
    for (int i = 0; i < 20; ++i) {
      Status s = num(fmt::format("{}_{:02d}", prefix, i), (*arr)[i]);
      if (!s.ok()) return s;
    }
    if (format == "A") {
      // RPC00A: 1 L P H LP LH PH LPH L2 P2 H2 ...; RPC00B moves LPH after H2.
      std::array<double, 20>& a = *arr;
      const double lph = a[7];
      a[7] = a[8], a[8] = a[9], a[9] = a[10], a[10] = lph;
    }
  }
  double v;
  if (num("bias_error", v).ok() && v > 0) c.err_bias = v;
  if (num("rand_error", v).ok() && v > 0) c.err_rand = v;
  Status s = c.Validate(path);
  if (!s.ok()) return s;
  LoadedRpc out;
  out.coefficients = c;
  out.source = "OSSIM .geom";
  out.file = path;
  double w, h;
  if (num("number_samples", w).ok() && num("number_lines", h).ok()) {
    out.width = ImageSizePx(w);
    out.height = ImageSizePx(h);
  }
  return out;
}

// DFC2019 / IARPA-style JSON with an "rpc" object (row_offset, col_num, ...), offsets as in the
// GeoTIFF RPC tags.
Result<LoadedRpc> LoadJson(const std::string& path, const std::string& text) {
  nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return Status::Failure(path + ": not valid JSON");
  if (!j.contains("rpc") || !j["rpc"].is_object())
    return Status::Failure(path + ": JSON without an \"rpc\" object: no RPC in it");
  const nlohmann::json& r = j["rpc"];
  RpcCoefficients c;
  const std::pair<const char*, double*> scalars[] = {
      {"row_offset", &c.line_off},   {"col_offset", &c.samp_off},   {"lat_offset", &c.lat_off},
      {"lon_offset", &c.lon_off},    {"alt_offset", &c.height_off}, {"row_scale", &c.line_scale},
      {"col_scale", &c.samp_scale},  {"lat_scale", &c.lat_scale},   {"lon_scale", &c.lon_scale},
      {"alt_scale", &c.height_scale}};
  for (const auto& [k, dst] : scalars) {
    if (!r.contains(k) || !r[k].is_number())
      return Status::Failure(path + ": JSON rpc." + k + " is missing or not a number");
    *dst = r[k].get<double>();
  }
  const std::pair<const char*, std::array<double, 20>*> polys[] = {{"row_num", &c.line_num},
                                                                   {"row_den", &c.line_den},
                                                                   {"col_num", &c.samp_num},
                                                                   {"col_den", &c.samp_den}};
  for (const auto& [k, arr] : polys) {
    if (!r.contains(k) || !r[k].is_array() || r[k].size() != 20)
      return Status::Failure(path + ": JSON rpc." + k + " must be an array of 20 numbers");
    for (int i = 0; i < 20; ++i) {
      if (!r[k][i].is_number())
        return Status::Failure(path + ": JSON rpc." + k + "[" + std::to_string(i) +
                               "] is not a number");
      (*arr)[i] = r[k][i].get<double>();
    }
  }
  Status s = c.Validate(path);
  if (!s.ok()) return s;
  LoadedRpc out;
  out.coefficients = c;
  out.source = "DFC2019 JSON";
  out.file = path;
  if (j.contains("width") && j["width"].is_number() && j.contains("height") &&
      j["height"].is_number()) {
    out.width = ImageSizePx(j["width"].get<double>());
    out.height = ImageSizePx(j["height"].get<double>());
  }
  return out;
}

Result<LoadedRpc> ParseText(RpcTextFormat format, const std::string& text, const std::string& path,
                            bool open_product) {
  switch (format) {
    case RpcTextFormat::kOssimGeom:
      return LoadOssimGeom(path, text);
    case RpcTextFormat::kJson:
      return LoadJson(path, text);
    case RpcTextFormat::kXml:
      return LoadXml(path, text, open_product);
    case RpcTextFormat::kRpb: {
      Status s = CheckKeysPresent(text, path, ".RPB", RpbKeys(), "");
      if (!s.ok()) return s;
      return LoadSidecarThroughGdal(path, text, "image.tif", "image.RPB", ".RPB file");
    }
    case RpcTextFormat::kRpcTxt:
      break;
  }
  // The _RPC.TXT "KEY: value" layout (IKONOS, SkySat, Planet).
  Status s = CheckKeysPresent(text, path, "_RPC.TXT", RpcTxtKeys(), ":");
  if (!s.ok()) return s;
  return LoadSidecarThroughGdal(path, text, "image.tif", "image_RPC.TXT", "_RPC.TXT file");
}

Result<LoadedRpc> LoadFromImage(const std::string& path) {
  Result<Dataset> ds = Dataset::Open(path);
  if (!ds.ok()) return ds.status();
  std::map<std::string, std::string> md = ds->metadata("RPC");
  if (md.empty())
    return Status::Failure(path +
                           ": no RPC found (looked for GeoTIFF RPC tags, .RPB, _RPC.TXT, "
                           "DigitalGlobe .XML and RPC_*.XML sidecars, NITF RPC00B and DIMAP "
                           "metadata); give an image with an RPC or its RPC file");
  Result<RpcCoefficients> c = RpcFromGdalMetadata(md, path);
  if (!c.ok()) return c.status();
  LoadedRpc out;
  out.coefficients = *c;
  out.file = path;
  out.width = ds->width();
  out.height = ds->height();
  const std::string drv = GDALGetDriverShortName(ds->get()->GetDriver());
  out.source = drv == "NITF"    ? "NITF RPC00B"
               : drv == "GTiff" ? "GeoTIFF RPC tags"
                                : drv + " RPC metadata";
  char** files = ds->get()->GetFileList();
  for (int i = 0; files && files[i]; ++i) {
    const std::string f = Lower(files[i]);
    const std::string name = Lower(fs::path(files[i]).filename().string());
    if (EndsWith(f, ".rpb")) out.source = ".RPB sidecar", out.file = files[i];
    if (EndsWith(f, "_rpc.txt")) out.source = "_RPC.TXT sidecar", out.file = files[i];
    if (name.rfind("rpc_", 0) == 0 && EndsWith(name, ".xml"))
      out.source = "DIMAP RPC XML sidecar", out.file = files[i];
  }
  CSLDestroy(files);
  return out;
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
      {"LINE_OFF", &c.line_off},     {"SAMP_OFF", &c.samp_off},
      {"LAT_OFF", &c.lat_off},       {"LONG_OFF", &c.lon_off},
      {"HEIGHT_OFF", &c.height_off}, {"LINE_SCALE", &c.line_scale},
      {"SAMP_SCALE", &c.samp_scale}, {"LAT_SCALE", &c.lat_scale},
      {"LONG_SCALE", &c.lon_scale},  {"HEIGHT_SCALE", &c.height_scale}};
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
  // GDAL fills an absent validity rectangle with -180/-90/180/90; that is no information.
  if (c.min_lon == -180 && c.max_lon == 180 && c.min_lat == -90 && c.max_lat == 90)
    c.min_lon = c.max_lon = c.min_lat = c.max_lat = kNaN;
  const std::pair<const char*, std::array<double, 20>*> polys[] = {{"LINE_NUM_COEFF", &c.line_num},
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
  auto num = [](double v) { return std::string(CPLSPrintf("%.18g", v)); };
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
    for (double v : a) s += num(v) + " ";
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

std::optional<RpcTextFormat> RpcTextFormatOf(const std::string& path) {
  const std::string low = Lower(fs::path(path).filename().string());
  if (EndsWith(low, ".rpb")) return RpcTextFormat::kRpb;
  if (EndsWith(low, ".txt")) return RpcTextFormat::kRpcTxt;
  if (EndsWith(low, ".geom")) return RpcTextFormat::kOssimGeom;
  if (EndsWith(low, ".json")) return RpcTextFormat::kJson;
  if (EndsWith(low, ".xml") && !EndsWith(low, ".aux.xml")) return RpcTextFormat::kXml;
  return std::nullopt;
}

Result<LoadedRpc> ParseRpcText(RpcTextFormat format, const std::string& text,
                               const std::string& name) {
  InitGdal();
  return ParseText(format, text, name, /*open_product=*/false);
}

Result<LoadedRpc> LoadRpc(const std::string& path) {
  InitGdal();
  std::error_code ec;
  const bool vsi = path.rfind("/vsi", 0) == 0;
  if (!vsi && !fs::exists(path, ec))
    return Status::Failure(path + ": no such file (check the path)");
  if (!vsi && fs::is_directory(path, ec))
    return Status::Failure(path + ": is a folder; give an image or an RPC file");
  const std::optional<RpcTextFormat> format = RpcTextFormatOf(path);
  if (!format || vsi) return LoadFromImage(path);
  Result<std::string> text = ReadText(path);
  if (!text.ok()) return text.status();
  return ParseText(*format, *text, path, /*open_product=*/true);
}

Result<RpcCamera> LoadRpcCamera(const std::string& path) {
  Result<LoadedRpc> r = LoadRpc(path);
  if (!r.ok()) return r.status();
  return RpcCamera(r->coefficients, path);
}

Result<RpcCamera> LoadRpcCamera(const std::string& image_path, const std::string& orientation_dir) {
  if (orientation_dir.empty()) return LoadRpcCamera(image_path);
  const std::filesystem::path dir(orientation_dir);
  if (!std::filesystem::is_directory(dir))
    return Status::Failure("--orientation " + orientation_dir +
                           ": not a folder (give the --out folder of 'sat2dsm orient')");
  const std::string rpb =
      (dir / (std::filesystem::path(image_path).stem().string() + ".RPB")).string();
  if (!std::filesystem::exists(rpb))
    return Status::Failure("--orientation " + orientation_dir + ": no corrected RPC " + rpb +
                           " for image " + image_path +
                           " (run 'sat2dsm orient' with this image and --out " + orientation_dir +
                           ", or drop --orientation)");
  Result<LoadedRpc> r = LoadRpc(rpb);
  if (!r.ok()) return r.status();
  return RpcCamera(r->coefficients, rpb);
}

namespace {

// Writes `c` through GDAL's GTiff sidecar writer (creation option `option`=YES) and copies the
// sidecar GDAL produced (`produced_name` in the /vsimem/ folder) to `path`.
Status WriteSidecarThroughGdal(const std::string& path, const RpcCoefficients& c,
                               const char* option, const std::string& produced_name,
                               const std::string& what) {
  Status v = c.Validate(path);
  if (!v.ok()) return v;
  MemDir dir;
  char** opts = CSLSetNameValue(nullptr, option, "YES");
  const std::map<std::string, std::string> md = RpcToGdalMetadata(c);
  Status s = CreateDummyTiff(dir / "image.tif", opts, &md);
  CSLDestroy(opts);
  if (!s.ok()) return s;
  Result<std::string> bytes = ReadMemFile(dir / produced_name);
  if (!bytes.ok())
    return Status::Failure(path + ": GDAL did not write the " + what + " (" + bytes.message() +
                           ")");
  return WriteFileAtomic(path, *bytes);
}

}  // namespace

Status WriteRpb(const std::string& path, const RpcCoefficients& c) {
  return WriteSidecarThroughGdal(path, c, "RPB", "image.RPB", ".RPB file");
}

Status WriteRpcTxt(const std::string& path, const RpcCoefficients& c) {
  return WriteSidecarThroughGdal(path, c, "RPCTXT", "image_RPC.TXT", "_RPC.TXT file");
}

}  // namespace sat2dsm::core

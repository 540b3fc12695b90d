// libFuzzer target for one RPC reader, chosen at compile time (tests/fuzz/CMakeLists.txt): the text
// formats through core::ParseRpcText, NITF through GDAL's NITF driver (RPC00B TRE) and
// core::RpcFromGdalMetadata, the path LoadRpc takes for a NITF image.
#include <gdal_priv.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <map>
#include <string>

#include "core/gdal_io.h"
#include "core/log.h"
#include "core/rpc.h"
#include "core/rpc_io.h"

namespace {

using sat2dsm::core::LoadedRpc;
using sat2dsm::core::Result;

// A parsed RPC must be one every stage can use: valid coefficients, a sane image size, and a
// camera that projects its own centre without throwing.
void CheckInvariants(const sat2dsm::core::RpcCoefficients& c, int64_t width, int64_t height) {
  if (!c.Validate("fuzz").ok()) std::abort();
  if (width < 0 || height < 0) std::abort();
  const sat2dsm::core::RpcCamera cam(c, "fuzz");
  (void)cam.Project(c.lon_off, c.lat_off, c.height_off);
}

#if defined(SAT2DSM_FUZZ_FORMAT_nitf)
void FuzzNitf(const std::string& bytes) {
  const std::string path = "/vsimem/fuzz_rpc_input.ntf";
  VSILFILE* f = VSIFileFromMemBuffer(
      path.c_str(), reinterpret_cast<GByte*>(const_cast<char*>(bytes.data())), bytes.size(),
      /*bTakeOwnership=*/FALSE);
  if (!f) return;
  VSIFCloseL(f);
  const char* const drivers[] = {"NITF", nullptr};
  auto* ds = static_cast<GDALDataset*>(
      GDALOpenEx(path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, drivers, nullptr, nullptr));
  if (ds) {
    std::map<std::string, std::string> md;
    if (char** list = ds->GetMetadata("RPC"))
      for (int i = 0; list[i]; ++i) {
        char* key = nullptr;
        const char* value = CPLParseNameValue(list[i], &key);
        if (key && value) md[key] = value;
        CPLFree(key);
      }
    const int64_t w = ds->GetRasterXSize(), h = ds->GetRasterYSize();
    GDALClose(ds);
    if (!md.empty()) {
      const auto c = sat2dsm::core::RpcFromGdalMetadata(md, "fuzz");
      if (c.ok()) CheckInvariants(*c, w, h);
    }
  }
  VSIUnlink(path.c_str());
}
#else
constexpr sat2dsm::core::RpcTextFormat kFormat =
#if defined(SAT2DSM_FUZZ_FORMAT_rpb)
    sat2dsm::core::RpcTextFormat::kRpb;
#elif defined(SAT2DSM_FUZZ_FORMAT_rpc_txt)
    sat2dsm::core::RpcTextFormat::kRpcTxt;
#elif defined(SAT2DSM_FUZZ_FORMAT_geom)
    sat2dsm::core::RpcTextFormat::kOssimGeom;
#elif defined(SAT2DSM_FUZZ_FORMAT_xml)
    sat2dsm::core::RpcTextFormat::kXml;
#elif defined(SAT2DSM_FUZZ_FORMAT_json)
    sat2dsm::core::RpcTextFormat::kJson;
#else
#error "define SAT2DSM_FUZZ_FORMAT_<rpb|rpc_txt|geom|xml|json|nitf>"
#endif
#endif

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  sat2dsm::core::InitGdal();
  sat2dsm::core::SetLogLevel(sat2dsm::core::LogLevel::kOff);  // no warning line per input
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
#if defined(SAT2DSM_FUZZ_FORMAT_nitf)
  FuzzNitf(bytes);
#else
  const Result<LoadedRpc> r = sat2dsm::core::ParseRpcText(kFormat, bytes, "fuzz-input");
  if (r.ok()) CheckInvariants(r->coefficients, r->width, r->height);
#endif
  return 0;
}

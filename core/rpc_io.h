// Reading and writing RPCs: through GDAL wherever GDAL finds them (images, and standalone sidecars
// placed beside an in-memory dummy image so GDAL's own readers parse them), plus by hand what GDAL
// does not read: OSSIM .geom keyword lists, Pleiades DIMAP v1 product XML and DFC2019 JSON.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>

#include "core/rpc.h"
#include "core/status.h"

namespace sat2dsm::core {

struct LoadedRpc {
  RpcCoefficients coefficients;
  std::string source;  // e.g. "GeoTIFF RPC tags", ".RPB sidecar", "NITF RPC00B", "OSSIM .geom"
  std::string file;    // the file the coefficients came from
  // Image size in pixels when the file states it (image, DigitalGlobe NUMCOLUMNS, DIMAP validity
  // domain, .geom number_samples, DFC2019 width); 0 when unknown.
  int64_t width = 0, height = 0;
};

// Loads the RPC of `path`, chosen by what the file is:
//  - an image GDAL opens (GeoTIFF RPC tags, .RPB / _RPC.TXT / DigitalGlobe .XML / Pleiades
//  RPC_*.XML
//    sidecars next to it, NITF RPC00B, DIMAP product, VRT): GDAL's RPC metadata;
//  - a standalone sidecar: `.RPB`, `*_RPC.TXT` or other `.txt` (IKONOS, SkySat, Planet),
//    DigitalGlobe `.XML` (root <isd>), Pleiades/SPOT DIMAP v2 `RPC_*.XML` (1-based offsets,
//    converted): parsed by GDAL through an in-memory dummy image;
//  - OSSIM `.geom`, Pleiades DIMAP v1 `<PHR_Dimap_Document>`, DFC2019 `.json`: parsed here.
// Errors name the file and say what is missing or unsupported.
Result<LoadedRpc> LoadRpc(const std::string& path);
// The text formats LoadRpc reads from a sidecar file, by the file's name: `.RPB`, `*_RPC.TXT` (or
// another `.txt`), OSSIM `.geom`, XML (DigitalGlobe <isd>, DIMAP v2 RPC_*.XML, DIMAP v1
// <PHR_Dimap_Document>) and DFC2019 `.json`.
enum class RpcTextFormat { kRpb, kRpcTxt, kOssimGeom, kXml, kJson };
// The format LoadRpc takes a sidecar named `path` for; nullopt for an image (or a .aux.xml).
std::optional<RpcTextFormat> RpcTextFormatOf(const std::string& path);
// Parses the bytes of an RPC file of `format`: the one parser behind LoadRpc's sidecars (and the
// fuzz targets, tests/fuzz/). Reads no file: `name` only labels the messages and LoadedRpc::file
// (GDAL's readers parse the text in a private /vsimem/ folder). A DIMAP v2 product document
// (DIM_*.XML without Rational_Function_Model) needs its image files: LoadRpc only.
Result<LoadedRpc> ParseRpcText(RpcTextFormat format, const std::string& text,
                               const std::string& name);
// Convenience: the camera built from LoadRpc.
Result<RpcCamera> LoadRpcCamera(const std::string& path);
// The RPC every stage after orientation uses for an image: `orientation_dir`/<image stem>.RPB
// (what `sat2dsm orient --out DIR` writes, the corrected RPC for the image's own pixel grid) when
// `orientation_dir` is not empty, else the image's own RPC. The error names the missing file.
Result<RpcCamera> LoadRpcCamera(const std::string& image_path, const std::string& orientation_dir);

// GDAL "RPC" metadata domain <-> coefficients (values as GDAL writes them: "%.18g").
Result<RpcCoefficients> RpcFromGdalMetadata(const std::map<std::string, std::string>& md,
                                            const std::string& source);
std::map<std::string, std::string> RpcToGdalMetadata(const RpcCoefficients& c);

// Write the coefficients as a DigitalGlobe .RPB or an _RPC.TXT file that GDAL reads as a sidecar
// (GDAL's own writers, so the layout is exactly what GDAL expects). The file appears complete or
// not at all. For GDAL to find it beside an image `x.tif`, name it `x.RPB` / `x_RPC.TXT`.
Status WriteRpb(const std::string& path, const RpcCoefficients& c);
Status WriteRpcTxt(const std::string& path, const RpcCoefficients& c);

}  // namespace sat2dsm::core

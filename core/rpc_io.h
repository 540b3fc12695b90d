// Reading and writing RPCs: through GDAL wherever GDAL finds them, plus the sidecars GDAL does not
// read on its own (OSSIM .geom keyword lists, Pleiades DIMAP v2 RPC_*.XML with 1-based offsets).
#pragma once

#include <map>
#include <string>

#include "core/rpc.h"
#include "core/status.h"

namespace sat2dsm::core {

struct LoadedRpc {
  RpcCoefficients coefficients;
  std::string source;  // e.g. "GeoTIFF RPC tags", ".RPB sidecar", "NITF RPC00B", "OSSIM .geom"
  std::string file;    // the file the coefficients came from
};

// Loads the RPC of `path`: an image (GeoTIFF tags, .RPB/_RPC.TXT sidecar, NITF RPC00B, DIMAP,
// VRT) or a standalone RPC file. Errors name the file and say what is missing.
Result<LoadedRpc> LoadRpc(const std::string& path);
// Convenience: the camera built from LoadRpc.
Result<RpcCamera> LoadRpcCamera(const std::string& path);

// GDAL "RPC" metadata domain <-> coefficients (values as GDAL writes them: "%.18g").
Result<RpcCoefficients> RpcFromGdalMetadata(const std::map<std::string, std::string>& md,
                                            const std::string& source);
std::map<std::string, std::string> RpcToGdalMetadata(const RpcCoefficients& c);

// Write the coefficients as a DigitalGlobe .RPB or an _RPC.TXT file that GDAL reads as a sidecar.
Status WriteRpb(const std::string& path, const RpcCoefficients& c);
Status WriteRpcTxt(const std::string& path, const RpcCoefficients& c);

}  // namespace sat2dsm::core

# core: value types, GDAL access, the RPC camera, status, logging.
add_library(sat2dsm_core
  config.cc
  file_io.cc
  gdal_io.cc
  log.cc
  rpc.cc
  rpc_fit.cc
  rpc_io.cc
)
target_include_directories(sat2dsm_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sat2dsm_core
  PUBLIC GDAL::GDAL Eigen3::Eigen fmt::fmt nlohmann_json::nlohmann_json
  PRIVATE yaml-cpp
)

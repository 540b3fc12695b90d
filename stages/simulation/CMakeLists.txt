# simulation: procedural multi-view satellite scenes with ground truth (issue 3).
add_library(sat2dsm_stage_simulation
  geometry.cc
  surface.cc
  simulate.cc
)
target_include_directories(sat2dsm_stage_simulation PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sat2dsm_stage_simulation
  PUBLIC sat2dsm_core
  PRIVATE TBB::tbb GDAL::GDAL nlohmann_json::nlohmann_json
)

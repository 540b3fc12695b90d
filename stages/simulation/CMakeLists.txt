# simulation: procedural multi-view satellite scenes with ground truth (issue 3).
add_library(sat2dsm_stage_simulation
  geometry.cc
  surface.cc
  simulate.cc
)
target_include_directories(sat2dsm_stage_simulation PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sat2dsm_stage_simulation
  PUBLIC sat2dsm_core
  # tiling/parallel.h: the TSan annotations of the tile pipeline.
  PRIVATE sat2dsm_tiling TBB::tbb GDAL::GDAL nlohmann_json::nlohmann_json
)

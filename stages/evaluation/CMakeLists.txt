# evaluation: align a DSM to a reference surface and measure its accuracy (library used by
# `sat2dsm eval`, the DSM pipeline's run report and `sat2dsm experiment`).
add_library(sat2dsm_stage_evaluation
  alignment.cc
  dem_grid.cc
  evaluate.cc
  metrics.cc
  render.cc
  robust_shift.cc
)
target_link_libraries(sat2dsm_stage_evaluation
  PUBLIC sat2dsm_core nlohmann_json::nlohmann_json Eigen3::Eigen
  PRIVATE GDAL::GDAL
)

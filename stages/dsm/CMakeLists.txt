# dsm: the per-pair DSM (rectification, SGM, triangulation, rasterisation) through the tiling engine.
add_library(sat2dsm_stage_dsm dsm.cc discontinuity.cc)
target_link_libraries(sat2dsm_stage_dsm
  PUBLIC sat2dsm_core sat2dsm_tiling sat2dsm_stage_epipolar sat2dsm_stage_sgm
         sat2dsm_stage_evaluation
  PRIVATE GDAL::GDAL opencv_imgproc)

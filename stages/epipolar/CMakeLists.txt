# epipolar: local affine rectification of RPC pairs per ground tile, pair plans (disparity range
# from the scene's heights), bicubic resampling as a tiled stage, triangulation back to the ground.
add_library(sat2dsm_stage_epipolar rectify.cc)
target_link_libraries(sat2dsm_stage_epipolar
  PUBLIC sat2dsm_core sat2dsm_tiling sat2dsm_stage_sgm
  PRIVATE opencv_features2d)

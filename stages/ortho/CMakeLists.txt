# ortho: orthorectification of an image onto a DEM grid through its RPC, via the tiling engine.
add_library(sat2dsm_stage_ortho ortho.cc)
target_link_libraries(sat2dsm_stage_ortho PUBLIC sat2dsm_core sat2dsm_tiling)

# fusion: the per-cell median and the adaptive (guided) median of several per-pair DSMs on one
# grid, through the tiling engine.
add_library(sat2dsm_stage_fusion fusion.cc adaptive_median.cc)
target_link_libraries(sat2dsm_stage_fusion PUBLIC sat2dsm_core sat2dsm_tiling)

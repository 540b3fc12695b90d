# pairs: view geometry at the AOI, candidate pairs, the heuristic and sample rankings, and the
# connected pair set for orientation (the seed's pair selection).
add_library(sat2dsm_stage_pairs pairs.cc)
target_link_libraries(sat2dsm_stage_pairs PUBLIC sat2dsm_core)

# multiview: `sat2dsm run`, the whole pipeline (plan, orientation, pair selection, registration,
# the per-tile graph of pair branches and the fusion node, the orthophoto, report.html; the
# seed's study).
add_library(sat2dsm_stage_multiview layer_fusion.cc run.cc experiment.cc)
target_link_libraries(sat2dsm_stage_multiview
  PUBLIC sat2dsm_core sat2dsm_tiling sat2dsm_stage_dsm sat2dsm_stage_fusion sat2dsm_stage_pairs
         sat2dsm_stage_orientation sat2dsm_stage_ortho sat2dsm_stage_evaluation
         sat2dsm_stage_report
)

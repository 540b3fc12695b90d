# report: the self-contained report.html of `run` and `experiment` (pictures as PNG data: URIs,
# plots as inline SVG).
add_library(sat2dsm_stage_report plots.cc preview.cc report.cc)
target_link_libraries(sat2dsm_stage_report
  PUBLIC sat2dsm_core sat2dsm_stage_evaluation nlohmann_json::nlohmann_json
  PRIVATE GDAL::GDAL
)

# apps: the single sat2dsm binary; one file per subcommand.
file(GLOB app_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_executable(sat2dsm ${app_sources})
target_link_libraries(sat2dsm PRIVATE sat2dsm_stages sat2dsm_tiling sat2dsm_core CLI11::CLI11)

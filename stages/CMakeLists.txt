# stages: one library per stage folder (stages/<name>/CMakeLists.txt defines sat2dsm_stage_<name>
# linking core and tiling); sat2dsm_stages collects them all for the apps.
add_library(sat2dsm_stages INTERFACE)
file(GLOB stage_dirs LIST_DIRECTORIES true CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*)
list(SORT stage_dirs)
foreach(dir ${stage_dirs})
  if(IS_DIRECTORY ${dir} AND EXISTS ${dir}/CMakeLists.txt)
    get_filename_component(stage ${dir} NAME)
    add_subdirectory(${stage})
    target_link_libraries(sat2dsm_stages INTERFACE sat2dsm_stage_${stage})
  endif()
endforeach()

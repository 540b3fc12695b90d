# tiling: tile grid with halos, footprint propagation, bounded block cache, flow graph, writers.
file(GLOB tiling_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
if(tiling_sources)
  add_library(sat2dsm_tiling ${tiling_sources})
  target_link_libraries(sat2dsm_tiling PUBLIC sat2dsm_core TBB::tbb PkgConfig::LZ4)
else()
  add_library(sat2dsm_tiling INTERFACE)
  target_link_libraries(sat2dsm_tiling INTERFACE sat2dsm_core TBB::tbb PkgConfig::LZ4)
endif()

# Benchmarks (not tests): one executable per bench_*.cc, Google Benchmark.
find_package(benchmark REQUIRED)
file(GLOB bench_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cc)
foreach(src ${bench_sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE sat2dsm_stages sat2dsm_tiling sat2dsm_core
                        benchmark::benchmark TBB::tbb)
  target_compile_definitions(${name} PRIVATE
    SAT2DSM_TEST_DATA_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data")
endforeach()

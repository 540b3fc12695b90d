# One GoogleTest executable per folder of *_test.cc files (tests/core -> test_core, tests/stages/sgm
# -> test_stages_sgm, ...), each test registered with CTest under one label by layer: `core`,
# `tiling`, `stages` (their tests run simulated scenes), `cli` (tests/apps, tests/integration: they
# run the sat2dsm binary). CI's ASan build runs `ctest -L '^(core|tiling)$'` (.ci/run).
find_package(GTest REQUIRED)
include(GoogleTest)

set(SAT2DSM_TEST_DATA_DEFAULT "${PROJECT_SOURCE_DIR}/../shared/data")
file(GLOB_RECURSE test_files CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
set(test_dirs "")
foreach(f ${test_files})
  get_filename_component(d ${f} DIRECTORY)
  list(APPEND test_dirs ${d})
endforeach()
list(REMOVE_DUPLICATES test_dirs)

foreach(d ${test_dirs})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${d})
  string(REPLACE "/" "_" name "test_${rel}")
  file(GLOB srcs CONFIGURE_DEPENDS ${d}/*.cc)
  add_executable(${name} ${srcs})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  # tests/stages/<stage>/ links only that stage (and the simulator), so one stage's tests build
  # without the others.
  set(libs sat2dsm_stages)
  if(rel MATCHES "^stages/([^/]+)")
    if(TARGET sat2dsm_stage_${CMAKE_MATCH_1})
      set(libs sat2dsm_stage_${CMAKE_MATCH_1})
      # The simulator is every stage's test bed (scenes with known truth).
      if(TARGET sat2dsm_stage_simulation)
        list(APPEND libs sat2dsm_stage_simulation)
      endif()
    endif()
  elseif(rel MATCHES "^(core|tiling)")
    set(libs sat2dsm_${CMAKE_MATCH_1})
  endif()
  target_link_libraries(${name} PRIVATE ${libs} sat2dsm_tiling sat2dsm_core
                        GTest::gtest GTest::gmock GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    SAT2DSM_TEST_DATA_DEFAULT="${SAT2DSM_TEST_DATA_DEFAULT}"
    SAT2DSM_BINARY="$<TARGET_FILE:sat2dsm>"
    SAT2DSM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  # Tests that run the CLI (tests/apps, tests/integration) need the binary built first.
  string(REGEX REPLACE "/.*" "" label ${rel})
  if(rel MATCHES "^(apps|integration)")
    add_dependencies(${name} sat2dsm)
    set(label cli)
  endif()
  # No TIMEOUT property: a test's TIMEOUT overrides ctest's --timeout, so the test presets'
  # `execution.timeout` (release 600 s, asan and tsan longer: their builds run several times
  # slower) is the one place that sets it.
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST PROPERTIES LABELS ${label}
                       WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
endforeach()

# libFuzzer targets (SAT2DSM_FUZZ=ON, clang only; .ci/fuzz.sh builds and runs them): fuzz_rpc_<format>
# for the text formats of core::ParseRpcText and for NITF RPC00B, fuzz_config for the YAML config
# loader (core::ConfigSchema).
# Seed corpora: corpus/<format>/ (small third-party files, see corpus/README.md); crashers once
# fixed go to regressions/<format>/, which tests/core/rpc_fuzz_regression_test.cc and
# tests/core/config_fuzz_test.cc also run.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "SAT2DSM_FUZZ needs clang's libFuzzer: configure with "
                      "-DCMAKE_CXX_COMPILER=clang++ (Debian: clang, libclang-rt-14-dev)")
endif()
foreach(format rpb rpc_txt geom xml json nitf)
  add_executable(fuzz_rpc_${format} fuzz_rpc.cc)
  target_compile_definitions(fuzz_rpc_${format} PRIVATE SAT2DSM_FUZZ_FORMAT_${format})
  target_link_libraries(fuzz_rpc_${format} PRIVATE sat2dsm_core)
  target_link_options(fuzz_rpc_${format} PRIVATE -fsanitize=fuzzer)
endforeach()
add_executable(fuzz_config fuzz_config.cc)
target_link_libraries(fuzz_config PRIVATE sat2dsm_core)
target_link_options(fuzz_config PRIVATE -fsanitize=fuzzer)

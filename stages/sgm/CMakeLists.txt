# sgm: coarse-to-fine semi-global matching of rectified pairs, plus the OpenCV StereoSGBM peer.
# OpenCV is public: tests and benchmarks of this stage build synthetic pairs with it.
add_library(sat2dsm_stage_sgm sgm.cc sgm_kernels.cc sgm_kernels_avx2.cc sgm_kernels_avx512.cc
                              opencv_sgbm.cc synthetic_pair.cc)
target_link_libraries(sat2dsm_stage_sgm
  PUBLIC sat2dsm_core TBB::tbb opencv_core opencv_imgproc opencv_calib3d
  # tiling::ParallelFor (tiling/parallel.h) for the tiles of MatchPair.
  PRIVATE sat2dsm_tiling)
target_include_directories(sat2dsm_stage_sgm SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
# Only the AVX2 / AVX-512 kernels get that code generation (run-time dispatch keeps other CPUs
# working). GCC 12 warns inside its own avx512fintrin.h (`__Y` of _mm512_undefined_*): silenced
# for that file only.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64|i.86")
  set_source_files_properties(sgm_kernels_avx2.cc PROPERTIES COMPILE_OPTIONS "-mavx2;-mpopcnt")
  set_source_files_properties(sgm_kernels_avx512.cc PROPERTIES COMPILE_OPTIONS
    "-mavx2;-mpopcnt;-mavx512f;-mavx512bw;-mavx512vl;-mavx512vpopcntdq;-Wno-maybe-uninitialized")
endif()
# GCC vectorises sgm.cc's left-right check loop only if it may convert integers to floats in
# every lane (with -ftrapping-math it keeps them behind the selects); no FP trap is ever
# enabled, so every value is unchanged.
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  set_source_files_properties(sgm.cc PROPERTIES COMPILE_OPTIONS "-fno-trapping-math")
endif()

# sgm: coarse-to-fine semi-global matching of rectified pairs, plus the OpenCV StereoSGBM peer.
# OpenCV is public: tests and benchmarks of this stage build synthetic pairs with it.
add_library(sat2dsm_stage_sgm sgm.cc sgm_kernels.cc opencv_sgbm.cc)
target_link_libraries(sat2dsm_stage_sgm
  PUBLIC sat2dsm_core sat2dsm_tiling TBB::tbb opencv_core opencv_imgproc opencv_calib3d)
target_include_directories(sat2dsm_stage_sgm SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})

# orientation: tie points between overlapping images and the RPC bias bundle adjustment (issue 7).
add_library(sat2dsm_stage_orientation
  epipolar.cc
  tie_points.cc
  bundle_adjustment.cc
  orientation.cc
  registration.cc
  truth_check.cc
)
target_link_libraries(sat2dsm_stage_orientation
  PUBLIC sat2dsm_core
  # tiling::ParallelFor (tiling/parallel.h) for the pairs, tiling::Progress for their progress.
  PRIVATE sat2dsm_tiling
  # Registration of a DSM to a reference reuses the evaluation's least-squares 3D shift.
  PRIVATE sat2dsm_stage_evaluation
  # OpenCV is public: TwoNearestL2 (tie_points.h) takes its matrices, and its test compares it
  # with OpenCV's brute-force matcher.
  PUBLIC opencv_core opencv_features2d
  PRIVATE ${OpenCV_LIBS} Ceres::ceres TBB::tbb GDAL::GDAL
)
target_include_directories(sat2dsm_stage_orientation SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})

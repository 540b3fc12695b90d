// A rectified pair with known disparity for the matcher's tests and benchmarks: smooth random
// texture, right image sampled at x + dR(x, y) so that right x = left x - d exactly.
#pragma once

#include "core/raster.h"

namespace sat2dsm::stages::sgm {

struct SyntheticPair {
  core::Raster<float> left, right;  // grey values 0..255
  core::Raster<float> truth;        // left-image disparity, pixels (sub-pixel exact)
  core::Raster<float> mask;         // 1 where the left pixel sees inside the right image
};

// Disparity field: base + amplitude * sin(2 pi x / 170) cos(2 pi y / 130) + 0.02 x (pixels), so
// it covers about [base - amplitude, base + amplitude + 0.02 w]. Deterministic for a seed.
SyntheticPair MakeSyntheticPair(int width, int height, unsigned seed, double base = 18.0,
                                double amplitude = 7.0);

}  // namespace sat2dsm::stages::sgm

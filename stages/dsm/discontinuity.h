// Clean-up of disparities at height discontinuities (building walls): the band that window-based
// matching fattens from the higher surface over the occluded strip beside it.
#pragma once

#include "core/raster.h"

namespace sat2dsm::stages::dsm {

// Foreground fattening into occlusions. Along an epipolar row, the ground just beside a wall on
// one side is seen by the left view only (occluded in the right one); the left-right check
// removes most of that strip, but a census window centred near its edge is dominated by the
// roof's texture, so the roof's disparity spreads up to the window radius over the occluded
// ground and survives the check: the roof grows toward its occluded side and the DSM moves
// that way. Along each row, wherever two valid disparities with at most `max_gap` invalid
// pixels between them differ by more than `step_px` pixels, the `band` valid pixels of the
// HIGHER surface next to the gap are removed (NaN). With `occluded_side_only` only the steps
// facing the right view's occlusions are cleaned: the high side on the right of the gap when
// larger disparities are higher surfaces (`higher_is_larger`; right x = left x - d), on the left
// otherwise. Pixels within `band + max_gap` of the raster's ends see only part of their row:
// give the raster that much context.
struct FatteningOptions {
  int band = 0;       // pixels removed on the high side; 0 disables the filter
  float step_px = 0;  // smallest disparity step that is a wall, pixels
  int max_gap = 0;    // longest run of invalid pixels between the two sides, pixels
  bool occluded_side_only = true;
  bool higher_is_larger = true;
};
void RemoveFatteningBand(core::Raster<float>& disparity, const FatteningOptions& options);

// Walls seen obliquely: a wall spans several left-image pixels whose disparities ramp from the
// ground's to the roof's; census windows there mix both surfaces, so those disparities are off
// by a pixel or more, and each such error slides its point along the left view's ray (too low:
// away from the satellite, into the roof's footprint; too high: over the ground in front),
// pulling the cells beside every wall visible in the left view toward intermediate heights.
// Removes (NaN) every disparity whose local slope, the larger of the central differences
// |d(x + r) - d(x - r)| / 2r along the row and the column, exceeds `max_slope_px` disparity
// pixels per pixel (a wall's slope; the ground's and roofs' are much smaller). A difference with
// an invalid end counts as 0. Pixels within `radius` of the raster's border see only part of
// their neighbourhood: give the raster that much context.
void RemoveSteepDisparities(core::Raster<float>& disparity, int radius, float max_slope_px);

// Ramps between surfaces: near a step of more than `step_px` pixels (the extremes of the valid
// disparities in the (2 radius + 1)^2 square around a pixel differ by more), a disparity farther
// than `tolerance_px` from both extremes is neither surface but the matcher's smear across the
// edge (or a wall): it is removed (NaN).
void RemoveRamps(core::Raster<float>& disparity, int radius, float step_px, float tolerance_px);

// Low-confidence disparities: those whose `confidence` (same window, SGM's peak ratio 0..1) is
// below `min_confidence` are removed (NaN); with `radius` > 0 only near a step, i.e. where the
// extremes of the valid disparities in the (2 radius + 1)^2 square around the pixel differ by
// more than `step_px` (walls, roof edges, occlusions: where a wrong disparity moves the DSM),
// keeping the flat areas complete. Pixels within `radius` of the raster's border see only part
// of their neighbourhood: give the raster that context.
void RemoveUnconfident(core::Raster<float>& disparity, const core::Raster<float>& confidence,
                       float min_confidence, int radius, float step_px);

// Edge-preserving clean-up: every valid disparity becomes the weighted median of the valid
// disparities in the (2 radius + 1)^2 square around it, a neighbour weighing
// exp(-(dI / sigma_grey)^2 / 2) by its grey-level difference dI to the centre in `guide` (the
// left epipolar image, covering the disparity window) and exp(-(r / radius)^2 / 2) by its
// distance r: disparity edges smeared by the census window snap back to the image edge (a roof's
// grey differs from the ground's beside it). Invalid pixels stay invalid. Pixels within `radius`
// of the raster's border see only part of their neighbourhood: give the raster that context.
void GuidedMedian(core::Raster<float>& disparity, const core::Raster<float>& guide, int radius,
                  float sigma_grey);

}  // namespace sat2dsm::stages::dsm

// The adaptive median fusion kernel of the seed paper (eqs. 2-3, Figure 2): per output cell, the
// median of every layer's heights over the cells of a window whose guide intensity is close to the
// centre's (a bilateral weight thresholded by gamma), so flat areas are smoothed and height steps
// that coincide with image edges stay sharp. Pure: no I/O, no state.
#pragma once

#include <cstddef>
#include <span>

#include "core/raster.h"
#include "core/status.h"
#include "tiling/stage.h"

namespace sat2dsm::stages::fusion {

struct AdaptiveMedianOptions {
  int radius = 3;  // window half side, cells (7 x 7)
  // Spatial sigma of eq. 2, cells. 4: with gamma 0.5 the spatial term alone admits a disc of
  // radius sigma_s sqrt(2 ln 2) = 4.7 cells, so where the guide is flat all 49 cells of the 7 x 7
  // window are used (the corners need sigma_s > 3.6) while the guide budget still shrinks towards
  // the rim (|dI| < 13.9 next to x0, < 6.1 at the corners, sigma_c 12). On the tiny scene it beat
  // 1.5 and 2.5 in NMAD at the same RMSE (tests/apps/fuse_cli_test.cc, bench/RESULTS.md).
  double sigma_s = 4;
  // Intensity sigma of eq. 2 (sigma_I), in units of the guide as given to the kernel (the fuse
  // stage maps the guide's robust range to 0..255 first).
  double sigma_c = 12;
  double gamma = 0.5;  // AW = {x : W(x) > gamma} (eq. 3; Figure 2 uses 0.5); >= 1: AW = {x0}
  int min_count = 1;   // a cell needs at least this many candidate heights
  // Height guard (not in the seed; 0 = off, eqs. 2-3 as written): where x0 itself has 2 or more
  // heights, AW's heights farther than this (metres) from the median of x0's own heights are
  // left out, so that a window whose guide cannot tell a roof from the ground beside it (shadow,
  // similar colour) does not carry the roof onto the ground cell. A cell with 0 or 1 height of
  // its own keeps the whole AW (there the window is what corrects a lone blunder), and so does
  // a cell where no height is that close to its median (two own heights far apart).
  double height_guard_m = 0;

  core::Status Validate() const;  // messages name the CLI option (--fusion-radius, --sigma-s, ...)
};

// layers: K >= 1 height rasters (NaN = no value), all covering the same window L of one grid.
// guide: C >= 1 intensity bands, each covering L (NaN = unknown: such a window cell is left out of
// AW; a centre cell without guide falls back to the plain per-cell median of the layers). out: any
// window inside L (L shrunk by `radius` when L is a tile grown by the halo); window cells outside L
// are simply absent. Per output cell x0:
//   W(x) = exp(-|x - x0|^2 / (2 sigma_s^2) - |I(x) - I(x0)|^2 / (2 sigma_c^2))
// (|I(x) - I(x0)|^2 summed over the C bands in order, in double); AW = {x in the (2r+1)^2 window :
// W(x) > gamma}, x0 always in AW; the fused height is MedianOf the finite heights of ALL K layers
// at the cells of AW (with height_guard_m > 0 and 2 or more heights at x0: only those within
// height_guard_m of the median of x0's heights); NaN when fewer than min_count. Bit-equal to
// evaluating that W with std::exp at every window cell (the kernel compares squared guide
// differences against per-offset thresholds and evaluates exp only within 1e-9 of a threshold).
// `count` (optional, same window as out): number of layers with a finite value at x0 itself.
// Throws core::Error when the windows do not fit as described (a caller's bug).
void AdaptiveMedian(std::span<const core::Raster<float>> layers,
                    std::span<const core::Raster<float>> guide,
                    const AdaptiveMedianOptions& options, core::Raster<float>& out,
                    core::Raster<float>* count, tiling::Scratch& scratch);

// Bytes of per-thread scratch AdaptiveMedian keeps for an output window `out` (for memory plans).
size_t AdaptiveMedianScratchBytes(const core::Window& out, size_t layers, size_t bands, int radius);

}  // namespace sat2dsm::stages::fusion

// Report pictures of an evaluation: a colour error map and hillshades, written as PNG.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/status.h"
#include "stages/evaluation/dem_grid.h"

namespace sat2dsm::evaluation {

// Lambertian hillshade in [0, 1] (NaN where no height), sun azimuth clockwise from north and
// altitude above the horizon in degrees, on ground-metre slopes.
core::Raster<float> Hillshade(const DemGrid& grid, double azimuth_deg = 315,
                              double altitude_deg = 45);

// Error (DSM - truth, metres) as interleaved RGB bytes (3 per cell, row-major): blue below, white
// at 0, red above, saturated at +/- range_m (> 0); black where there is no value.
std::vector<uint8_t> ErrorMapRgb(const core::Raster<float>& error, double range_m);

// Hillshade of `grid` as interleaved RGB bytes, grey 1..255; black where there is no height.
std::vector<uint8_t> HillshadeRgb(const DemGrid& grid);

// PNG file bytes of a `width` x `height` picture of `bands` (1: grey, 3: RGB) interleaved bytes,
// encoded in memory by GDAL's PNG driver.
core::Result<std::string> EncodePng(int64_t width, int64_t height, int bands,
                                    const std::vector<uint8_t>& pixels);

// Error (DSM - truth, metres) as RGB: blue below, white at 0, red above, saturated at +/- range_m;
// black where there is no value.
core::Status WriteErrorMapPng(const std::string& path, const core::Raster<float>& error,
                              double range_m);

// Hillshade of `grid` as grey PNG (1..255); black where there is no height.
core::Status WriteHillshadePng(const std::string& path, const DemGrid& grid);

}  // namespace sat2dsm::evaluation

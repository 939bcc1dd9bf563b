#pragma once
/// @file cine.hpp
/// One image of a cine 4D-CT: what ingest reads from the scanner's files and sorting
/// turns into a body-area curve and phase volumes.

#include <cstdint>
#include <string>
#include <vector>

#include "ct4d/core/geometry.hpp"

namespace ct4d {

/// One cine CT image: HU, x (columns) fastest.
struct CineImage {
  std::int64_t nx = 0, ny = 0;
  std::vector<float> hu;
  /// Seconds since midnight of the series' first day on the scanner's clock: a series
  /// that runs past midnight goes on past 86400 s.
  double acquisition_time_s = 0;
  double slice_location_mm = 0;   ///< along the patient axis
  int couch_position = -1;        ///< index of the couch position, -1: derive from time gaps
  double pixel_spacing_mm[2] = {1, 1};  ///< {between columns (x), between rows (y)}
  Vec3 origin_mm{0, 0, 0};  ///< Image Position (Patient) of the first pixel
  std::string file;         ///< where it came from, for errors
};

}  // namespace ct4d

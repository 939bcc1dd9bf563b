#pragma once
/// @file projections.hpp
/// A stack of cone-beam projections as line integrals with one geometry record per view.

#include <cstdint>
#include <vector>

#include "ct4d/core/buffer.hpp"
#include "ct4d/core/geometry.hpp"

namespace ct4d {

/// nu x nv x P line integrals (dimensionless, integral of mu in 1/mm times mm), u
/// fastest: data[i + nu*(j + nv*p)]. Row j increases along the rotation axis (+Yf,
/// patient superior for head-first supine); vendor row order is fixed at ingest.
struct ProjectionStack {
  ScanGeometry geometry;           ///< detector grid + one ViewGeometry per view
  std::vector<double> time_s;      ///< acquisition time per view (s, scan-relative), may be empty
  FloatBuffer data;

  std::int64_t nu() const { return geometry.detector.nu; }
  std::int64_t nv() const { return geometry.detector.nv; }
  std::int64_t count() const { return static_cast<std::int64_t>(geometry.views.size()); }
  std::size_t pixels_per_view() const { return static_cast<std::size_t>(nu() * nv()); }
  float* view(std::int64_t p) { return data.data() + p * pixels_per_view(); }
  const float* view(std::int64_t p) const { return data.data() + p * pixels_per_view(); }
  /// Allocates data for the current geometry, filled with `fill`.
  void allocate(float fill = 0.f);
  /// A stack holding only the listed views (in that order).
  ProjectionStack subset(const std::vector<std::int64_t>& views) const;
  /// Throws InvalidArgument when sizes disagree.
  void validate(const char* what) const;
};

}  // namespace ct4d

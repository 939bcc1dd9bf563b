#pragma once
/// @file bench_common.hpp
/// The scan and the phantom the recon benchmarks share: an equally spaced full turn on
/// a centred detector (SID 1000, SDD 1500, the ViewGeometry defaults) and a body of
/// water with two lungs and a nodule (never zeros, sharp edges).

#include <cmath>
#include <cstddef>

#include "ct4d/phantom/model.hpp"
#include "ct4d/recon.hpp"

namespace ct4d::bench {

inline ProjectionStack scan(int views, int nu, int nv, double pixel) {
  constexpr double kPi = 3.14159265358979323846;
  ProjectionStack s;
  s.geometry.detector = DetectorGrid::centred(nu, nv, pixel, pixel);
  for (int k = 0; k < views; ++k) {
    ViewGeometry g;
    g.gantry_angle_rad = 2 * kPi * k / views;
    s.geometry.views.push_back(g);
  }
  return s;
}

inline phantom::AnalyticPhantom body() {
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 c, Vec3 a, double mu) {
    phantom::Shape s;
    s.centre_mm = c;
    s.semi_axes_mm = a;
    s.mu_per_mm = mu;
    p.add(s);
  };
  add({0, 0, 0}, {120, 90, 200}, 0.0195);
  add({-55, 0, 20}, {40, 50, 90}, -0.015);
  add({55, 0, 20}, {40, 50, 90}, -0.015);
  add({-50, 10, 10}, {10, 10, 12}, 0.016);
  return p;
}

/// ||a - b|| / ||b|| over all elements.
inline double rel_l2(const FloatBuffer& a, const FloatBuffer& b) {
  double d = 0, n = 0;
  for (std::size_t q = 0; q < a.size(); ++q) {
    d += (double(a[q]) - b[q]) * (double(a[q]) - b[q]);
    n += double(b[q]) * b[q];
  }
  return std::sqrt(d / n);
}

}  // namespace ct4d::bench

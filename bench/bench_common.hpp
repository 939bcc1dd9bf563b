#pragma once
/// @file bench_common.hpp
/// The scan and the phantom the recon benchmarks share: an equally spaced full turn on
/// a centred detector (SID 1000, SDD 1500, the ViewGeometry defaults) and a body of
/// water with two lungs and a nodule (never zeros, sharp edges).

#include <cmath>
#include <cstddef>
#include <vector>

#include "ct4d/phantom/model.hpp"
#include "ct4d/recon.hpp"

namespace ct4d::bench {

/// Normalised cross-correlation of a and b over the voxels idx.
inline double ncc(const FloatBuffer& a, const FloatBuffer& b, const std::vector<std::size_t>& idx) {
  double ma = 0, mb = 0;
  for (auto i : idx) ma += a[i], mb += b[i];
  ma /= double(idx.size()), mb /= double(idx.size());
  double sab = 0, saa = 0, sbb = 0;
  for (auto i : idx) sab += (a[i] - ma) * (b[i] - mb), saa += (a[i] - ma) * (a[i] - ma), sbb += (b[i] - mb) * (b[i] - mb);
  return sab / std::sqrt(saa * sbb);
}

inline ProjectionStack scan(int views, int nu, int nv, double pixel) {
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

#pragma once
// Shared fixtures of the recon tests: small scans, a left/right/front/back asymmetric
// ellipsoid phantom (closed-form line integrals from ct4d_phantom_model), metrics.

#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "ct4d/core/backend.hpp"
#include "ct4d/phantom/model.hpp"
#include "ct4d/recon.hpp"

namespace ct4d::recon::test {


/// A circular scan: n views equally spaced over arc_deg starting at start_deg.
inline ProjectionStack make_scan(int n_views, double arc_deg, int nu, int nv, double pixel_mm,
                                 double offset_x_mm = 0.0, double start_deg = 0.0, bool full_turn = true) {
  ProjectionStack s;
  s.geometry.detector = DetectorGrid::centred(nu, nv, pixel_mm, pixel_mm);
  for (int k = 0; k < n_views; ++k) {
    ViewGeometry g;
    g.sid_mm = 1000;
    g.sdd_mm = 1500;
    const double step = full_turn ? arc_deg / n_views : arc_deg / (n_views - 1);
    g.gantry_angle_rad = (start_deg + k * step) * kPi / 180.0;
    g.projection_offset_x_mm = offset_x_mm;
    s.geometry.views.push_back(g);
  }
  s.allocate();
  return s;
}

/// Ellipsoids inside a 64 mm cube about the isocentre; mu in 1/mm (water 0.0195).
inline phantom::AnalyticPhantom make_phantom() {
  using phantom::Shape;
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 c, Vec3 a, double mu) {
    Shape s;
    s.kind = phantom::ShapeKind::Ellipsoid;
    s.centre_mm = c;
    s.semi_axes_mm = a;
    s.mu_per_mm = mu;
    p.add(s);
  };
  add({0, 0, 0}, {28, 22, 24}, 0.0195);       // body
  add({-12, 2, 4}, {8, 10, 12}, -0.0156);     // right "lung" (patient right = -x)
  add({11, -3, -2}, {6, 6, 9}, 0.006);        // a denser body on the left
  add({2, 12, 6}, {4, 4, 4}, 0.01);           // posterior nodule
  return p;
}

inline Volume make_grid(int n = 64, double spacing = 1.0) { return Volume::centred(n, n, n, {spacing, spacing, spacing}); }

inline Volume truth(const phantom::AnalyticPhantom& p, const Volume& grid) {
  Volume v = grid;
  phantom::voxelise(p, v, 3);
  return v;
}

/// Voxels within radius r_mm of the rotation axis and |z| < half_z_mm.
inline std::vector<std::size_t> roi(const Volume& v, double r_mm, double half_z_mm) {
  std::vector<std::size_t> out;
  for (std::int64_t k = 0; k < v.size[2]; ++k)
    for (std::int64_t j = 0; j < v.size[1]; ++j)
      for (std::int64_t i = 0; i < v.size[0]; ++i) {
        const Vec3 p = v.world(double(i), double(j), double(k));
        if (p[0] * p[0] + p[1] * p[1] < r_mm * r_mm && std::abs(p[2]) < half_z_mm) out.push_back(v.index(i, j, k));
      }
  return out;
}

inline double rmse(const FloatBuffer& a, const FloatBuffer& b, const std::vector<std::size_t>& idx) {
  double s = 0;
  for (auto i : idx) s += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
  return std::sqrt(s / double(idx.size()));
}

inline double ncc(const FloatBuffer& a, const FloatBuffer& b, const std::vector<std::size_t>& idx) {
  double ma = 0, mb = 0;
  for (auto i : idx) ma += a[i], mb += b[i];
  ma /= double(idx.size());
  mb /= double(idx.size());
  double sab = 0, saa = 0, sbb = 0;
  for (auto i : idx) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  return sab / std::sqrt(saa * sbb);
}

/// ||a - b|| / ||b|| over all elements.
template <class A, class B>
double rel_l2(const A& a, const B& b) {
  double d = 0, n = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    d += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
    n += double(b[i]) * b[i];
  }
  return std::sqrt(d / n);
}

template <class V>
void fill_random(V& v, std::uint32_t seed) {
  std::mt19937 g(seed);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (auto& x : v) x = u(g);
}

template <class A, class B>
double dot(const A& a, const B& b) {
  double s = 0;
  for (std::size_t i = 0; i < a.size(); ++i) s += double(a[i]) * b[i];
  return s;
}

/// Skips a CUDA instance where no device answers (never touches CUDA while listing).
#define CT4D_SKIP_WITHOUT(device)                                                   \
  do {                                                                              \
    if ((device) == ::ct4d::Device::Cuda && !::ct4d::cuda_info().available)         \
      GTEST_SKIP() << "no CUDA device: " << ::ct4d::cuda_info().reason;             \
  } while (0)

inline std::string device_name(const ::testing::TestParamInfo<Device>& i) { return to_string(i.param); }

}  // namespace ct4d::recon::test

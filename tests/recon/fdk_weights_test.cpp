// The FDK weights on their own, at clinical geometry (a 397 x 298 mm panel 1500 mm
// from the source, the isocentre at 1000 mm: a fan half angle of 7.5 degrees, where a
// wrong weight is visible):
// - every line measured twice gets weights that sum to one over its two measurements
//   (Parker's short-scan weights, the half-fan weights, the plain full scan), with the
//   conjugate ray found from the geometry (the second crossing of the ray with the
//   source circle), not from the formulas the weights are written with;
// - the cosine weight that the row filter applies equals its closed form, the distance
//   from the source to the detector plane over the distance to the pixel;
// - FDK of the analytic phantom at that geometry, full fan and half fan at a 160 mm
//   detector offset, against the truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "recon_internal.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

constexpr double kPanelU = 397.0, kPanelV = 298.0;  // mm, the Varian OBI panel

/// A circular scan at clinical geometry: the 397 x 298 mm panel binned to nu x nv
/// pixels, SID 1000 mm, SDD 1500 mm, n views every step_deg from start_deg.
ProjectionStack clinical_scan(int nu, int nv, int n_views, double step_deg, double start_deg = 0.0,
                              double offset_u_mm = 0.0) {
  ProjectionStack s;
  s.geometry.detector = DetectorGrid::centred(nu, nv, kPanelU / nu, kPanelV / nv);
  for (int k = 0; k < n_views; ++k) {
    ViewGeometry g;
    g.sid_mm = 1000;
    g.sdd_mm = 1500;
    g.gantry_angle_rad = (start_deg + k * step_deg) * kPi / 180.0;
    g.projection_offset_x_mm = offset_u_mm;
    s.geometry.views.push_back(g);
  }
  s.allocate();
  return s;
}

Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec3 add(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
Vec3 mul(double s, const Vec3& a) { return {s * a[0], s * a[1], s * a[2]}; }
double dot3(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
Vec3 unit(const Vec3& a) { return mul(1.0 / std::sqrt(dot3(a, a)), a); }

/// The other measurement of the line through view k's source and column i (fractional)
/// of its central row: the gantry angle at which the source sits at the line's second
/// crossing with the source circle, and the column (fractional) where that view sees
/// the first source. Geometry only: view_vectors and the projection matrix.
struct Conjugate {
  double gantry_rad;
  double column;
};
Conjugate conjugate(const ScanGeometry& scan, std::size_t k, double i) {
  const ViewGeometry& g = scan.views[k];
  const ViewVectors v = view_vectors(g, scan.detector, scan.orientation);
  const Vec3 axis = unit(v.det_v_mm);  // the rotation axis (no tilt in these scans)
  const double jc = 0.5 * static_cast<double>(scan.detector.nv - 1);
  const Vec3 pix = add(add(v.det_origin_mm, mul(i, v.det_u_mm)), mul(jc, v.det_v_mm));
  auto in_plane = [&](const Vec3& p) { return sub(p, mul(dot3(p, axis), axis)); };
  const Vec3 s = in_plane(v.source_mm), d = unit(sub(in_plane(pix), s));
  const Vec3 s2 = add(s, mul(-2.0 * dot3(s, d), d));  // |s + t d| = |s| at t = -2 s.d
  const double phi = std::atan2(dot3(axis, cross(s, s2)), dot3(s, s2));
  Conjugate best{0, 0};
  double miss = 1e300;
  for (double sign : {1.0, -1.0}) {
    ViewGeometry h = g;
    h.gantry_angle_rad = g.gantry_angle_rad + sign * phi;
    const ViewVectors w = view_vectors(h, scan.detector, scan.orientation);
    const Vec3 e = sub(in_plane(w.source_mm), s2);
    if (dot3(e, e) < miss) {
      miss = dot3(e, e);
      const auto m = w.projection_matrix();
      const Vec3& p = v.source_mm;
      const double x = m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3];
      const double z = m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11];
      best = {h.gantry_angle_rad, x / z};
    }
  }
  EXPECT_LT(std::sqrt(miss), 1e-6 * g.sid_mm) << "no gantry angle puts the source on the line's second crossing";
  return best;
}

/// The weights of one scan normalised so that a line's measurements sum to one:
/// col_weight / (dbeta * sid / sdd), views equally spaced by step_rad from start_rad.
struct WeightTable {
  std::int64_t views, nu;
  double start_rad, step_rad;
  bool full_turn;
  std::vector<double> w;  // views x nu
  double at(std::int64_t k, std::int64_t i) const { return w[static_cast<std::size_t>(k * nu + i)]; }
  /// Linear in the view angle and the column; 0 where nothing was measured.
  double interpolate(double gantry_rad, double column) const {
    double a = std::fmod(gantry_rad - start_rad, 2 * kPi);
    if (a < 0) a += 2 * kPi;
    double f = a / step_rad;
    if (!full_turn) {
      if (f > static_cast<double>(views - 1) + 1e-9) return 0.0;
      f = std::min(f, static_cast<double>(views - 1));
    }
    if (column < -1e-9 || column > static_cast<double>(nu - 1) + 1e-9) return 0.0;
    column = std::clamp(column, 0.0, static_cast<double>(nu - 1));
    const auto k0 = static_cast<std::int64_t>(std::floor(f));
    const auto i0 = std::min(static_cast<std::int64_t>(std::floor(column)), nu - 2);
    const double fk = f - static_cast<double>(k0), fi = column - static_cast<double>(i0);
    const std::int64_t k1 = full_turn ? (k0 + 1) % views : std::min(k0 + 1, views - 1);
    const std::int64_t ka = full_turn ? k0 % views : k0;
    auto row = [&](std::int64_t k) { return (1 - fi) * at(k, i0) + fi * at(k, i0 + 1); };
    return (1 - fk) * row(ka) + fk * row(k1);
  }
};

WeightTable weights(const ProjectionStack& p, const detail::FdkPrep& prep, double start_deg, double step_deg,
                    bool full_turn) {
  WeightTable t{prep.views, prep.nu, start_deg * kPi / 180, step_deg * kPi / 180, full_turn, {}};
  t.w.resize(prep.col_weight.size());
  for (std::int64_t k = 0; k < prep.views; ++k) {
    const auto& g = p.geometry.views[k];
    // The trapezoid rule's dbeta: half a step at the two ends of an arc.
    const bool end = !full_turn && (k == 0 || k == prep.views - 1);
    const double dbeta = (end ? 0.5 : 1.0) * t.step_rad;
    for (std::int64_t i = 0; i < prep.nu; ++i)
      t.w[k * prep.nu + i] = prep.col_weight[k * prep.nu + i] / (dbeta * g.sid_mm / g.sdd_mm);
  }
  return t;
}

/// Largest |w(ray) + w(conjugate) - 1| over every column of every `stride`-th view.
double worst_pair_sum(const ProjectionStack& p, const WeightTable& t, int stride, double* worst_w = nullptr) {
  double worst = 0;
  for (std::int64_t k = 0; k < t.views; k += stride)
    for (std::int64_t i = 0; i < t.nu; ++i) {
      const Conjugate c = conjugate(p.geometry, static_cast<std::size_t>(k), static_cast<double>(i));
      const double e = std::abs(t.at(k, i) + t.interpolate(c.gantry_rad, c.column) - 1.0);
      if (e > worst) {
        worst = e;
        if (worst_w) *worst_w = t.at(k, i);
      }
    }
  return worst;
}

// A full turn, full fan: every line twice, half the weight each (sum 1 to 1e-6).
TEST(FdkWeights, FullScanPairsSumToOne) {
  ProjectionStack p = clinical_scan(128, 8, 360, 1.0);
  const detail::FdkPrep prep = detail::prepare_fdk(p, {});
  ASSERT_FALSE(prep.summary.short_scan);
  ASSERT_FALSE(prep.summary.displaced_detector);
  EXPECT_NEAR(prep.summary.fan_half_angle_rad * 180 / kPi, 7.5, 0.1);
  const WeightTable t = weights(p, prep, 0.0, 1.0, true);
  EXPECT_LT(worst_pair_sum(p, t, 7), 1e-6);
}

// Parker's short-scan weights over 205 degrees (180 + 2 x 7.5 fan + 10 overscan),
// starting at 0 and at 250 degrees: a ray and its conjugate sum to one within 5e-3
// (linear interpolation of the sin^2 ramps between views 0.5 degrees apart: the
// narrowest ramp, at the fan's edge, spans 2 x (12.5 - 7.5) degrees); a line measured
// once has weight one. A Parker weight written with gamma's sign flipped misses by
// order one at the arc's ends.
TEST(FdkWeights, ParkerPairsSumToOne) {
  for (double start : {0.0, 250.0}) {
    const int n = 411;  // 205 degrees in 0.5-degree steps, both ends included
    ProjectionStack p = clinical_scan(128, 8, n, 0.5, start);
    const detail::FdkPrep prep = detail::prepare_fdk(p, {});
    ASSERT_TRUE(prep.summary.short_scan) << prep.summary.notes;
    ASSERT_NEAR(prep.summary.arc_rad * 180 / kPi, 205.0, 1e-9);
    const WeightTable t = weights(p, prep, start, 0.5, false);
    double w = 0;
    const double e = worst_pair_sum(p, t, 3, &w);
    std::printf("Parker from %g deg: worst |w + w(conjugate) - 1| %.2e (at w = %.3f)\n", start, e, w);
    EXPECT_LT(e, 5e-3) << "start " << start;
    // The middle of the arc is measured once for the central ray: weight one.
    EXPECT_NEAR(t.at(n / 2, 64), 1.0, 1e-6);
  }
}

// Half fan: the 397 mm panel shifted 160 mm along u (38.5 mm of it past the central
// ray), a full turn. A ray and its conjugate (on the other side of the central ray)
// sum to one within 1e-3 (linear interpolation between 1.55 mm columns across the
// 77 mm overlap); where the conjugate falls off the panel the weight is one.
TEST(FdkWeights, HalfFanPairsSumToOne) {
  ProjectionStack p = clinical_scan(256, 8, 360, 1.0, 0.0, 160.0);
  const detail::FdkPrep prep = detail::prepare_fdk(p, {});
  ASSERT_TRUE(prep.summary.displaced_detector);
  ASSERT_FALSE(prep.summary.short_scan);
  EXPECT_NEAR(prep.summary.overlap_half_width_mm, 0.5 * kPanelU - 160.0 - 0.5 * kPanelU / 256, 1e-6);
  const WeightTable t = weights(p, prep, 0.0, 1.0, true);
  double w = 0;
  const double e = worst_pair_sum(p, t, 11, &w);
  std::printf("half fan: worst |w + w(conjugate) - 1| %.2e (at w = %.3f)\n", e, w);
  EXPECT_LT(e, 1e-3);
  EXPECT_NEAR(t.at(0, 255), 1.0, 1e-6);  // the far edge: its conjugate is not measured
}

// The cosine weight the CPU row filter applies, read back through an identity filter,
// against its closed form from the view vectors: distance from the source to the
// detector plane over the distance from the source to the pixel, within 2e-5 relative
// (float arithmetic in the filter and the identity filter's float FFT round trip;
// measured 6.7e-6). The
// scan has every offset that moves the principal point (detector shifts along u and v,
// source shift along u) and the 160 mm half-fan panel, so the weight falls to 0.97 at
// its far corner; a dropped or misplaced cosine weight misses by up to 3e-2.
TEST(FdkWeights, CosineWeightIsItsClosedForm) {
  ProjectionStack p = clinical_scan(64, 48, 6, 60.0, 10.0, 160.0);
  for (auto& g : p.geometry.views) {
    g.projection_offset_y_mm = 12.0;
    g.source_offset_x_mm = 3.0;
  }
  std::fill(p.data.begin(), p.data.end(), 1.0f);
  detail::FdkPrep prep = detail::prepare_fdk(p, {});
  const double inv_n = 1.0 / static_cast<double>(prep.n_fft);
  std::fill(prep.ramp.begin(), prep.ramp.end(), static_cast<float>(inv_n));  // the FFT's inverse has no 1/N
  FloatBuffer out;
  ASSERT_EQ(detail::weight_filter_cpu(prep, p.data, out), 0);
  const auto vv = p.geometry.vectors();
  double worst = 0, least = 1;
  std::int64_t weighed = 0;
  for (std::int64_t k = 0; k < prep.views; ++k) {
    const ViewVectors& v = vv[k];
    const Vec3 n = unit(cross(v.det_u_mm, v.det_v_mm));
    for (std::int64_t j = 0; j < prep.nv; ++j)
      for (std::int64_t i = 0; i < prep.nu; ++i) {
        const Vec3 ray = sub(add(add(v.det_origin_mm, mul(double(i), v.det_u_mm)), mul(double(j), v.det_v_mm)), v.source_mm);
        const double closed = std::abs(dot3(n, ray)) / std::sqrt(dot3(ray, ray));
        const double colw = prep.col_weight[k * prep.nu + i];
        if (colw == 0.0) continue;  // the half-fan weight's zero at the panel's near edge
        ++weighed;
        const double applied = out[(k * prep.nv + j) * prep.nu_out + prep.pad_lo + i] / colw;
        worst = std::max(worst, std::abs(applied / closed - 1.0));
        least = std::min(least, closed);
      }
  }
  std::printf("cosine weight: worst relative error %.2e, smallest weight %.4f\n", worst, least);
  EXPECT_GT(weighed, prep.views * prep.nv * (prep.nu - 2));
  EXPECT_LT(least, 0.975);
  EXPECT_LT(worst, 2e-5);
}

// ---------------------------------------------------------------------------------------
// FDK against the analytic truth at clinical geometry.

/// A thorax-sized set of ellipsoids (mu in 1/mm, water 0.0195), left, right, front and
/// back different, `scale` times the size of a 250 x 180 mm chest.
phantom::AnalyticPhantom clinical_phantom(double scale) {
  using phantom::Shape;
  phantom::AnalyticPhantom ph;
  auto add_e = [&](Vec3 c, Vec3 a, double mu) {
    Shape s;
    s.kind = phantom::ShapeKind::Ellipsoid;
    s.centre_mm = {scale * c[0], scale * c[1], c[2]};
    s.semi_axes_mm = {scale * a[0], scale * a[1], a[2]};
    s.mu_per_mm = mu;
    ph.add(s);
  };
  add_e({0, 0, 0}, {125, 90, 120}, 0.0195);       // body
  add_e({-55, 0, 10}, {35, 50, 70}, -0.0156);     // right lung (patient right = -x)
  add_e({50, -5, 0}, {30, 45, 60}, -0.0146);      // left lung
  add_e({5, -45, -10}, {20, 15, 25}, 0.004);      // heart-ish, anterior
  add_e({-50, 15, 20}, {8, 8, 8}, 0.0156);        // a tumour in the right lung
  return ph;
}

struct TruthScore {
  double rmse_rel, ncc, mean_ratio;
};

/// Against the truth inside a cylinder of radius r_mm and half length half_z_mm.
TruthScore against_truth(const Volume& rec, const Volume& ref, double r_mm, double half_z_mm) {
  const auto idx = roi(ref, r_mm, half_z_mm);
  double m = 0, t = 0;
  for (auto i : idx) m += rec.data[i], t += ref.data[i];
  return {rmse(rec.data, ref.data, idx) / phantom::kMuWaterPerMm, ncc(rec.data, ref.data, idx), m / t};
}

// Full fan at clinical geometry, 360 views over a full turn, 4 mm voxels over the
// 265 mm field: RMSE below 6% of water and NCC above 0.98 inside a 100 mm cylinder
// (measured 3.9% and 0.990: the 4 mm voxels blur the lung edges), the mean within 1%.
TEST(FdkClinical, FullFanMatchesTruth) {
  const auto ph = clinical_phantom(1.0);
  ProjectionStack p = clinical_scan(160, 120, 360, 1.0);
  phantom::project(ph, p);
  Volume v = Volume::centred(64, 64, 40, {4, 4, 4});
  const Volume ref = truth(ph, v);
  FdkOptions o;
  o.device = Device::Cpu;
  const ReconSummary s = fdk(p, v, o);
  EXPECT_FALSE(s.short_scan);
  EXPECT_FALSE(s.displaced_detector);
  const TruthScore sc = against_truth(v, ref, 100, 60);
  std::printf("clinical full fan: rmse %.4f of water, ncc %.4f, mean ratio %.4f\n", sc.rmse_rel, sc.ncc, sc.mean_ratio);
  EXPECT_LT(sc.rmse_rel, 0.06);
  EXPECT_GT(sc.ncc, 0.98);
  EXPECT_NEAR(sc.mean_ratio, 1.0, 0.01);
}

// Short scan at clinical geometry: 205 degrees, Parker weights, against the same truth
// and bounds as the full turn.
TEST(FdkClinical, ShortScanMatchesTruth) {
  const auto ph = clinical_phantom(1.0);
  ProjectionStack p = clinical_scan(160, 120, 206, 1.0, 30.0);
  phantom::project(ph, p);
  Volume v = Volume::centred(64, 64, 40, {4, 4, 4});
  const Volume ref = truth(ph, v);
  FdkOptions o;
  o.device = Device::Cpu;
  const ReconSummary s = fdk(p, v, o);
  EXPECT_TRUE(s.short_scan);
  const TruthScore sc = against_truth(v, ref, 100, 60);
  std::printf("clinical short scan: rmse %.4f of water, ncc %.4f, mean ratio %.4f (%s)\n", sc.rmse_rel, sc.ncc,
              sc.mean_ratio, s.notes.c_str());
  EXPECT_LT(sc.rmse_rel, 0.06);
  EXPECT_GT(sc.ncc, 0.98);
  EXPECT_NEAR(sc.mean_ratio, 1.0, 0.01);
}

// Half fan at clinical geometry: the panel 160 mm off centre, a full turn, the field
// 478 mm wide, a chest 1.6 times the usual size filling it; 7.5 mm voxels. Bounds
// inside a 180 mm cylinder that crosses the overlap seam (its 38.5 mm on the
// detector are 26 mm at the isocentre).
TEST(FdkClinical, HalfFanMatchesTruth) {
  const auto ph = clinical_phantom(1.6);
  ProjectionStack p = clinical_scan(128, 96, 360, 1.0, 0.0, 160.0);
  phantom::project(ph, p);
  Volume v = Volume::centred(64, 64, 24, {7.5, 7.5, 7.5});
  const Volume ref = truth(ph, v);
  FdkOptions o;
  o.device = Device::Cpu;
  const ReconSummary s = fdk(p, v, o);
  EXPECT_TRUE(s.displaced_detector);
  const TruthScore sc = against_truth(v, ref, 180, 60);
  std::printf("clinical half fan: rmse %.4f of water, ncc %.4f, mean ratio %.4f (%s)\n", sc.rmse_rel, sc.ncc,
              sc.mean_ratio, s.notes.c_str());
  EXPECT_LT(sc.rmse_rel, 0.06);
  EXPECT_GT(sc.ncc, 0.98);
  EXPECT_NEAR(sc.mean_ratio, 1.0, 0.01);
}

}  // namespace
}  // namespace ct4d::recon::test

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/model.hpp"

using namespace ct4d;
using namespace ct4d::phantom;

namespace {

Mat3 rot_z(double a) { return {std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1}; }
Mat3 rot_x(double a) { return {1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a)}; }
Mat3 mul(const Mat3& a, const Mat3& b) {
  Mat3 c{};
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k)
      for (int m = 0; m < 3; ++m) c[3 * r + k] += a[3 * r + m] * b[3 * m + k];
  return c;
}

/// Midpoint-rule length inside the shape along [a, b], n samples.
double sampled_chord(const Shape& s, const Vec3& a, const Vec3& b, int n) {
  const double len = std::sqrt((b[0] - a[0]) * (b[0] - a[0]) + (b[1] - a[1]) * (b[1] - a[1]) + (b[2] - a[2]) * (b[2] - a[2]));
  int in = 0;
  for (int k = 0; k < n; ++k) {
    const double t = (k + 0.5) / n;
    if (s.contains({a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])})) ++in;
  }
  return len * in / n;
}

/// Trilinear sample of a volume at a patient point (identity direction), 0 outside.
double trilinear(const Volume& v, const Vec3& p) {
  const Vec3 c = v.continuous_index(p);
  const double fx = std::floor(c[0]), fy = std::floor(c[1]), fz = std::floor(c[2]);
  const std::int64_t i = static_cast<std::int64_t>(fx), j = static_cast<std::int64_t>(fy), k = static_cast<std::int64_t>(fz);
  const double dx = c[0] - fx, dy = c[1] - fy, dz = c[2] - fz;
  double sum = 0;
  for (int c3 = 0; c3 < 8; ++c3) {
    const std::int64_t ii = i + (c3 & 1), jj = j + ((c3 >> 1) & 1), kk = k + ((c3 >> 2) & 1);
    if (ii < 0 || jj < 0 || kk < 0 || ii >= v.size[0] || jj >= v.size[1] || kk >= v.size[2]) continue;
    const double w = ((c3 & 1) ? dx : 1 - dx) * (((c3 >> 1) & 1) ? dy : 1 - dy) * (((c3 >> 2) & 1) ? dz : 1 - dz);
    sum += w * v.at(ii, jj, kk);
  }
  return sum;
}

}  // namespace

TEST(PhantomShape, SphereChordEqualsClosedForm) {
  Shape s;
  s.kind = ShapeKind::Ellipsoid;
  s.centre_mm = {3, -2, 5};
  s.semi_axes_mm = {20, 20, 20};
  s.mu_per_mm = 0.02;
  for (double d : {0.0, 5.0, 12.5, 19.9, 20.5}) {
    const Vec3 a{-100, -2 + d, 5}, b{100, -2 + d, 5};
    const double expect = d < 20 ? 2 * std::sqrt(400 - d * d) : 0.0;
    EXPECT_NEAR(s.chord_mm(a, b), expect, 1e-9) << "offset " << d;
  }
  // Segment ending inside the sphere: only the part inside counts.
  EXPECT_NEAR(s.chord_mm({-100, -2, 5}, {3, -2, 5}), 20.0, 1e-9);
  EXPECT_NEAR(s.chord_mm({3, -2, 5}, {4, -2, 5}), 1.0, 1e-12);
  AnalyticPhantom p({s});
  EXPECT_NEAR(p.line_integral({3, -100, 5}, {3, 100, 5}), 0.02 * 40.0, 1e-12);
}

TEST(PhantomShape, RotatedShapesMatchSampledChord) {
  std::mt19937_64 g(7);
  std::uniform_real_distribution<double> u(-60, 60);
  for (ShapeKind k : {ShapeKind::Ellipsoid, ShapeKind::Cylinder, ShapeKind::Box}) {
    Shape s;
    s.kind = k;
    s.centre_mm = {4, -3, 7};
    s.semi_axes_mm = {30, 15, 22};
    s.rotation = mul(rot_z(0.4), rot_x(-0.7));
    int hits = 0;
    for (int r = 0; r < 40; ++r) {
      const Vec3 a{u(g), u(g), -200}, b{u(g), u(g), 200};
      const double exact = s.chord_mm(a, b);
      const double sampled = sampled_chord(s, a, b, 400000);
      // Midpoint rule with 400000 samples over 400 mm: error <= 2 samples = 0.002 mm.
      EXPECT_NEAR(exact, sampled, 0.0025) << "kind " << static_cast<int>(k) << " ray " << r;
      if (exact > 0) ++hits;
    }
    EXPECT_GT(hits, 5);
  }
}

TEST(PhantomShape, EllipsoidLineIntegralMatchesVoxelisation) {
  Shape s;
  s.kind = ShapeKind::Ellipsoid;
  s.centre_mm = {2, 1, -3};
  s.semi_axes_mm = {25, 18, 30};
  s.rotation = rot_z(0.3);
  s.mu_per_mm = mu_from_hu(0.0);
  AnalyticPhantom p({s});
  Volume v = Volume::centred(80, 80, 80, {1, 1, 1});
  voxelise(p, v, 4);
  // Total mass: sum of voxels times voxel volume against 4/3 pi abc mu, 0.5 %.
  double sum = 0;
  for (float f : v.data) sum += f;
  const double mass = 4.0 / 3.0 * kPi * 25 * 18 * 30 * s.mu_per_mm;
  EXPECT_NEAR(sum, mass, 0.005 * mass);
  // Ray integrals through the voxelisation (trilinear, 0.05 mm steps) against the exact
  // ones: within 1.5 % of the central chord's value (partial-volume edges).
  const double central = p.line_integral({2, 1, -200}, {2, 1, 200});
  EXPECT_NEAR(central, 60.0 * s.mu_per_mm, 1e-12);
  std::mt19937_64 g(3);
  std::uniform_real_distribution<double> u(-20, 20);
  for (int r = 0; r < 20; ++r) {
    const Vec3 a{-39, u(g), u(g)}, b{39, u(g), u(g)};
    const double exact = p.line_integral(a, b);
    const int n = 1560;
    double num = 0;
    const double len = std::sqrt((b[0] - a[0]) * (b[0] - a[0]) + (b[1] - a[1]) * (b[1] - a[1]) + (b[2] - a[2]) * (b[2] - a[2]));
    for (int k = 0; k < n; ++k) {
      const double t = (k + 0.5) / n;
      num += trilinear(v, {a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])});
    }
    num *= len / n;
    EXPECT_NEAR(num, exact, 0.015 * central) << "ray " << r;
  }
}

TEST(PhantomProject, StackMatchesLineIntegralsAndCentralRay) {
  Shape s;
  s.kind = ShapeKind::Ellipsoid;
  s.semi_axes_mm = {40, 40, 40};
  s.mu_per_mm = 0.02;
  AnalyticPhantom p({s});
  ProjectionStack st;
  st.geometry.detector = DetectorGrid::centred(33, 25, 4.0, 4.0);
  for (int k = 0; k < 8; ++k) {
    ViewGeometry g;
    g.gantry_angle_rad = k * 0.7;
    st.geometry.views.push_back(g);
  }
  project(p, st);
  ASSERT_EQ(st.data.size(), 33u * 25u * 8u);
  for (int k = 0; k < 8; ++k) EXPECT_NEAR(st.view(k)[16 + 33 * 12], 80 * 0.02, 1e-5);
  const auto vv = st.geometry.vectors();
  for (int k = 0; k < 8; ++k)
    for (int j = 0; j < 25; j += 6)
      for (int i = 0; i < 33; i += 5) {
        const auto& v = vv[k];
        const Vec3 pt{v.det_origin_mm[0] + i * v.det_u_mm[0] + j * v.det_v_mm[0],
                      v.det_origin_mm[1] + i * v.det_u_mm[1] + j * v.det_v_mm[1],
                      v.det_origin_mm[2] + i * v.det_u_mm[2] + j * v.det_v_mm[2]};
        EXPECT_NEAR(st.view(k)[i + 33 * j], p.line_integral(v.source_mm, pt), 1e-5);
      }
  // Supersampling averages sub-rays: the central pixel of a sphere drops slightly.
  ProjectionStack s2 = st;
  s2.data.clear();
  ProjectOptions o;
  o.supersample = 3;
  project(p, s2, o);
  EXPECT_LT(s2.view(0)[16 + 33 * 12], st.view(0)[16 + 33 * 12]);
  EXPECT_NEAR(s2.view(0)[16 + 33 * 12], st.view(0)[16 + 33 * 12], 1e-3);
}

TEST(PhantomBreathing, LujanCyclesAreContinuousAndReproducible) {
  BreathingParams bp;
  bp.period_min_s = 3;
  bp.period_max_s = 6;
  bp.amplitude_variation = 0.2;
  bp.seed = 42;
  BreathingModel m(bp, 120);
  BreathingModel m2(bp, 120);
  double prev = m.at(0).s, max_jump = 0;
  double smin = 1e9, smax = -1e9;
  for (int k = 1; k <= 120000; ++k) {
    const double t = k * 1e-3;
    const BreathingState a = m.at(t);
    EXPECT_EQ(a.s, m2.at(t).s);
    max_jump = std::max(max_jump, std::abs(a.s - prev));
    prev = a.s;
    smin = std::min(smin, a.s);
    smax = std::max(smax, a.s);
    ASSERT_GE(a.phase, 0.0);
    ASSERT_LT(a.phase, 1.0);
  }
  EXPECT_LT(max_jump, 0.01);  // continuous: < 1 % of the amplitude per ms
  EXPECT_NEAR(smin, 0.0, 1e-6);
  EXPECT_GT(smax, 0.95);
  EXPECT_LT(smax, 1.21);
  for (const auto& c : m.cycles()) {
    EXPECT_GE(c.period_s, 3.0);
    EXPECT_LE(c.period_s, 6.0);
  }
  // Phase 0 at the peaks, h > 0 while exhaling (s falling), h < 0 while inhaling.
  const auto& c = m.cycles()[3];
  EXPECT_NEAR(m.at(c.t_start_s).phase, 0.0, 1e-12);
  EXPECT_NEAR(m.at(c.t_start_s).s, c.amplitude, 1e-12);
  EXPECT_GT(m.at(c.t_start_s + 0.25 * c.period_s).h, 0.9);
  EXPECT_LT(m.at(c.t_start_s + 0.75 * c.period_s).h, -0.9);
  bp.seed = 43;
  EXPECT_NE(BreathingModel(bp, 120).at(50).s, m.at(50).s);
}

TEST(PhantomBreathing, IrregularEpisodes) {
  BreathingParams bp;
  bp.deep_breath_at_s = {20};
  bp.pause_at_s = {40};
  bp.pause_s = 5;
  BreathingModel m(bp, 80);
  double smax = 0;
  int flat = 0;
  for (int k = 0; k < 8000; ++k) {
    const BreathingState s = m.at(k * 0.01);
    if (s.s > smax) smax = s.s;
    if (k * 0.01 > 38 && k * 0.01 < 52 && s.s == 0.0) ++flat;
  }
  EXPECT_GT(smax, 1.5);
  EXPECT_GE(flat, 480);  // the 5 s pause held at end exhale
  bool any_irregular = false;
  for (int k = 0; k < 8000; ++k) any_irregular |= m.at(k * 0.01).irregular;
  EXPECT_TRUE(any_irregular);
}

TEST(PhantomThorax, OrgansDoNotOverlapAndTumourStaysInLung) {
  for (double ls : {1.0, 1.4})
  for (double s : {0.0, 1.0, 1.8}) {
    ThoraxParams tp;
    tp.orientation_markers = true;
    tp.lateral_scale = ls;
    Thorax th(tp);
    std::mt19937_64 g(5);
    std::uniform_real_distribution<double> ux(-130 * ls, 130 * ls), uy(-100, 100), uz(-185, 185);
    BreathingState st;
    st.s = s;
    st.h = 0.5;
    const AnalyticPhantom p = th.at(st);
    int organ_pairs = 0;
    for (int n = 0; n < 200000; ++n) {
      const Vec3 x{ux(g), uy(g), uz(g)};
      int organs = 0;
      std::string which;
      bool tumour = false, lung = false;
      for (const Shape& sh : p.shapes()) {
        if (!sh.contains(x)) continue;
        const std::string& nm = sh.name;
        // A rib is the ring between rib_outerN and rib_innerN.
        const bool rib_ring = nm.rfind("rib_outer", 0) == 0 && !p.shapes()[&sh - &p.shapes()[0] + 1].contains(x);
        if (nm.rfind("lung", 0) == 0 || nm.rfind("dome", 0) == 0 || nm == "heart" || nm == "spine" || rib_ring ||
            nm.rfind("marker", 0) == 0)
          { ++organs; which += nm + " "; }
        if (nm.rfind("lung", 0) == 0) lung = true;
        if (nm.rfind("tumour", 0) == 0) tumour = true;
      }
      if (organs > 1 && ++organ_pairs < 4) ADD_FAILURE() << "overlap at s=" << s << ": " << which;
      if (tumour) EXPECT_TRUE(lung) << "tumour outside the lung at s=" << s;
    }
    EXPECT_EQ(organ_pairs, 0) << "s=" << s << " lateral scale " << ls;
  }
  // Contrast: HU of lung and tumour where expected.
  const Thorax th;
  const AnalyticPhantom p0 = th.at({});
  EXPECT_NEAR(hu_from_mu(p0.mu_at({-70, -3, 60})), -800, 1e-6);
  EXPECT_NEAR(hu_from_mu(p0.mu_at({-68, 0, 20})), 30, 1e-6);
  EXPECT_NEAR(hu_from_mu(p0.mu_at({0, 0, 200})), -1000, 1e-6);
}

TEST(PhantomThorax, MotionAndDisplacementTruth) {
  Thorax th;
  BreathingState ex, in;
  in.s = 1.0;
  in.h = -0.5;
  const Shape t0 = th.shape_at("tumour0", ex), t1 = th.shape_at("tumour0", in);
  EXPECT_NEAR(t1.centre_mm[2] - t0.centre_mm[2], -12.0, 1e-12);  // inferior on inhale
  EXPECT_NEAR(t1.centre_mm[1] - t0.centre_mm[1], -2.0 + 1.0, 1e-12);  // anterior + hysteresis
  // Hysteresis: same s, opposite h -> different AP position.
  BreathingState a = in, b = in;
  a.h = 0.7;
  b.h = -0.7;
  EXPECT_GT(std::abs(th.shape_at("tumour0", a).centre_mm[1] - th.shape_at("tumour0", b).centre_mm[1]), 2.0);
  // The lung base moves by the diaphragm amplitude, the apex stays.
  const Shape l0 = th.shape_at("lung_right", ex), l1 = th.shape_at("lung_right", in);
  EXPECT_NEAR((l1.centre_mm[2] - l1.semi_axes_mm[2]) - (l0.centre_mm[2] - l0.semi_axes_mm[2]), -15.0, 1e-12);
  EXPECT_NEAR((l1.centre_mm[2] + l1.semi_axes_mm[2]) - (l0.centre_mm[2] + l0.semi_axes_mm[2]), 0.0, 1e-12);
  // f_in(x) = f_ex(x + D(x)) inside the tumour and the lungs (not near sliding edges).
  const AnalyticPhantom pin = th.at(in), pex = th.at(ex);
  const Vec3 c = t1.centre_mm;
  const Vec3 d = th.displacement(c, in, ex);
  EXPECT_NEAR(d[2], 12.0, 1e-9);
  for (const Vec3& x : {c, Vec3{c[0] + 5, c[1], c[2] + 4}, Vec3{-70, -3, 60}, Vec3{70, -10, 0}}) {
    const Vec3 dd = th.displacement(x, in, ex);
    EXPECT_NEAR(pin.mu_at(x), pex.mu_at({x[0] + dd[0], x[1] + dd[1], x[2] + dd[2]}), 1e-9);
  }
  EXPECT_EQ(th.displacement({0, 60, 0}, in, ex)[2], 0.0);  // spine is static
  EXPECT_EQ(th.displacement({0, 0, 300}, in, ex)[2], 0.0);  // outside the body
  EXPECT_THROW(th.shape_at("nothing", ex), InvalidArgument);
}

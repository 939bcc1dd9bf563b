// The method's own experiment: a Shepp-Logan slice stacked to 3D, the phase with its two
// lungs (the dark ellipses) shrunk, views over a short coronal arc (centred on the
// anterior source position) of 20 and 40 degrees, one B-spline level of 30 voxels, mu 0.1.
// The method's report gives its total similarity (TS) as 64% at 20 degrees and 96% at 40.
//
// TS here: the share of the prior's error that the restore removes inside the body,
// TS = 1 - sum |f - t| / sum |f0 - t| (f restored, f0 the prior, t the truth), so 0 is
// the prior itself and 100% the truth; a fit that invents motion where there is none is
// charged for it. Beside it: the same share inside the lungs (voxels below 3/4 of the
// interior in the prior or the truth), the error added elsewhere against the prior's
// whole error, and the lungs' Dice overlap with the truth (thresholded halfway).
//
// "Stacked to 3D" leaves the slice's plane open, and it decides what the arc can see:
//  - axial: the slice in the x-y plane, stacked along z (superior-inferior). The lungs
//    shrink in x and in y, and y is along the beam of a coronal arc: the views see that
//    part of the motion only through the arc's parallax (sin 10 degrees at 20).
//  - coronal: the slice in the x-z plane, stacked along y (anterior-posterior). The lungs
//    shrink in x and in z, across the beam: everything that moves is in the plane the
//    views see.
//
// Experiment knobs (for bench/RESULTS.md; with any of them set only the sanity checks
// are asserted): CT4D_METHOD_LEVELS (control spacings in mm, coarsest first, comma
// separated: ct4d's levels), CT4D_METHOD_ITERATIONS (per level), CT4D_METHOD_COST_TOLERANCE,
// CT4D_METHOD_MU, CT4D_METHOD_LAMBDA, CT4D_METHOD_IMAGE_STEP=1 (the image step also on
// these short arcs), CT4D_METHOD_REFINE_ITERATIONS, CT4D_METHOD_REFINE_MU,
// CT4D_METHOD_REFINE_PRIOR_TV (the image step's TV share on the change from the warped prior).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include "ct4d/recon.hpp"
#include "ct4d/restore.hpp"
#include "recon_test_util.hpp"

namespace ct4d::restore::test {
namespace {

using recon::test::make_scan;

constexpr double kScaleMm = 90;       // the unit square's half width (mm)
constexpr double kHalfLengthMm = 30;  // the stack's half length along z (mm)
constexpr double kMuPerUnit = 0.0195 / 0.2;  // the slice's interior (0.2) is water

struct Ellipse {
  double x, y, a, b, phi_deg, value;
};

/// The modified Shepp-Logan slice (unit square, y up); entries 2 and 3 are the lungs.
const std::vector<Ellipse>& slice() {
  static const std::vector<Ellipse> e = {
      {0, 0, 0.69, 0.92, 0, 1.0},          {0, -0.0184, 0.6624, 0.874, 0, -0.8},
      {0.22, 0, 0.11, 0.31, -18, -0.2},    {-0.22, 0, 0.16, 0.41, 18, -0.2},
      {0, 0.35, 0.21, 0.25, 0, 0.1},       {0, 0.1, 0.046, 0.046, 0, 0.1},
      {0, -0.1, 0.046, 0.046, 0, 0.1},     {-0.08, -0.605, 0.046, 0.023, 0, 0.1},
      {0, -0.605, 0.023, 0.023, 0, 0.1},   {0.06, -0.605, 0.023, 0.046, 0, 0.1}};
  return e;
}

/// The slice's plane (see the file's head).
enum class Plane { Axial, Coronal };

/// The slice as elliptic cylinders. Axial: along z, the slice's y (up) anterior, -y in
/// LPS. Coronal: along y, the slice's y (up) superior, +z in LPS. `lung_scale` shrinks
/// the two lungs' semi-axes about their centres.
phantom::AnalyticPhantom stacked(double lung_scale, Plane plane) {
  phantom::AnalyticPhantom p;
  for (std::size_t i = 0; i < slice().size(); ++i) {
    const Ellipse& e = slice()[i];
    const double s = (i == 2 || i == 3) ? lung_scale : 1.0;
    phantom::Shape c;
    c.kind = phantom::ShapeKind::Cylinder;
    c.semi_axes_mm = {e.a * kScaleMm * s, e.b * kScaleMm * s, kHalfLengthMm};
    if (plane == Plane::Axial) {
      c.centre_mm = {e.x * kScaleMm, -e.y * kScaleMm, 0};
      const double t = -e.phi_deg * kPi / 180;  // y flipped: the tilt turns the other way
      c.rotation = {std::cos(t), -std::sin(t), 0, std::sin(t), std::cos(t), 0, 0, 0, 1};
    } else {
      c.centre_mm = {e.x * kScaleMm, 0, e.y * kScaleMm};
      const double t = e.phi_deg * kPi / 180;  // local x, y in the x-z plane, the axis along y
      c.rotation = {std::cos(t), -std::sin(t), 0, 0, 0, 1, std::sin(t), std::cos(t), 0};
    }
    c.mu_per_mm = e.value * kMuPerUnit;
    p.add(c);
  }
  return p;
}

Volume grid(Plane plane) {
  return plane == Plane::Axial ? Volume::centred(68, 88, 36, {2, 2, 2}) : Volume::centred(68, 36, 88, {2, 2, 2});
}

Volume voxelised(const phantom::AnalyticPhantom& p, Plane plane) {
  Volume v = grid(plane);
  phantom::voxelise(p, v, 3);
  return v;
}

/// Inside the slice's inner ellipse (the body) and the stack.
bool in_body(const Vec3& w, Plane plane) {
  const bool axial = plane == Plane::Axial;
  const double x = w[0] / kScaleMm, y = (axial ? -w[1] : w[2]) / kScaleMm + 0.0184;
  return x * x / (0.6624 * 0.6624) + y * y / (0.874 * 0.874) < 1 && std::abs(axial ? w[2] : w[1]) < kHalfLengthMm - 2;
}

/// The experiment knobs of the file's head applied to `o`; false where none is set.
bool apply_knobs(RestoreOptions& o) {
  bool any = false;
  if (const char* v = std::getenv("CT4D_METHOD_LEVELS")) {
    o.levels.clear();
    std::stringstream ss(v);
    for (std::string t; std::getline(ss, t, ',');) o.levels.push_back(Level{std::stod(t), 0, 0});
    any = true;
  }
  if (const char* v = std::getenv("CT4D_METHOD_ITERATIONS")) o.max_iterations = std::atoi(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_COST_TOLERANCE")) o.cost_tolerance = std::atof(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_MU")) o.mu = std::atof(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_LAMBDA")) o.lambda = std::atof(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_REFINE_ITERATIONS")) o.refine_iterations = std::atoi(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_REFINE_MU")) o.refine_mu = std::atof(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_REFINE_PRIOR_TV")) o.refine_prior_tv = std::atof(v), any = true;
  if (const char* v = std::getenv("CT4D_METHOD_IMAGE_STEP"); v && std::string(v) == "1") o.refine_min_arc_deg = 0, any = true;
  return any;
}

struct Scores {
  double ts = 0, dice = 0, ts_lungs = 0, err_out = 0;
};

Scores score(const Volume& f, const Volume& prior, const Volume& truth, Plane plane) {
  double num = 0, den = 0, inter = 0, nf = 0, nt = 0, nl = 0, dl = 0, eo = 0;
  const float lung = static_cast<float>(0.1 * kMuPerUnit);  // halfway between lung (0) and interior (0.2)
  for (std::int64_t k = 0; k < f.size[2]; ++k)
    for (std::int64_t j = 0; j < f.size[1]; ++j)
      for (std::int64_t i = 0; i < f.size[0]; ++i) {
        if (!in_body(f.world(double(i), double(j), double(k)), plane)) continue;
        const std::size_t q = f.index(i, j, k);
        num += std::abs(double(f.data[q]) - truth.data[q]);
        den += std::abs(double(prior.data[q]) - truth.data[q]);
        const bool a = f.data[q] < lung, b = truth.data[q] < lung;
        inter += a && b, nf += a, nt += b;
        const bool near = prior.data[q] < 0.15 * kMuPerUnit || truth.data[q] < 0.15 * kMuPerUnit;
        if (near) nl += std::abs(double(f.data[q]) - truth.data[q]), dl += std::abs(double(prior.data[q]) - truth.data[q]);
        else eo += std::abs(double(f.data[q]) - truth.data[q]);
      }
  return {1 - num / den, 2 * inter / (nf + nt), 1 - nl / dl, eo / den};
}

/// Per arc: the least TS inside the lungs for the method's setting and for ct4d's, the
/// least TS over the body for ct4d's.
struct Arc {
  double deg;
  double min_lung_ts_method, min_lung_ts_ours, min_ts_ours;
};

// The prior: the slice with its lungs as drawn; the phase: the lungs shrunk by a fifth
// (2-7 mm at the lungs' walls). Views one a degree over the arc, centred on the
// anterior source, noise free and made by ct4d's own projector from the voxelised
// phase, as a digital experiment of the method would. Both settings run without the
// intensity map (prior and phase share their intensities; on a short arc the map takes
// 2-5% of scale for the lungs' change and costs more TS than the motion gains).
void run_experiment(Plane plane, Device device, const std::vector<Arc>& arcs) {
  const Volume prior = voxelised(stacked(1.0, plane), plane), truth = voxelised(stacked(0.8, plane), plane);
  const char* plane_name = plane == Plane::Axial ? "axial slice" : "coronal slice";
  for (const Arc& arc : arcs) {
    const int n = static_cast<int>(arc.deg) + 1;
    // The detector's rows cover the stack (axial: 60 mm) or the slice's height (coronal: 166 mm).
    ProjectionStack y = make_scan(n, arc.deg, 112, plane == Plane::Axial ? 56 : 128, 2.0, 0.0, -arc.deg / 2, false);
    recon::ProjectorOptions po;
    po.device = Device::Cpu;
    recon::make_projector(po)->forward(truth, y);
    const Scores s0 = score(prior, prior, truth, plane);
    RestoreOptions method;  // the method's setting: one level of 30 voxels, mu 0.1
    method.device = device;
    method.levels = {Level{30 * 2.0, 1, 1}};
    method.mu = 0.1;
    method.intensity = IntensityMap::Off;
    RestoreOptions ours = method;  // ct4d's coarse-to-fine levels
    ours.levels = RestoreOptions{}.levels;
    const bool knobs = apply_knobs(ours);
    struct Run {
      const char* name;
      RestoreOptions o;
      double min_lung_ts, min_ts;
    };
    for (const Run& run : {Run{"method (one level of 30 voxels)", method, arc.min_lung_ts_method, -1.0},
                           Run{knobs ? "ct4d (the knobs' settings)" : "ct4d (levels 60, 30, 15 mm)", ours,
                               arc.min_lung_ts_ours, arc.min_ts_ours}}) {
      const RestoreResult r = restore(prior, y, run.o);
      for (float v : r.volume.data) ASSERT_TRUE(std::isfinite(v));
      const Scores s = score(r.volume, prior, truth, plane);
      std::printf("%s, %g-degree arc, %d views, %s: TS %.1f%% (the method's report: 64%% at 20 degrees, 96%% at 40), "
                  "inside the lungs %.1f%%, error added elsewhere %.2f of the prior's, lung Dice %.4f (prior %.4f); %d "
                  "iterations, %s, %.2f s, max |D| %.1f mm\n",
                  plane_name, arc.deg, n, run.name, 100 * s.ts, 100 * s.ts_lungs, s.err_out, s.dice, s0.dice,
                  r.summary.iterations, to_string(r.summary.termination).c_str(), r.summary.seconds_total,
                  r.summary.max_displacement_mm);
      EXPECT_GT(s.dice, s0.dice + 0.01) << plane_name << ", " << arc.deg << " degrees, " << run.name;
      if (knobs) continue;
      EXPECT_GE(s.ts_lungs, run.min_lung_ts) << plane_name << ", " << arc.deg << " degrees, " << run.name;
      EXPECT_GE(s.ts, run.min_ts) << plane_name << ", " << arc.deg << " degrees, " << run.name;
    }
  }
}

class MethodExperiment : public ::testing::TestWithParam<Device> {
 protected:
  void SetUp() override { CT4D_SKIP_WITHOUT(GetParam()); }
};

// Measured (CPU, 2026-12-25), TS / TS inside the lungs / lung Dice (prior 0.785):
//   20 degrees: method -32% / 16% / 0.804, ct4d's levels 8% / 57% / 0.905;
//   40 degrees: method -18% / 23% / 0.821, ct4d's levels 39% / 70% / 0.934.
// The B-spline field cannot shrink a lung without moving its neighbours (a 30-voxel
// grid is 60 mm here), and the arc hardly sees the motion along its beam: the error the
// fit adds outside the lungs is 0.3-0.5 of the prior's whole error. Thresholds sit a
// little under what ran.
TEST_P(MethodExperiment, SheppLoganLungsShrunkFromACoronalArc) {
  run_experiment(Plane::Axial, GetParam(), {Arc{20, 0.10, 0.45, 0.0}, Arc{40, 0.12, 0.60, 0.25}});
}

// The same lungs shrunk across the beam (the coronal slice): what the solver does where
// the views can see the motion. Measured (CPU, 2026-12-25), TS / inside the lungs / Dice:
//   20 degrees: method -11% / 18% / 0.807, ct4d's levels 70% / 83% / 0.969;
//   40 degrees: method -14% / 22% / 0.816, ct4d's levels 69% / 83% / 0.967.
// The method's one 60 mm level cannot shrink a lung 28-37 mm tall by a fifth without
// moving what is around it; ct4d's 15 mm level can. bench/RESULTS.md has what the
// knobs reach (a 7.5 mm level, more iterations, the image step).
TEST_P(MethodExperiment, SheppLoganLungsShrunkAcrossTheBeam) {
  run_experiment(Plane::Coronal, GetParam(), {Arc{20, 0.10, 0.75, 0.62}, Arc{40, 0.12, 0.75, 0.62}});
}

INSTANTIATE_TEST_SUITE_P(Devices, MethodExperiment, ::testing::Values(Device::Cpu, Device::Cuda), recon::test::device_name);

}  // namespace
}  // namespace ct4d::restore::test

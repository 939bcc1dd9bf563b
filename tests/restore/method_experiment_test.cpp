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
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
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

/// The slice as elliptic cylinders along z: the slice's y (up) is anterior, -y in LPS.
/// `lung_scale` shrinks the two lungs' semi-axes about their centres.
phantom::AnalyticPhantom stacked(double lung_scale) {
  phantom::AnalyticPhantom p;
  for (std::size_t i = 0; i < slice().size(); ++i) {
    const Ellipse& e = slice()[i];
    const double s = (i == 2 || i == 3) ? lung_scale : 1.0;
    phantom::Shape c;
    c.kind = phantom::ShapeKind::Cylinder;
    c.centre_mm = {e.x * kScaleMm, -e.y * kScaleMm, 0};
    c.semi_axes_mm = {e.a * kScaleMm * s, e.b * kScaleMm * s, kHalfLengthMm};
    const double t = -e.phi_deg * kPi / 180;  // y flipped: the tilt turns the other way
    c.rotation = {std::cos(t), -std::sin(t), 0, std::sin(t), std::cos(t), 0, 0, 0, 1};
    c.mu_per_mm = e.value * kMuPerUnit;
    p.add(c);
  }
  return p;
}

Volume grid() { return Volume::centred(68, 88, 36, {2, 2, 2}); }

Volume voxelised(const phantom::AnalyticPhantom& p) {
  Volume v = grid();
  phantom::voxelise(p, v, 3);
  return v;
}

/// Inside the slice's inner ellipse (the body) and the stack.
bool in_body(const Vec3& w) {
  const double x = w[0] / kScaleMm, y = -w[1] / kScaleMm + 0.0184;
  return x * x / (0.6624 * 0.6624) + y * y / (0.874 * 0.874) < 1 && std::abs(w[2]) < kHalfLengthMm - 2;
}

struct Scores {
  double ts = 0, dice = 0, ts_lungs = 0, err_out = 0;
};

Scores score(const Volume& f, const Volume& prior, const Volume& truth) {
  double num = 0, den = 0, inter = 0, nf = 0, nt = 0, nl = 0, dl = 0, eo = 0;
  const float lung = static_cast<float>(0.1 * kMuPerUnit);  // halfway between lung (0) and interior (0.2)
  for (std::int64_t k = 0; k < f.size[2]; ++k)
    for (std::int64_t j = 0; j < f.size[1]; ++j)
      for (std::int64_t i = 0; i < f.size[0]; ++i) {
        if (!in_body(f.world(double(i), double(j), double(k)))) continue;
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

class MethodExperiment : public ::testing::TestWithParam<Device> {
 protected:
  void SetUp() override { CT4D_SKIP_WITHOUT(GetParam()); }
};

// The prior: the slice with its lungs as drawn; the phase: the lungs shrunk by a fifth
// (2-7 mm at the lungs' walls). Views one a degree over the arc, centred on the
// anterior source, noise free and made by ct4d's own projector from the voxelised
// phase, as a digital experiment of the method would. Both settings run without the
// intensity map (prior and phase share their intensities; on a short arc the map takes
// 2-5% of scale for the lungs' change and costs more TS than the motion gains).
// Measured (CPU, 2026-12-23), TS / TS inside the lungs / lung Dice (prior 0.785):
//   20 degrees: method -29% / 15% / 0.802, ct4d's levels 6% / 55% / 0.902;
//   40 degrees: method -20% / 18% / 0.812, ct4d's levels 35% / 69% / 0.930.
// The B-spline field cannot shrink a lung without moving its neighbours (a 30-voxel
// grid is 60 mm here), and a coronal arc hardly sees motion along the beam: the error
// the fit adds outside the lungs is 0.3-0.5 of the prior's whole error. Thresholds sit a
// little under what ran.
TEST_P(MethodExperiment, SheppLoganLungsShrunkFromACoronalArc) {
  const Volume prior = voxelised(stacked(1.0)), truth = voxelised(stacked(0.8));
  struct Arc {
    double deg;
    double min_lung_ts_method, min_lung_ts_ours, min_ts_ours;
  };
  for (const Arc arc : {Arc{20, 0.10, 0.45, 0.0}, Arc{40, 0.12, 0.60, 0.25}}) {
    const int n = static_cast<int>(arc.deg) + 1;
    ProjectionStack y = make_scan(n, arc.deg, 112, 56, 2.0, 0.0, -arc.deg / 2, false);
    recon::ProjectorOptions po;
    po.device = Device::Cpu;
    recon::make_projector(po)->forward(truth, y);
    const Scores s0 = score(prior, prior, truth);
    RestoreOptions method;  // the method's setting: one level of 30 voxels, mu 0.1
    method.device = GetParam();
    method.levels = {Level{30 * 2.0, 1, 1}};
    method.mu = 0.1;
    method.intensity = IntensityMap::Off;
    RestoreOptions ours = method;  // ct4d's coarse-to-fine levels
    ours.levels = RestoreOptions{}.levels;
    struct Run {
      const char* name;
      RestoreOptions o;
      double min_lung_ts, min_ts;
    };
    for (const Run& run : {Run{"method (one level of 30 voxels)", method, arc.min_lung_ts_method, -1.0},
                           Run{"ct4d (levels 60, 30, 15 mm)", ours, arc.min_lung_ts_ours, arc.min_ts_ours}}) {
      const RestoreResult r = restore(prior, y, run.o);
      for (float v : r.volume.data) ASSERT_TRUE(std::isfinite(v));
      const Scores s = score(r.volume, prior, truth);
      std::printf("%g-degree arc, %d views, %s: TS %.1f%% (the method's report: 64%% at 20 degrees, 96%% at 40), inside the "
                  "lungs %.1f%%, error added elsewhere %.2f of the prior's, lung Dice %.4f (prior %.4f); %d iterations, %s, "
                  "%.2f s, max |D| %.1f mm\n",
                  arc.deg, n, run.name, 100 * s.ts, 100 * s.ts_lungs, s.err_out, s.dice, s0.dice, r.summary.iterations,
                  to_string(r.summary.termination).c_str(), r.summary.seconds_total, r.summary.max_displacement_mm);
      EXPECT_GT(s.dice, s0.dice + 0.01) << arc.deg << " degrees, " << run.name;
      EXPECT_GE(s.ts_lungs, run.min_lung_ts) << arc.deg << " degrees, " << run.name;
      EXPECT_GE(s.ts, run.min_ts) << arc.deg << " degrees, " << run.name;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Devices, MethodExperiment, ::testing::Values(Device::Cpu, Device::Cuda), recon::test::device_name);

}  // namespace
}  // namespace ct4d::restore::test

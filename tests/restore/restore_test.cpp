// The restore on small analytic problems, over every backend: the gradient of the cost
// against central finite differences, recovery of a known motion, a phase equal to the
// prior, hard cases (few views, short arc, extreme weights, a flat prior, brighter data),
// CPU against CUDA.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <random>
#include <string>
#include <thread>

#include "ct4d/core/errors.hpp"
#include "ct4d/recon.hpp"
#include "ct4d/restore.hpp"
#include "bspline.hpp"
#include "engine.hpp"
#include "recon_test_util.hpp"
#include "solver.hpp"

namespace ct4d::restore::test {
namespace {

using recon::test::make_scan;
using recon::test::ncc;
using recon::test::rmse;

/// A body with a lung-like cavity and a dense nodule inside it; `dz` moves the cavity's
/// base and the nodule along z (mm), like breathing.
/// Adds an ellipsoid (centre, semi-axes in mm, mu in 1/mm) to p.
void add_ellipsoid(phantom::AnalyticPhantom& p, Vec3 c, Vec3 a, double mu) {
  phantom::Shape s;
  s.centre_mm = c;
  s.semi_axes_mm = a;
  s.mu_per_mm = mu;
  p.add(s);
}

phantom::AnalyticPhantom chest(double dz) {
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 c, Vec3 a, double mu) { add_ellipsoid(p, c, a, mu); };
  add({0, 0, 0}, {26, 22, 40}, 0.0195);                   // body, static
  add({-8, 0, 2 - 0.5 * dz}, {11, 12, 16 + 0.5 * dz}, -0.0156);  // cavity, base moves with dz
  add({-8, 1, 4 - dz}, {5, 5, 5}, 0.0195);                // nodule inside the cavity
  add({12, -4, 0}, {5, 6, 12}, 0.01);                     // a static dense part
  return p;
}

Volume grid() { return Volume::centred(26, 24, 22, {2.5, 2.5, 2.5}); }

Volume voxelised(const phantom::AnalyticPhantom& p) {
  Volume v = grid();
  phantom::voxelise(p, v, 3);
  return v;
}

ProjectionStack views(const phantom::AnalyticPhantom& p, int n = 24, double arc = 360, bool full = true) {
  ProjectionStack s = make_scan(n, arc, 48, 24, 2.4, 0.0, 10.0, full);
  phantom::project(p, s);
  return s;
}

class RestoreBackend : public ::testing::TestWithParam<Device> {
 protected:
  void SetUp() override { CT4D_SKIP_WITHOUT(GetParam()); }
  RestoreOptions options() const {
    RestoreOptions o;
    o.device = GetParam();
    o.levels = {Level{20, 1, 1}};
    return o;
  }
};

std::unique_ptr<detail::Engine> engine(Device d, const detail::LevelProblem& p) {
  return d == Device::Cuda ? detail::make_cuda_engine(p, 0) : detail::make_cpu_engine(p);
}

detail::LevelProblem problem(double h_mm = 15) {
  detail::LevelProblem p;
  p.prior = voxelised(chest(0));
  p.views = views(chest(4));
  p.weights = detail::data_weights(p.views, p.prior, nullptr);
  std::array<int, 3> n{};
  for (int a = 0; a < 3; ++a) n[a] = detail::control_count(p.prior.size[a], p.prior.spacing_mm[a], h_mm);
  p.control = detail::make_control_grid(p.prior, h_mm, {0, 0, 0}, n);
  return p;
}

double total(const detail::Terms& t, const detail::Weights& w) { return w.data * t.data + w.tv * t.tv + w.bending * t.bending; }

std::vector<float> random_coefficients(std::size_t n, unsigned seed, float amp) {
  std::mt19937 g(seed);
  std::uniform_real_distribution<float> u(-amp, amp);
  std::vector<float> v(n);
  for (auto& x : v) x = u(g);
  return v;
}

/// Directional derivative g . v of the cost against (E(phi + e v) - E(phi - e v)) / 2e.
double gradient_error(detail::Engine& e, const detail::Weights& w, const std::vector<float>& phi, const std::vector<float>& v,
                      double eps, double* analytic) {
  e.upload(0, phi);
  e.cost(0, w.tv != 0, w.bending != 0);
  e.gradient(w, 1);
  if (v.empty()) {  // along the gradient, scaled to move the largest coefficient 1 mm
    e.zero(4);
    e.add_scaled(2, 4, 1.0 / e.max_abs(1), 1);
  } else {
    e.upload(2, v);
  }
  const double an = e.dot(1, 2);
  e.add_scaled(3, 0, eps, 2);
  const double ep = total(e.cost(3, w.tv != 0, w.bending != 0), w);
  e.add_scaled(3, 0, -eps, 2);
  const double em = total(e.cost(3, w.tv != 0, w.bending != 0), w);
  *analytic = an;
  return std::abs(an - (ep - em) / (2 * eps)) / std::abs(an);
}

// The contract: the gradient matches central finite differences to 1e-3 relative on
// random coefficients: each term alone and all together along the gradient itself, and
// the whole cost along random directions (a random direction sees a smaller derivative,
// so float rounding in the cost takes more of the difference: step 3e-3 mm balances it
// against the kinks of the trilinear warp).
TEST_P(RestoreBackend, GradientMatchesFiniteDifferences) {
  auto p = problem();
  auto e = engine(GetParam(), p);
  e->zero(0);
  const auto t0 = e->cost(0, true, true);
  const auto phi = random_coefficients(e->size(), 3, 1.5f);
  const detail::Weights all{1.0 / t0.data, 0.1 / t0.tv, 1.0};
  for (auto w : {detail::Weights{1.0 / t0.data, 0, 0}, detail::Weights{0, 0.1 / t0.tv, 0}, detail::Weights{0, 0, 1.0}, all}) {
    double an = 0;
    const double err = gradient_error(*e, w, phi, {}, 1e-3, &an);
    ASSERT_GT(std::abs(an), 1e-9);
    EXPECT_LT(err, 1e-3) << "weights " << w.data << " " << w.tv << " " << w.bending;
  }
  for (unsigned s = 0; s < 3; ++s) {
    double an = 0;
    const double err = gradient_error(*e, all, phi, random_coefficients(e->size(), 10 + s, 1.f), 3e-3, &an);
    ASSERT_GT(std::abs(an), 1e-9);
    EXPECT_LT(err, 1e-3) << "random direction " << s;
  }
}

// The contract for the mass-preserving warp (f = (f0 o phi) det(D phi)). Over a uniform
// prior f is c det(D phi), a polynomial in the coefficients with no trilinear kinks: the
// Jacobian's part of the gradient alone (the transposed differences of the field's
// cofactors) matches central differences to 2e-4 along the gradient and random
// directions. Over the chest, along the gradient to 1e-3, and coefficient by coefficient
// (every 7th) within 2e-3 of the largest component. (Along random directions over the
// chest the trilinear kinks and float rounding leave 2e-3 for the mass-preserving warp
// and 1e-3 for the plain one: their sums cancel more.)
TEST_P(RestoreBackend, MassPreservingGradientMatchesFiniteDifferences) {
  auto flat = problem();
  flat.mass_preserving = true;
  std::fill(flat.prior.data.begin(), flat.prior.data.end(), 0.02f);
  auto p = problem();
  p.mass_preserving = true;
  for (auto* q : {&flat, &p}) {
    const bool uniform = q == &flat;
    const char* what = uniform ? "uniform prior" : "chest";
    auto e = engine(GetParam(), *q);
    e->zero(0);
    const auto t0 = e->cost(0, true, true);
    const auto phi = random_coefficients(e->size(), 3, 1.5f);
    const detail::Weights all{1.0 / t0.data, 0.1 / t0.tv, 1.0};
    for (auto w : {detail::Weights{1.0 / t0.data, 0, 0}, detail::Weights{0, 0.1 / t0.tv, 0}, all}) {
      double an = 0;
      const double err = gradient_error(*e, w, phi, {}, 1e-3, &an);
      ASSERT_GT(std::abs(an), 1e-9);
      EXPECT_LT(err, uniform ? 2e-4 : 1e-3) << what << ", weights " << w.data << " " << w.tv;
    }
    if (uniform) {
      for (unsigned s = 0; s < 3; ++s) {
        double an = 0;
        const double err = gradient_error(*e, all, phi, random_coefficients(e->size(), 10 + s, 1.f), 3e-3, &an);
        ASSERT_GT(std::abs(an), 1e-9);
        EXPECT_LT(err, 2e-4) << what << ", random direction " << s;
      }
      continue;
    }
    const detail::Weights wd{1.0 / t0.data, 0, 0};
    e->upload(0, phi);
    e->cost(0, false, false);
    e->gradient(wd, 1);
    const auto g = e->download(1);
    double gmax = 0, worst = 0;
    for (float v : g) gmax = std::max(gmax, double(std::abs(v)));
    for (std::size_t c = 0; c < g.size(); c += 7) {
      const double eps = 1e-2;
      auto a = phi, b = phi;
      a[c] += static_cast<float>(eps);
      b[c] -= static_cast<float>(eps);
      e->upload(3, a);
      const double ea = wd.data * e->cost(3, false, false).data;
      e->upload(3, b);
      const double eb = wd.data * e->cost(3, false, false).data;
      worst = std::max(worst, std::abs((ea - eb) / (2 * eps) - g[c]) / gmax);
    }
    std::printf("chest, coefficient by coefficient: worst error %.2e of the largest component\n", worst);
    EXPECT_LT(worst, 2e-3);
  }
}

// The mass-preserving warp keeps a compact body's sum under a field that compresses it
// by a fifth along z near its centre (each sample weighted by the volume it came from):
// within 1%, where the plain warp, which stretches it, adds 8.7%.
TEST_P(RestoreBackend, MassPreservingWarpKeepsTheSum) {
  double sums[2] = {0, 0}, s0 = 0;
  for (bool mass : {false, true}) {
    auto p = problem();
    p.mass_preserving = mass;
    phantom::AnalyticPhantom blob;
    add_ellipsoid(blob, {0, 0, 0}, {7, 7, 7}, 0.02);
    p.prior = voxelised(blob);
    auto e = engine(GetParam(), p);
    std::vector<float> c(e->size(), 0.f);
    const auto& g = p.control;
    for (int z = 0; z < g.n[2]; ++z)
      for (int y = 0; y < g.n[1]; ++y)
        for (int x = 0; x < g.n[0]; ++x) {
          const double dx = x - 0.5 * (g.n[0] - 1), dy = y - 0.5 * (g.n[1] - 1), dz = z - 0.5 * (g.n[2] - 1);
          const double envelope = std::exp(-(dx * dx + dy * dy + dz * dz) / 2.0);
          c[2 * g.points() + static_cast<std::size_t>(x + g.n[0] * (y + g.n[1] * z))] =
              static_cast<float>(-0.2 * dz * g.h_mm[2] * envelope);  // D_z about -0.2 z near the centre
        }
    e->upload(0, c);
    e->warp(0);
    const Volume f = e->warped();
    s0 = 0;
    sums[mass] = 0;
    for (std::size_t q = 0; q < f.voxel_count(); ++q) s0 += p.prior.data[q], sums[mass] += f.data[q];
  }
  std::printf("sum: prior %.4f, plain warp %+.3f%%, mass preserving %+.3f%%\n", s0, 100 * (sums[0] / s0 - 1), 100 * (sums[1] / s0 - 1));
  EXPECT_GT(sums[0] / s0, 1.05);
  EXPECT_NEAR(sums[1] / s0, 1.0, 0.01);
}

// A known motion (cavity base and nodule 4 mm along z) is recovered from the static
// prior: the restored image is closer to the truth than the prior on NCC and RMSE, and
// the field moves the nodule by about 4 mm.
TEST_P(RestoreBackend, RecoversKnownMotion) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  RestoreOptions o = options();
  o.lambda = 0.1;
  const RestoreResult r = restore(prior, views(chest(4)), o);
  const auto idx = recon::test::roi(truth, 24, 25);
  const double ncc_prior = ncc(prior.data, truth.data, idx), ncc_rest = ncc(r.volume.data, truth.data, idx);
  const double rmse_prior = rmse(prior.data, truth.data, idx), rmse_rest = rmse(r.volume.data, truth.data, idx);
  EXPECT_GT(ncc_rest, ncc_prior + 0.5 * (1 - ncc_prior)) << "prior " << ncc_prior << " restored " << ncc_rest;
  EXPECT_LT(rmse_rest, 0.7 * rmse_prior);
  EXPECT_LT(r.summary.final_data, 0.5 * r.summary.initial_data);
  // The nodule's centre (-8, 1, 0) in the phase sits at (-8, 1, 4) in the prior: D_z = +4.
  const Vec3 ci = prior.continuous_index({-8, 1, 0});
  const std::size_t q = prior.index(std::lround(ci[0]), std::lround(ci[1]), std::lround(ci[2]));
  EXPECT_NEAR(r.displacement[3 * q + 2], 4.0, 1.0);
  EXPECT_NEAR(r.displacement[3 * q + 0], 0.0, 1.0);
  EXPECT_FALSE(r.summary.history.empty());
  EXPECT_EQ(r.summary.level_iterations.size(), 1u);
}

// Views that are the prior's own projections (with noise): no motion is invented and the
// solver stops on the data floor.
TEST_P(RestoreBackend, PhaseEqualToPriorStopsOnTheDataFloor) {
  const Volume prior = voxelised(chest(0));
  ProjectionStack y = make_scan(24, 360, 48, 24, 2.4, 0.0, 10.0);
  recon::ProjectorOptions po;
  po.device = Device::Cpu;
  recon::make_projector(po)->forward(prior, y);
  std::mt19937 g(5);
  std::normal_distribution<float> n(0.f, 1e-2f);
  for (auto& v : y.data) v += n(g);
  RestoreOptions o = options();
  o.refine_iterations = 20;
  const RestoreResult r = restore(prior, y, o);
  EXPECT_EQ(r.summary.termination, Termination::DataFloor) << to_string(r.summary.termination);
  EXPECT_LT(r.summary.max_displacement_mm, 1.0);
  EXPECT_NEAR(r.summary.noise_sigma, 1e-2, 2e-3);  // the estimator itself, within 20%
  // Nor does the image refinement fit the noise: it stops on the floor before a step.
  EXPECT_EQ(r.summary.refine_termination, Termination::DataFloor) << to_string(r.summary.refine_termination);
  EXPECT_EQ(r.summary.refine_iterations, 0);
}

// Hard cases: each stops cleanly with a reason, never NaN, never worse on the data than
// the prior it started from.
TEST_P(RestoreBackend, HardCasesStopCleanly) {
  const auto moved = chest(4);
  struct Case {
    const char* name;
    ProjectionStack y;
    Volume prior;
    double mu, lambda;
  };
  std::vector<Case> cases;
  cases.push_back({"5 views", views(moved, 5), voxelised(chest(0)), 0.05, 1});
  cases.push_back({"20-degree arc", views(moved, 12, 20, false), voxelised(chest(0)), 0.05, 1});
  cases.push_back({"mu = 0", views(moved), voxelised(chest(0)), 0, 1});
  cases.push_back({"mu = 10", views(moved), voxelised(chest(0)), 10, 1});
  cases.push_back({"lambda = 0", views(moved), voxelised(chest(0)), 0.05, 0});
  Volume flat = grid();
  flat.data.assign(flat.voxel_count(), 0.0195f);
  cases.push_back({"flat prior (zero gradient at the start)", views(moved), flat, 0.05, 1});
  Volume zero = grid();
  zero.data.assign(zero.voxel_count(), 0.f);
  cases.push_back({"empty prior", views(moved), zero, 0.05, 1});
  for (auto& c : cases) {
    RestoreOptions o = options();
    o.mu = c.mu;
    o.lambda = c.lambda;
    o.max_iterations = 15;
    o.refine_iterations = 5;
    o.refine_mu = c.mu;
    const RestoreResult r = restore(c.prior, c.y, o);
    for (float v : r.volume.data) ASSERT_TRUE(std::isfinite(v)) << c.name;
    for (float v : r.displacement) ASSERT_TRUE(std::isfinite(v)) << c.name;
    EXPECT_LE(r.summary.final_data, r.summary.initial_data * (1 + 1e-6)) << c.name;
    EXPECT_FALSE(to_string(r.summary.termination).empty());
    // The image refinement after it: never a worse fit than the warped prior it starts from.
    EXPECT_LE(r.summary.refine_final_data, r.summary.refine_initial_data * (1 + 1e-6)) << c.name;
    EXPECT_FALSE(to_string(r.summary.refine_termination).empty());
  }
}

/// Sliding motion: the lung's contents (a nodule, a vessel) move `dz` along z inside a
/// static lung and chest wall, with static ribs just outside the lung: the field is
/// discontinuous at the lung's boundary, which a smooth B-spline field cannot follow.
phantom::AnalyticPhantom sliding(double dz) {
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 c, Vec3 a, double mu) { add_ellipsoid(p, c, a, mu); };
  add({0, 0, 0}, {26, 22, 40}, 0.0195);           // body, static
  add({-6, 0, 0}, {13, 14, 24}, -0.0156);         // lung, static
  add({-6, 1, 4 - dz}, {5, 5, 5}, 0.0195);        // nodule, slides with dz
  add({-10, -5, -4 - dz}, {2.5, 2.5, 9}, 0.012);  // vessel, slides with dz
  for (double z : {-12.0, 0.0, 12.0}) add({-21.5, 0, z}, {2, 7, 2}, 0.03);  // ribs, static
  return p;
}

/// A taller chest (grid 26 x 24 x 48 at 2.5 mm, the body longer than it) whose
/// diaphragm, the lung's base, moves inferior by dz while the apex stays, the liver below
/// it moving with it; a nodule near the base moves 0.8 dz.
phantom::AnalyticPhantom diaphragm(double dz) {
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 c, Vec3 a, double mu) { add_ellipsoid(p, c, a, mu); };
  add({0, 0, 0}, {26, 22, 90}, 0.0195);                                   // body, static, past the grid
  const double apex = 45, base = -15 - dz;
  add({-8, 0, 0.5 * (apex + base)}, {11, 12, 0.5 * (apex - base)}, -0.0156);  // lung
  add({-4, 0, base - 26}, {18, 16, 25}, 0.003);                            // liver, under the lung
  add({-8, 1, -5 - 0.8 * dz}, {5, 5, 5}, 0.0195);                         // nodule
  add({12, -4, 0}, {5, 6, 20}, 0.01);                                      // a static dense part
  return p;
}

// Hard cases against the truth: low dose (Poisson noise at I0 = 5e3 photons, a twentieth
// of a clinical 1e5), truncation (a detector narrower than the body), dead detector rows
// (read as NaN), large motion (12 mm, five voxels), a tiny mu, 5 views, a 20-degree arc,
// sliding motion at the lung's wall, an irregular breath (a sixth of the bin's views
// caught in a deep breath, 12 mm instead of 4), a prior 10% too dark, a 30 mm diaphragm
// excursion on a taller chest (over the default coarse-to-fine levels). Each stops
// cleanly, stays finite, lowers the data term and is never worse than the phase's own
// FDK inside the body (NCC against the truth), and better than the prior it started from.
TEST_P(RestoreBackend, HardCasesAreNeverWorseThanTheirFdk) {
  struct Case {
    std::string name;
    double dz = 4, mu = 0.05;
    int nu = 48, views = 24;
    double arc = 360;
    double i0 = 0;        // > 0: Poisson counts at this I0
    bool dead_rows = false;
    bool slide = false;   // the sliding phantom instead of the chest
    double outlier_dz = 0;  // > 0: every sixth view from this state instead of dz
    float prior_scale = 1;
    bool tall = false;    // the diaphragm phantom on its taller grid, restored over the default levels
  };
  std::vector<Case> cases(11);
  cases[0].name = "low dose (I0 5e3)", cases[0].i0 = 5e3;
  cases[1].name = "truncated (detector 45 mm at the isocentre, body 52 mm)", cases[1].nu = 28;
  cases[2].name = "dead rows 5, 11, 12", cases[2].dead_rows = true;
  cases[3].name = "large motion (12 mm)", cases[3].dz = 12;
  cases[4].name = "mu = 1e-4", cases[4].mu = 1e-4;
  cases[5].name = "5 views", cases[5].views = 5;
  cases[6].name = "20-degree arc (12 views)", cases[6].views = 12, cases[6].arc = 20;
  cases[7].name = "sliding motion (6 mm inside a static lung and ribs)", cases[7].slide = true, cases[7].dz = 6;
  cases[8].name = "irregular breath (every sixth view 12 mm deep)", cases[8].outlier_dz = 12;
  cases[9].name = "prior 10% too dark", cases[9].prior_scale = 0.9f;
  cases[10].name = "30 mm diaphragm motion, the nodule 24 mm (default levels 60, 30, 15 mm)", cases[10].tall = true, cases[10].dz = 30;
  std::mt19937 gen(11);
  for (const Case& c : cases) {
    auto model = [&](double dz) { return c.tall ? diaphragm(dz) : c.slide ? sliding(dz) : chest(dz); };
    const Volume g = c.tall ? Volume::centred(26, 24, 48, {2.5, 2.5, 2.5}) : grid();
    auto voxels = [&](double dz) {
      Volume v = g;
      phantom::voxelise(model(dz), v, 3);
      return v;
    };
    Volume prior = voxels(0);
    for (auto& v : prior.data) v *= c.prior_scale;
    const Volume truth = voxels(c.dz);
    ProjectionStack y = make_scan(c.views, c.arc, c.nu, c.tall ? 64 : 24, 2.4, 0.0, 10.0, c.arc >= 360);
    phantom::project(model(c.dz), y);
    if (c.outlier_dz > 0) {
      ProjectionStack deep = y;
      phantom::project(model(c.outlier_dz), deep);
      for (std::int64_t p = 0; p < y.count(); p += 6) std::copy(deep.view(p), deep.view(p) + y.nu() * y.nv(), y.view(p));
    }
    if (c.i0 > 0)
      for (auto& v : y.data) {
        std::poisson_distribution<long> counts(c.i0 * std::exp(-double(v)));
        v = static_cast<float>(-std::log(std::max<long>(1, counts(gen)) / c.i0));
      }
    if (c.dead_rows)
      for (std::int64_t p = 0; p < y.count(); ++p)
        for (int row : {5, 11, 12})
          for (std::int64_t i = 0; i < y.nu(); ++i) y.view(p)[row * y.nu() + i] = std::numeric_limits<float>::quiet_NaN();
    Volume fdk = g;
    recon::FdkOptions fo;
    fo.device = GetParam();
    recon::fdk(y, fdk, fo);
    RestoreOptions o = options();
    o.mu = c.mu;
    o.max_iterations = 25;
    if (c.tall) o.levels = RestoreOptions{}.levels, o.max_iterations = 40;
    const RestoreResult r = restore(prior, y, o);
    for (float v : r.volume.data) ASSERT_TRUE(std::isfinite(v)) << c.name;
    for (float v : r.displacement) ASSERT_TRUE(std::isfinite(v)) << c.name;
    const auto idx = recon::test::roi(truth, 22, c.tall ? 53 : 25);
    const double nr = ncc(r.volume.data, truth.data, idx), nf = ncc(fdk.data, truth.data, idx),
                 np = ncc(prior.data, truth.data, idx);
    const double er = rmse(r.volume.data, truth.data, idx), ep = rmse(prior.data, truth.data, idx);
    std::printf("%s: NCC restored %.4f, phase FDK %.4f, prior %.4f; RMSE restored %.5f, prior %.5f /mm; %d iterations, %s\n",
                c.name.c_str(), nr, nf, np, er, ep, r.summary.iterations, to_string(r.summary.termination).c_str());
    if (c.tall) {  // the nodule's centre in the phase, (-8, 1, -29), lies 24 mm higher in the prior
      const Vec3 ci = prior.continuous_index({-8, 1, -5 - 0.8 * c.dz});
      const std::size_t q = prior.index(std::lround(ci[0]), std::lround(ci[1]), std::lround(ci[2]));
      EXPECT_NEAR(r.displacement[3 * q + 2], 0.8 * c.dz, 2.0) << c.name;
    }
    EXPECT_GE(nr, nf) << c.name;
    // Measured (CPU): restored 0.980-0.994, the prior 0.82-0.97, the phase FDK 0.40-0.64;
    // the sliding case recovers half of what the prior misses (0.986 against 0.969); the
    // 30 mm diaphragm 0.965 against its FDK's 0.934 and the prior's 0.790, the nodule's
    // displacement 24.6 mm for 24.
    EXPECT_GT(nr, np) << c.name;
    EXPECT_LT(er, ep) << c.name;
    EXPECT_LE(r.summary.final_data, r.summary.initial_data * (1 + 1e-6)) << c.name;
    EXPECT_FALSE(to_string(r.summary.termination).empty()) << c.name;
  }
}

// Data 10% brighter than the prior: the intensity map takes the scale before the warp.
TEST_P(RestoreBackend, IntensityMapTakesTheScale) {
  const Volume prior = voxelised(chest(0));
  ProjectionStack y = views(chest(0));
  for (auto& v : y.data) v *= 1.1f;
  RestoreOptions o = options();
  o.intensity = IntensityMap::Scale;
  const RestoreResult r = restore(prior, y, o);
  EXPECT_NEAR(r.summary.intensity_scale, 1.1, 0.02);
  EXPECT_LT(r.summary.max_displacement_mm, 1.5);
  o.intensity = IntensityMap::ScaleOffset;
  const RestoreResult r2 = restore(prior, y, o);
  EXPECT_NEAR(r2.summary.intensity_scale, 1.1, 0.05);
}

// Coarse to fine: a 40 mm level on a 2x downsampled image and 2x binned views, then 20 mm
// at full resolution: the result is as good as the single fine level.
TEST_P(RestoreBackend, CoarseToFineLevels) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  RestoreOptions o = options();
  o.lambda = 0.1;
  o.levels = {Level{40, 2, 2}, Level{20, 1, 1}};
  const RestoreResult r = restore(prior, views(chest(4)), o);
  ASSERT_EQ(r.summary.level_iterations.size(), 2u);
  EXPECT_GT(r.summary.level_iterations[0], 0);
  const auto idx = recon::test::roi(truth, 24, 25);
  EXPECT_GT(ncc(r.volume.data, truth.data, idx), ncc(prior.data, truth.data, idx));
  EXPECT_LT(r.summary.final_data, 0.5 * r.summary.initial_data);
}

// A finest level on a downsampled image and binned views: the field found there warps
// the prior at its own full resolution.
TEST_P(RestoreBackend, CoarseFinestLevelWarpsAtFullResolution) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  RestoreOptions o = options();
  o.lambda = 0.1;
  o.levels = {Level{20, 2, 2}};
  const RestoreResult r = restore(prior, views(chest(4)), o);
  ASSERT_TRUE(r.volume.same_grid(prior));
  ASSERT_EQ(r.displacement.size(), 3 * prior.voxel_count());
  const auto idx = recon::test::roi(truth, 24, 25);
  EXPECT_GT(ncc(r.volume.data, truth.data, idx), ncc(prior.data, truth.data, idx));
  EXPECT_EQ(r.summary.levels.at(0).image_downsample, 2);
  // patient_field off: the field planar along the index axes (the grid's direction is the
  // identity here: the same numbers), no interleaved copy.
  o.patient_field = false;
  const RestoreResult p = restore(prior, views(chest(4)), o);
  EXPECT_TRUE(p.displacement.empty());
  ASSERT_EQ(p.field_index_axes.size(), 3 * prior.voxel_count());
  EXPECT_NEAR(p.summary.max_displacement_mm, r.summary.max_displacement_mm, 0.05 * r.summary.max_displacement_mm + 0.05);
  const std::size_t nv = prior.voxel_count();
  double worst = 0;
  for (std::size_t q = 0; q < nv; ++q)
    for (int c = 0; c < 3; ++c) worst = std::max(worst, std::abs(double(p.field_index_axes[c * nv + q]) - r.displacement[3 * q + c]));
  EXPECT_LT(worst, GetParam() == Device::Cpu ? 1e-4 : 0.5) << "planar against interleaved (mm)";
}

// The summary's parts: the host's set-up and result leave out the kernels they run
// (counted in the kernels' parts), so that none is negative and all of them add up to at
// most the total. With no iteration to run the solver's own host work is next to
// nothing: a part counted twice (the initial cost's kernels in the set-up, the full
// resolution warp's in the result) takes the sum past the total.
TEST_P(RestoreBackend, SummaryPartsAddUpToTheTotal) {
  const Volume prior = voxelised(chest(0));
  RestoreOptions o = options();
  o.levels = {Level{20, 2, 2}};
  for (const int iterations : {0, 3}) {
    o.max_iterations = iterations;
    const RestoreResult r = restore(prior, views(chest(4)), o);
    const RestoreSummary& m = r.summary;
    const double parts[] = {m.seconds_setup,   m.seconds_levels,  m.seconds_result,  m.seconds_warp,
                            m.seconds_forward, m.seconds_adjoint, m.seconds_bspline, m.seconds_tv};
    double sum = 0;
    for (const double v : parts) {
      EXPECT_GE(v, 0.0) << iterations << " iterations";
      sum += v;
    }
    EXPECT_LE(sum, m.seconds_total) << iterations << " iterations: set-up " << m.seconds_setup << ", result " << m.seconds_result
                                    << ", kernels " << sum - m.seconds_setup - m.seconds_levels - m.seconds_result;
  }
}

// Model only where motion is: with active control points, those the data do not pull
// stay frozen (exactly zero from a zero start), fewer coefficients move, and the motion
// is recovered about as well as with every control point free.
TEST_P(RestoreBackend, ActiveControlPointsFreezeStaticAnatomy) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  const ProjectionStack y = views(chest(4));
  RestoreOptions o = options();
  o.lambda = 0.1;
  o.levels = {Level{10, 1, 1}};
  const RestoreResult all = restore(prior, y, o);
  o.active_threshold = 0.15;
  const RestoreResult act = restore(prior, y, o);
  ASSERT_EQ(act.summary.level_active.size(), 1u);
  const int total = act.summary.level_coefficients[0], active = act.summary.level_active[0];
  EXPECT_EQ(all.summary.level_active[0], total);
  EXPECT_LT(active, total * 3 / 4) << active << " of " << total;
  EXPECT_GT(active, 0);
  int moved = 0;
  for (float c : act.coefficients) moved += c != 0.f;
  EXPECT_LE(moved, active);
  const auto idx = recon::test::roi(truth, 24, 25);
  const double n_prior = ncc(prior.data, truth.data, idx), n_all = ncc(all.volume.data, truth.data, idx),
               n_act = ncc(act.volume.data, truth.data, idx);
  EXPECT_GT(n_act, n_prior + 0.5 * (1 - n_prior)) << "prior " << n_prior << " active " << n_act;
  EXPECT_GT(n_act, n_all - 0.01) << "all " << n_all << " active " << n_act;
  std::printf("active %d of %d coefficients: NCC prior %.4f, all %.4f (%.2f s), active %.4f (%.2f s)\n", active, total, n_prior,
              n_all, all.summary.seconds_total, n_act, act.summary.seconds_total);
}

// The target window (region-of-interest mode): the first level moves the whole field,
// the finer one only the control points near the nodule, in a window centred where the
// coarse field puts the nodule in the phase (4 mm below its place in the prior). The
// nodule's motion is recovered as well as with every point free, with far fewer
// coefficients.
TEST_P(RestoreBackend, TargetWindowFollowsTheTarget) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  const ProjectionStack y = views(chest(4));
  RestoreOptions o = options();
  o.lambda = 0.1;
  o.levels = {Level{20, 1, 1}, Level{10, 1, 1}};
  const RestoreResult all = restore(prior, y, o);
  o.target_mm = {-8, 1, 4};  // the nodule's centre in the prior
  o.target_radius_mm = 8;
  const RestoreResult win = restore(prior, y, o);
  ASSERT_EQ(win.summary.level_target_mm.size(), 2u);
  const Vec3 c = win.summary.level_target_mm[1];
  EXPECT_NEAR(c[0], -8, 1.0);
  EXPECT_NEAR(c[2], 0, 1.5) << "the window follows the nodule to the phase";
  const int total = win.summary.level_coefficients[1], active = win.summary.level_active[1];
  EXPECT_EQ(win.summary.level_active[0], win.summary.level_coefficients[0]) << "the first level is whole";
  EXPECT_LT(active, total / 2) << active << " of " << total;
  EXPECT_GT(active, 0);
  // Around the nodule (a 9 mm ball about its phase centre (-8, 1, 0)).
  std::vector<std::size_t> near;
  for (std::int64_t k = 0; k < truth.size[2]; ++k)
    for (std::int64_t j = 0; j < truth.size[1]; ++j)
      for (std::int64_t i = 0; i < truth.size[0]; ++i) {
        const Vec3 w = truth.world(double(i), double(j), double(k));
        if ((w[0] + 8) * (w[0] + 8) + (w[1] - 1) * (w[1] - 1) + w[2] * w[2] < 81) near.push_back(truth.index(i, j, k));
      }
  const double n_prior = ncc(prior.data, truth.data, near), n_all = ncc(all.volume.data, truth.data, near),
               n_win = ncc(win.volume.data, truth.data, near);
  std::printf("target window: %d of %d coefficients at the finer level; NCC about the nodule: prior %.4f, all %.4f (%.2f s), "
              "window %.4f (%.2f s); window centre (%.1f, %.1f, %.1f) mm\n",
              active, total, n_prior, n_all, all.summary.seconds_total, n_win, win.summary.seconds_total, c[0], c[1], c[2]);
  EXPECT_GT(n_win, n_prior + 0.5 * (1 - n_prior));
  EXPECT_GT(n_win, n_all - 0.01);
  const Vec3 ci = prior.continuous_index({-8, 1, 0});
  const std::size_t q = prior.index(std::lround(ci[0]), std::lround(ci[1]), std::lround(ci[2]));
  EXPECT_NEAR(win.displacement[3 * q + 2], 4.0, 1.0);
}

// Non-finite view pixels are left out of the data term (and counted), not propagated.
TEST_P(RestoreBackend, NonFinitePixelsAreLeftOut) {
  const Volume prior = voxelised(chest(0));
  ProjectionStack y = views(chest(4));
  const ProjectionStack clean = y;
  for (std::size_t i = 0; i < y.data.size(); i += 97) y.data[i] = std::numeric_limits<float>::quiet_NaN();
  const RestoreResult r = restore(prior, y, options());
  for (float v : r.volume.data) ASSERT_TRUE(std::isfinite(v));
  const RestoreResult c = restore(prior, clean, options());
  EXPECT_GT(r.summary.rays_excluded, c.summary.rays_excluded);
}

std::unique_ptr<detail::Engine> image_engine(Device d, const detail::ImageProblem& p) {
  return d == Device::Cuda ? detail::make_cuda_image_engine(p, 0) : detail::make_cpu_image_engine(p);
}

/// The chest at `dz` averaged over its positions from dz - 4 to dz + 4 mm (nine of them):
/// a prior blurred by the motion as a full-scan FDK is.
Volume motion_blurred(double dz, int half = 4) {
  Volume v = grid();
  v.data.assign(v.voxel_count(), 0.f);
  const float n = static_cast<float>(2 * half + 1);
  for (int s = -half; s <= half; ++s) {
    const Volume one = voxelised(chest(dz + s));
    for (std::size_t q = 0; q < v.data.size(); ++q) v.data[q] += one.data[q] / n;
  }
  return v;
}

/// The image refinement's problem: the motion-blurred chest as the start, the views of
/// the chest at rest.
detail::ImageProblem image_problem() {
  detail::ImageProblem p;
  p.start = motion_blurred(0);
  p.views = views(chest(0));
  p.weights = detail::data_weights(p.views, p.start, nullptr);
  p.tv_eta = 1e-6;
  return p;
}

// The contract of the image refinement's engine (the unknowns are the voxels): its
// gradient matches central finite differences to 1e-3 relative, each term alone (data,
// TV, the pull to the start image) and all together, along the gradient and along random
// directions, at a random image near the start.
TEST_P(RestoreBackend, ImageGradientMatchesFiniteDifferences) {
  const auto p = image_problem();
  auto e = image_engine(GetParam(), p);
  ASSERT_EQ(e->size(), p.start.voxel_count());
  std::vector<float> f(p.start.data.begin(), p.start.data.end());
  const auto noise = random_coefficients(f.size(), 7, 2e-3f);
  for (std::size_t q = 0; q < f.size(); ++q) f[q] += noise[q];
  e->upload(0, f);
  const auto t0 = e->cost(0, true, true);
  ASSERT_GT(t0.data, 0);
  ASSERT_GT(t0.bending, 0);
  const detail::Weights all{1.0 / t0.data, 0.1 / t0.tv, 1.0 / t0.bending};
  for (auto w : {detail::Weights{1.0 / t0.data, 0, 0}, detail::Weights{0, 0.1 / t0.tv, 0}, detail::Weights{0, 0, 1.0 / t0.bending}, all}) {
    double an = 0;
    const double err = gradient_error(*e, w, f, {}, 1e-4, &an);  // the largest voxel moves 1e-4 / mm
    ASSERT_GT(std::abs(an), 1e-12);
    EXPECT_LT(err, 1e-3) << "weights " << w.data << " " << w.tv << " " << w.bending;
  }
  for (unsigned s = 0; s < 3; ++s) {
    double an = 0;
    const double err = gradient_error(*e, all, f, random_coefficients(e->size(), 20 + s, 1.f), 1e-4, &an);
    ASSERT_GT(std::abs(an), 1e-12);
    EXPECT_LT(err, 1e-3) << "random direction " << s;
  }
  EXPECT_TRUE(e->field().empty());
  // With part or all of the TV taken on the change from the start image (prior-image
  // compressed sensing's alpha): the TV term alone and all terms together.
  for (double alpha : {0.5, 1.0}) {
    auto pa = p;
    pa.prior_tv = alpha;
    auto ea = image_engine(GetParam(), pa);
    ea->upload(0, f);
    const auto ta = ea->cost(0, true, true);
    ASSERT_GT(ta.tv, 0);
    EXPECT_GT(std::abs(ta.tv - t0.tv), 1e-3 * t0.tv) << "alpha " << alpha << " left the TV term as it was";
    for (auto w : {detail::Weights{0, 0.1 / ta.tv, 0}, detail::Weights{1.0 / ta.data, 0.1 / ta.tv, 1.0 / ta.bending}}) {
      double an = 0;
      const double err = gradient_error(*ea, w, f, {}, 1e-4, &an);
      ASSERT_GT(std::abs(an), 1e-12);
      EXPECT_LT(err, 1e-3) << "alpha " << alpha << " weights " << w.data << " " << w.tv << " " << w.bending;
    }
  }
}

// The image refinement against the limit of a warp: a prior blurred by the motion (the
// chest averaged over 16 mm of its travel) restored onto 48 views of the chest at rest.
// The warp can move the blurred edges but not sharpen them; the refinement, started at
// the warped prior, takes the views' sharper edges and gets nearer the truth (NCC: a
// third of the way to 1 at least; RMSE down by a fifth), fits the views better, stops
// with a reason and stays finite. (The analytic views hold what no voxel model does: the
// voxelised truth itself fits them at half the warped prior's data term, so the
// refinement stops on its iterations, not on the noise floor.)
TEST_P(RestoreBackend, ImageRefinementSharpensAMotionBlurredPrior) {
  const Volume prior = motion_blurred(0, 8), truth = voxelised(chest(0));
  const ProjectionStack y = views(chest(0), 48);
  RestoreOptions o = options();
  o.max_iterations = 10;
  o.refine_iterations = 0;
  const RestoreResult warped = restore(prior, y, o);
  o.refine_iterations = 10;
  o.refine_mu = 1;
  const RestoreResult refined = restore(prior, y, o);
  o.refine_holdout = true;
  const RestoreResult held = restore(prior, y, o);
  const auto idx = recon::test::roi(truth, 24, 25);
  const double n_prior = ncc(prior.data, truth.data, idx), n_warp = ncc(warped.volume.data, truth.data, idx),
               n_ref = ncc(refined.volume.data, truth.data, idx);
  const double r_warp = rmse(warped.volume.data, truth.data, idx), r_ref = rmse(refined.volume.data, truth.data, idx);
  EXPECT_GT(n_ref, n_warp + 0.3 * (1 - n_warp)) << "prior " << n_prior << " warped " << n_warp << " refined " << n_ref;
  EXPECT_LT(r_ref, 0.8 * r_warp) << "warped " << r_warp << " refined " << r_ref;
  EXPECT_EQ(refined.summary.refine_iterations, 10);
  EXPECT_EQ(refined.summary.refine_termination, Termination::IterationLimit);
  EXPECT_TRUE(refined.summary.refine_kept);
  EXPECT_EQ(refined.summary.refine_check_start, 0);  // no hold-out by default
  // With the hold-out: the views held out of the step (every 8th) are predicted better
  // than by the warp, and the image is kept, near the one solved on every view.
  EXPECT_TRUE(held.summary.refine_kept);
  EXPECT_GT(held.summary.refine_check_start, 0);
  EXPECT_LT(held.summary.refine_check_end, 0.8 * held.summary.refine_check_start);
  EXPECT_GT(ncc(held.volume.data, truth.data, idx), n_warp + 0.3 * (1 - n_warp));
  EXPECT_LT(refined.summary.refine_final_data, 0.5 * refined.summary.refine_initial_data);
  EXPECT_EQ(warped.summary.refine_iterations, 0);
  for (float v : refined.volume.data) ASSERT_TRUE(std::isfinite(v));
  EXPECT_GT(refined.summary.seconds_refine, 0);
}

// A sharp prior (the chest voxelised at rest, as a planning CT is) restored onto noisy
// views of the chest breathed 4 mm on: the image step with its TV on the image alone takes
// the views' noise into voxels the warp already had right; with the TV on the change from
// the warped prior (refine_prior_tv 1) it pays for every change it makes and stays nearer
// the truth (RMSE and NCC inside the body), and still fits the views better than the warp.
TEST_P(RestoreBackend, ImageStepWithTheChangesTvKeepsASharpPrior) {
  const Volume prior = voxelised(chest(0)), truth = voxelised(chest(4));
  ProjectionStack y = views(chest(4), 48);
  std::mt19937 g(11);
  std::normal_distribution<float> n(0.f, 2e-2f);
  for (auto& v : y.data) v += n(g);
  RestoreOptions o = options();
  o.max_iterations = 20;
  o.refine_iterations = 20;
  o.refine_mu = 1;
  o.refine_prior_tv = 0;
  const RestoreResult image = restore(prior, y, o);
  o.refine_prior_tv = 1;
  const RestoreResult change = restore(prior, y, o);
  const auto idx = recon::test::roi(truth, 24, 25);
  const double r_img = rmse(image.volume.data, truth.data, idx), r_chg = rmse(change.volume.data, truth.data, idx);
  const double n_img = ncc(image.volume.data, truth.data, idx), n_chg = ncc(change.volume.data, truth.data, idx);
  EXPECT_LT(r_chg, 0.9 * r_img) << "TV of the image " << r_img << ", of the change " << r_chg;
  EXPECT_GT(n_chg, n_img) << "TV of the image " << n_img << ", of the change " << n_chg;
  EXPECT_GT(change.summary.refine_iterations, 0);
  EXPECT_TRUE(change.summary.refine_kept) << change.summary.notes;
  EXPECT_LT(change.summary.refine_final_data, change.summary.refine_initial_data);
  for (float v : change.volume.data) ASSERT_TRUE(std::isfinite(v));
}

// On a short arc the views do not determine the image: the refinement does not run (the
// summary says why), and the result is the warped prior, as with the step off. On the
// full circle of the same views' count it runs.
TEST_P(RestoreBackend, ImageRefinementSkipsAShortArc) {
  const Volume prior = motion_blurred(0, 8);
  RestoreOptions o = options();
  o.max_iterations = 5;
  o.refine_iterations = 5;
  const RestoreResult arc = restore(prior, views(chest(0), 24, 60, false), o);
  EXPECT_TRUE(arc.summary.refine_skipped_arc);
  EXPECT_NEAR(arc.summary.refine_arc_deg, 60.0, 1e-6);
  EXPECT_EQ(arc.summary.refine_iterations, 0);
  EXPECT_NE(arc.summary.notes.find("refine_min_arc_deg"), std::string::npos) << arc.summary.notes;
  o.refine_iterations = 0;
  const RestoreResult off = restore(prior, views(chest(0), 24, 60, false), o);
  EXPECT_EQ(arc.volume.data, off.volume.data);
  o.refine_iterations = 5;
  const RestoreResult full = restore(prior, views(chest(0), 24), o);
  EXPECT_FALSE(full.summary.refine_skipped_arc);
  EXPECT_NEAR(full.summary.refine_arc_deg, 360.0 * 23 / 24, 1.0);
  EXPECT_GT(full.summary.refine_iterations, 0);
}

// On an offset panel (half fan) the image step runs under its own limit,
// refine_iterations_half_fan, and TV weight, refine_mu_half_fan, and under
// refine_iterations and refine_mu where the panel is centred or those settings are -1
// (refine_iterations 0 is off on every panel); the summary names the limit and the weight
// it ran under.
TEST_P(RestoreBackend, ImageRefinementTakesItsHalfFanLimitOnAnOffsetPanel) {
  const Volume prior = motion_blurred(0, 8);
  RestoreOptions o = options();
  o.max_iterations = 3;
  o.refine_iterations = 2;
  o.refine_iterations_half_fan = 6;
  o.refine_mu_half_fan = 0.3;
  ProjectionStack offset = make_scan(24, 360, 48, 24, 2.4, 24.0, 10.0, true);
  phantom::project(chest(0), offset);
  EXPECT_TRUE(offset_panel(offset));
  const RestoreResult half = restore(prior, offset, o);
  EXPECT_EQ(half.summary.refine_iteration_limit, 6);
  EXPECT_GT(half.summary.refine_iterations, 2) << to_string(half.summary.refine_termination);
  EXPECT_LE(half.summary.refine_iterations, 6);
  EXPECT_DOUBLE_EQ(half.summary.refine_mu, 0.3);  // and its TV weight
  const ProjectionStack centred_views = views(chest(0), 24);
  EXPECT_FALSE(offset_panel(centred_views));
  const RestoreResult centred = restore(prior, centred_views, o);
  EXPECT_EQ(centred.summary.refine_iteration_limit, 2);
  EXPECT_LE(centred.summary.refine_iterations, 2);
  EXPECT_DOUBLE_EQ(centred.summary.refine_mu, o.refine_mu);
  // The half-fan TV weight reaches the step: a far larger one gives another image.
  RestoreOptions heavy = o;
  heavy.refine_mu_half_fan = 30;
  const RestoreResult smooth = restore(prior, offset, heavy);
  EXPECT_DOUBLE_EQ(smooth.summary.refine_mu, 30);
  EXPECT_GT(recon::test::rel_l2(smooth.volume.data, half.volume.data), 1e-3) << "refine_mu_half_fan 0.3 and 30 gave the same image";
  o.refine_iterations_half_fan = -1;
  o.refine_mu_half_fan = -1;
  const RestoreResult same = restore(prior, offset, o);
  EXPECT_EQ(same.summary.refine_iteration_limit, 2);
  EXPECT_LE(same.summary.refine_iterations, 2);
  EXPECT_DOUBLE_EQ(same.summary.refine_mu, o.refine_mu);
  // The step turned off is off on an offset panel too.
  o.refine_iterations = 0;
  o.refine_iterations_half_fan = 6;
  const RestoreResult off = restore(prior, offset, o);
  EXPECT_EQ(off.summary.refine_iteration_limit, 0);
  EXPECT_EQ(off.summary.refine_iterations, 0);
}

INSTANTIATE_TEST_SUITE_P(Devices, RestoreBackend, ::testing::Values(Device::Cpu, Device::Cuda), recon::test::device_name);

/// One level of 20 mm, five iterations, on `d`: a short restore for comparing runs.
RestoreOptions five_iterations(Device d) {
  RestoreOptions o;
  o.levels = {Level{20, 1, 1}};
  o.max_iterations = 5;
  o.device = d;
  return o;
}

// CPU and CUDA: the same cost and gradient at random coefficients, and the same restored
// volume after a few iterations. Budget: the projectors' forward sums round differently
// (the CUDA kernels sample by lerps, 1e-7 relative) and the CUDA back projection sums in
// fixed point (1e-6 relative), the reductions sum in another order (1e-7): 1e-5 on the terms and
// the gradient; the solver's trajectory then amplifies differences only through its
// line-search decisions, so the volumes are held to 1e-3 after 5 iterations.
TEST(RestoreCpuCuda, Agree) {
  CT4D_SKIP_WITHOUT(Device::Cuda);
  auto p = problem();
  auto c = engine(Device::Cpu, p), g = engine(Device::Cuda, p);
  const auto phi = random_coefficients(c->size(), 3, 1.5f);
  c->upload(0, phi);
  g->upload(0, phi);
  const auto tc = c->cost(0, true, true), tg = g->cost(0, true, true);
  EXPECT_NEAR(tg.data / tc.data, 1.0, 1e-5);
  EXPECT_NEAR(tg.tv / tc.tv, 1.0, 1e-5);
  EXPECT_NEAR(tg.bending / tc.bending, 1.0, 1e-5);
  const detail::Weights w{1.0 / tc.data, 0.1 / tc.tv, 1.0};
  c->gradient(w, 1);
  g->gradient(w, 1);
  const auto gc = c->download(1), gg = g->download(1);
  EXPECT_LT(recon::test::rel_l2(gg, gc), 1e-5);
  const Volume wc = c->warped(), wg = g->warped();
  EXPECT_LT(recon::test::rel_l2(wg.data, wc.data), 1e-6);

  // The image refinement's engines: cost and gradient at a random image.
  {
    const auto ip = image_problem();
    auto ic = image_engine(Device::Cpu, ip), ig = image_engine(Device::Cuda, ip);
    std::vector<float> f(ip.start.data.begin(), ip.start.data.end());
    const auto noise = random_coefficients(f.size(), 7, 2e-3f);
    for (std::size_t q = 0; q < f.size(); ++q) f[q] += noise[q];
    ic->upload(0, f);
    ig->upload(0, f);
    const auto ac = ic->cost(0, true, true), ag = ig->cost(0, true, true);
    EXPECT_NEAR(ag.data / ac.data, 1.0, 1e-5);
    EXPECT_NEAR(ag.tv / ac.tv, 1.0, 1e-5);
    EXPECT_NEAR(ag.bending / ac.bending, 1.0, 1e-5);
    const detail::Weights iw{1.0 / ac.data, 0.1 / ac.tv, 1.0 / ac.bending};
    ic->gradient(iw, 1);
    ig->gradient(iw, 1);
    EXPECT_LT(recon::test::rel_l2(ig->download(1), ic->download(1)), 1e-5);
    // Half of the TV on the change from the start image.
    auto ipa = ip;
    ipa.prior_tv = 0.5;
    auto jc = image_engine(Device::Cpu, ipa), jg = image_engine(Device::Cuda, ipa);
    jc->upload(0, f);
    jg->upload(0, f);
    const auto bc = jc->cost(0, true, false), bg = jg->cost(0, true, false);
    EXPECT_NEAR(bg.tv / bc.tv, 1.0, 1e-5);
    EXPECT_GT(std::abs(bc.tv - ac.tv), 1e-3 * ac.tv);
    jc->gradient(iw, 1);
    jg->gradient(iw, 1);
    EXPECT_LT(recon::test::rel_l2(jg->download(1), jc->download(1)), 1e-5);
  }

  const Volume prior = voxelised(chest(0));
  const ProjectionStack y = views(chest(4));
  RestoreOptions o = five_iterations(Device::Cpu);
  const RestoreResult rc = restore(prior, y, o);
  o.device = Device::Cuda;
  const RestoreResult rg = restore(prior, y, o);
  EXPECT_EQ(rg.summary.device, Device::Cuda);
  EXPECT_LT(recon::test::rel_l2(rg.volume.data, rc.volume.data), 1e-3);
  EXPECT_NEAR(rg.summary.final_data / rc.summary.final_data, 1.0, 1e-2);
}

// The CUDA restore is reproducible: its adjoint sums in 32-bit fixed point and its
// reductions in a fixed order, so the same phase restored twice gives the same volume,
// the same iterations and the same cost, bit for bit.
TEST(RestoreCuda, IsReproducible) {
  CT4D_SKIP_WITHOUT(Device::Cuda);
  const Volume prior = voxelised(chest(0));
  const ProjectionStack y = views(chest(4));
  const RestoreOptions o = five_iterations(Device::Cuda);
  const RestoreResult a = restore(prior, y, o), b = restore(prior, y, o);
  EXPECT_EQ(a.summary.iterations, b.summary.iterations);
  EXPECT_EQ(a.summary.final_data, b.summary.final_data);
  EXPECT_TRUE(a.volume.data == b.volume.data) << "relative L2 " << recon::test::rel_l2(a.volume.data, b.volume.data);
}

// Two GPUs in one process (one worker per GPU): two threads restoring the same phase at
// once, one on each device, give what device 0 gives alone (bit for bit since the back
// projection sums in fixed point; held to RestoreCpuCuda.Agree's budget).
// Skips unless two devices answer.
TEST(RestoreCuda, TwoGpusInOneProcess) {
  CT4D_SKIP_WITHOUT(Device::Cuda);
  if (cuda_info().device_count < 2) GTEST_SKIP() << "needs two CUDA devices, " << cuda_info().device_count << " answer";
  const Volume prior = voxelised(chest(0));
  const ProjectionStack y = views(chest(4));
  const RestoreOptions o = five_iterations(Device::Cuda);
  const RestoreResult alone = restore(prior, y, o);
  RestoreResult r0, r1;
  std::thread t0([&] { r0 = restore(prior, y, o); });
  std::thread t1([&] {
    RestoreOptions o1 = o;
    o1.device_index = 1;
    r1 = restore(prior, y, o1);
  });
  t0.join();
  t1.join();
  EXPECT_LT(recon::test::rel_l2(r0.volume.data, alone.volume.data), 1e-3);
  EXPECT_LT(recon::test::rel_l2(r1.volume.data, alone.volume.data), 1e-3) << "device 1";
  EXPECT_NEAR(r1.summary.final_data / alone.summary.final_data, 1.0, 1e-2);
}

// The data weights leave out rays that cross the volume's top or bottom face.
TEST(RestoreWeights, RaysThroughTheAxialFacesAreLeftOut) {
  ProjectionStack y = make_scan(4, 360, 40, 60, 2.4);
  std::int64_t used = 0;
  const auto w = detail::data_weights(y, grid(), &used);
  // Rows near the detector's centre see the volume through its sides, the outer rows
  // through its top and bottom (22 x 2.5 mm = 55 mm tall against 96 mm of detector at the
  // isocentre).
  const std::int64_t nu = 40;
  EXPECT_EQ(w[static_cast<std::size_t>(nu * 30 + 20)], 1.f);
  EXPECT_EQ(w[static_cast<std::size_t>(nu * 1 + 20)], 0.f);
  EXPECT_EQ(w[static_cast<std::size_t>(nu * 58 + 20)], 0.f);
  EXPECT_GT(used, 0);
  EXPECT_LT(used, static_cast<std::int64_t>(w.size()));
}

TEST(RestoreOptions, ValidateNamesTheField) {
  RestoreOptions o;
  o.levels = {Level{30, 1, 1}, Level{20, 1, 1}};
  try {
    o.validate();
    FAIL() << "accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("restore.levels.control_spacing_mm"), std::string::npos) << e.what();
  }
  o = RestoreOptions{};
  o.mu = -1;
  EXPECT_THROW(o.validate(), ConfigError);
  o = RestoreOptions{};
  o.armijo_beta = 1;
  EXPECT_THROW(o.validate(), ConfigError);
  EXPECT_EQ(parse_direction("fr"), Direction::FletcherReeves);
  EXPECT_THROW(parse_direction("cg"), ConfigError);
  EXPECT_EQ(parse_intensity_map("scale"), IntensityMap::Scale);
}

TEST(RestoreInput, InconsistentInputIsRefused) {
  Volume prior = voxelised(chest(0));
  ProjectionStack y = views(chest(0));
  y.data.resize(10);
  EXPECT_THROW(restore(prior, y, RestoreOptions{}), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::restore::test

namespace ct4d::restore::test {
namespace {

// invert_field: for a smooth field of up to 6 mm (its gradient below 0.5), x + U(x) is
// the point y with y + D(y) = x, to 0.05 mm inside the grid, on a grid that is not
// axis aligned with the patient.
TEST(InvertField, ComposesToTheIdentity) {
  Volume g = Volume::centred(30, 28, 26, {2.0, 2.5, 3.0});
  g.direction = {0, 1, 0, -1, 0, 0, 0, 0, 1};  // index x along -y, index y along +x
  g.origin_mm = {20, -30, -35};
  auto field = [](const Vec3& p) {
    return Vec3{2.0 * std::sin(p[1] / 15.0), 1.5 * std::cos(p[0] / 18.0), 6.0 * std::exp(-(p[0] * p[0] + p[1] * p[1]) / 800.0)};
  };
  std::vector<float> D(3 * g.voxel_count());
  for (std::int64_t k = 0; k < g.size[2]; ++k)
    for (std::int64_t j = 0; j < g.size[1]; ++j)
      for (std::int64_t i = 0; i < g.size[0]; ++i) {
        const Vec3 d = field(g.world(double(i), double(j), double(k)));
        for (int a = 0; a < 3; ++a) D[3 * g.index(i, j, k) + a] = static_cast<float>(d[a]);
      }
  const std::vector<float> U = invert_field(g, D);
  double worst = 0;
  for (std::int64_t k = 4; k < g.size[2] - 4; ++k)
    for (std::int64_t j = 4; j < g.size[1] - 4; ++j)
      for (std::int64_t i = 4; i < g.size[0] - 4; ++i) {
        const Vec3 x = g.world(double(i), double(j), double(k));
        const std::size_t q = g.index(i, j, k);
        const Vec3 y{x[0] + U[3 * q], x[1] + U[3 * q + 1], x[2] + U[3 * q + 2]};
        const Vec3 d = field(y);
        worst = std::max({worst, std::abs(y[0] + d[0] - x[0]), std::abs(y[1] + d[1] - x[1]), std::abs(y[2] + d[2] - x[2])});
      }
  EXPECT_LT(worst, 0.05) << "worst |y + D(y) - x| (mm)";
  EXPECT_THROW(invert_field(g, std::vector<float>(5)), InvalidArgument);
}


// stored_field: the field the restore writes lies on a coarser grid over the volume's box
// (same origin, far corner and direction), holds the model's exact value at each point,
// reads back trilinearly within the tolerance at every voxel (measured here again), and
// falls back to every voxel where nothing coarser is within it.
TEST(StoredField, CoarseGridOverTheSameBoxReadsBackWithinTolerance) {
  Volume g = Volume::centred(64, 60, 36, {0.5, 0.6, 1.0});
  g.direction = {0, 1, 0, -1, 0, 0, 0, 0, 1};
  g.origin_mm = {10, -12, -17};
  auto result_for = [&](double h_mm, unsigned seed, double amplitude) {
    RestoreResult r;
    r.control_spacing_mm = h_mm;
    for (int a = 0; a < 3; ++a) r.control_points[a] = detail::control_count(g.size[a], g.spacing_mm[a], h_mm);
    const std::size_t np = static_cast<std::size_t>(r.control_points[0]) * r.control_points[1] * r.control_points[2];
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-amplitude, amplitude);
    r.coefficients.resize(3 * np);
    for (auto& c : r.coefficients) c = u(rng);
    const std::vector<float> fi = evaluate_field(g, r.control_points, h_mm, r.coefficients);  // index axes, interleaved
    r.displacement.resize(fi.size());
    const Mat3& M = g.direction;
    for (std::size_t q = 0; q < g.voxel_count(); ++q)
      for (int row = 0; row < 3; ++row)
        r.displacement[3 * q + row] = static_cast<float>(M[3 * row] * fi[3 * q] + M[3 * row + 1] * fi[3 * q + 1] + M[3 * row + 2] * fi[3 * q + 2]);
    return r;
  };
  auto readback_error = [&](const StoredField& f, const RestoreResult& r) {
    double worst = 0;
    for (std::int64_t k = 0; k < g.size[2]; ++k)
      for (std::int64_t j = 0; j < g.size[1]; ++j)
        for (std::int64_t i = 0; i < g.size[0]; ++i) {
          const Vec3 c = f.grid.continuous_index(g.world(double(i), double(j), double(k)));
          const Vec3 v = field_at(f.grid, f.xyz, c);
          const std::size_t q = g.index(i, j, k);
          double e2 = 0;
          for (int a = 0; a < 3; ++a) e2 += (v[a] - r.displacement[3 * q + a]) * (v[a] - r.displacement[3 * q + a]);
          worst = std::max(worst, std::sqrt(e2));
        }
    return worst;
  };
  const RestoreResult smooth = result_for(15.0, 7, 4.0f);
  const StoredField f = stored_field(g, smooth, 2.0, 0.05);
  ASSERT_FALSE(f.full_grid);
  ASSERT_EQ(f.xyz.size(), 3 * f.grid.voxel_count());
  for (int a = 0; a < 3; ++a) {
    EXPECT_LE(f.grid.spacing_mm[a], 2.0 + 1e-9);
    EXPECT_GE(f.grid.spacing_mm[a], g.spacing_mm[a]);
    EXPECT_NEAR(f.grid.origin_mm[a], g.origin_mm[a], 1e-9);
    EXPECT_NEAR((f.grid.size[a] - 1) * f.grid.spacing_mm[a], (g.size[a] - 1) * g.spacing_mm[a], 1e-6) << "far corner, axis " << a;
  }
  for (int a = 0; a < 9; ++a) EXPECT_EQ(f.grid.direction[a], g.direction[a]);
  EXPECT_LT(f.grid.voxel_count() * 20, g.voxel_count()) << "the stored field is not much smaller";
  // The corners coincide with voxels: the model's exact value there.
  const std::size_t last = g.voxel_count() - 1, flast = f.grid.voxel_count() - 1;
  for (int a = 0; a < 3; ++a) {
    EXPECT_NEAR(f.xyz[a], smooth.displacement[a], 1e-4);
    EXPECT_NEAR(f.xyz[3 * flast + a], smooth.displacement[3 * last + a], 1e-4);
  }
  const double e = readback_error(f, smooth);
  EXPECT_LE(e, 0.05);
  EXPECT_NEAR(e, f.max_error_mm, 1e-4) << "the reported read-back error is the measured one";
  EXPECT_GT(e, 0.0);
  // The same field held planar along the index axes (RestoreOptions::patient_field off):
  // the same stored field.
  RestoreResult planar = smooth;
  planar.displacement.clear();
  planar.field_index_axes = FloatBuffer(3 * g.voxel_count());
  {
    const std::vector<float> fi = evaluate_field(g, smooth.control_points, 15.0, smooth.coefficients);
    for (std::size_t q = 0; q < g.voxel_count(); ++q)
      for (int c = 0; c < 3; ++c) planar.field_index_axes[c * g.voxel_count() + q] = fi[3 * q + c];
  }
  const StoredField fp = stored_field(g, planar, 2.0, 0.05);
  EXPECT_TRUE(fp.grid.same_grid(f.grid));
  EXPECT_NEAR(fp.max_error_mm, f.max_error_mm, 1e-5);
  ASSERT_EQ(fp.xyz.size(), f.xyz.size());
  for (std::size_t n = 0; n < f.xyz.size(); ++n) ASSERT_NEAR(fp.xyz[n], f.xyz[n], 1e-5) << n;
  const StoredField fpf = stored_field(g, planar, 0.0, 0.05);
  ASSERT_EQ(fpf.xyz.size(), smooth.displacement.size());
  for (std::size_t n = 0; n < fpf.xyz.size(); ++n) ASSERT_NEAR(fpf.xyz[n], smooth.displacement[n], 1e-5) << n;
  // A tolerance nothing coarser meets, or spacing 0: every voxel, the field itself.
  for (const StoredField& full : {stored_field(g, smooth, 2.0, 1e-7), stored_field(g, smooth, 0.0, 0.05)}) {
    EXPECT_TRUE(full.full_grid);
    EXPECT_TRUE(full.grid.same_grid(g));
    EXPECT_EQ(full.xyz, smooth.displacement);
  }
  // A field with fine detail (3 mm control spacing, large coefficients): the grid halves
  // until the read-back is within tolerance.
  const RestoreResult sharp = result_for(3.0, 11, 6.0f);
  const StoredField fs = stored_field(g, sharp, 4.0, 0.05);
  EXPECT_LE(readback_error(fs, sharp), 0.05 + 1e-6);
  EXPECT_LT(std::max({fs.grid.spacing_mm[0], fs.grid.spacing_mm[1], fs.grid.spacing_mm[2]}), 4.0 / 2 + 1e-9) << "no halving";
  EXPECT_THROW(stored_field(g, RestoreResult{}, 2.0, 0.05), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::restore::test

namespace ct4d::restore::test {
namespace {

/// An engine whose data term is the separable quadratic sum_i a_i (x_i - c_i)^2 (no
/// image, no projection): the solver alone, with every cost it asks for counted. A cost
/// at a point past `blow_up` from c is NaN (a trial the solver must reject).
class QuadraticEngine final : public detail::HostSlotEngine {
 public:
  QuadraticEngine(std::vector<double> a, std::vector<double> c) : HostSlotEngine(a.size()), a_(std::move(a)), c_(std::move(c)) {}
  double blow_up = std::numeric_limits<double>::infinity();
  int costs = 0;
  Device device() const override { return Device::Cpu; }
  std::array<double, 2> fit_intensity(bool) override { return {1, 0}; }
  void map_intensity(double, double) override {}
  detail::Terms cost(int s, bool, bool) override {
    ++costs;
    at_ = slots_[s];
    detail::Terms t;
    double far = 0;
    for (std::size_t i = 0; i < a_.size(); ++i) {
      t.data += a_[i] * (at_[i] - c_[i]) * (at_[i] - c_[i]);
      far = std::max(far, std::abs(at_[i] - c_[i]));
    }
    if (far > blow_up) t.data = std::numeric_limits<double>::quiet_NaN();
    return t;
  }
  void gradient(const detail::Weights& w, int out) override {
    for (std::size_t i = 0; i < a_.size(); ++i) slots_[out][i] = static_cast<float>(w.data * 2 * a_[i] * (at_[i] - c_[i]));
  }
  void warp(int) override {}
  Volume warped() override { return {}; }
  FloatBuffer field() override { return {}; }
  const detail::PartTimes& times() const override { return times_; }

 private:
  std::vector<double> a_, c_;
  std::vector<float> at_;
  detail::PartTimes times_;
};

// The line search: a first trial 100 times too long on a quadratic is brought back by the
// quadratic through the cost, its slope and the trial (a step of 0.1 t, then the
// minimiser itself) in three trials, where halving would take eight; a NaN trial is
// rejected and halved. The solve reaches the minimum and stops on its gradient.
TEST(Solver, BacktrackingInterpolatesAndRejectsNonFiniteTrials) {
  RestoreOptions o;
  o.initial_step_mm = 100;  // the minimum is 1 away along the first direction
  o.max_iterations = 50;
  o.gradient_tolerance = 1e-5;
  o.cost_tolerance = 0;
  o.data_floor_margin = -1;
  const detail::Weights w{1, 0, 0};
  {
    QuadraticEngine e({1.0}, {1.0});
    RestoreSummary s;
    const detail::LevelOutcome out = detail::solve_level(e, o, w, -1, 0, s, {});
    ASSERT_FALSE(s.history.empty());
    EXPECT_LE(s.history.front().trials, 3) << "first line search";
    EXPECT_NEAR(e.download(detail::kX)[0], 1.0, 1e-4);
    EXPECT_EQ(out.termination, Termination::GradientTolerance);
  }
  {
    // A bowl of three unequal curvatures (condition 8): NLCG with this line search reaches
    // its minimum, every cost finite.
    QuadraticEngine e({1.0, 4.0, 0.5}, {1.0, -0.5, 2.0});
    RestoreSummary s;
    const detail::LevelOutcome out = detail::solve_level(e, o, w, -1, 0, s, {});
    const auto x = e.download(detail::kX);
    EXPECT_EQ(out.termination, Termination::GradientTolerance) << out.iterations << " iterations, " << e.costs << " costs";
    EXPECT_NEAR(x[0], 1.0, 1e-3);
    EXPECT_NEAR(x[1], -0.5, 1e-3);
    EXPECT_NEAR(x[2], 2.0, 1e-3);
    for (const auto& r : s.history) EXPECT_TRUE(std::isfinite(r.cost));
  }
  {
    // Trials past 5 from the minimum cost NaN: rejected (halved, no quadratic through
    // NaN), and the solve still ends at the minimum with finite costs only.
    QuadraticEngine e({1.0}, {1.0});
    e.blow_up = 5;
    RestoreSummary s;
    detail::solve_level(e, o, w, -1, 0, s, {});
    ASSERT_FALSE(s.history.empty());
    EXPECT_GE(s.history.front().trials, 3);  // 100 -> 50 -> 25 -> 12.5 -> 6.25 rejected as NaN, then a finite trial
    EXPECT_NEAR(e.download(detail::kX)[0], 1.0, 1e-4);
    for (const auto& r : s.history) EXPECT_TRUE(std::isfinite(r.cost));
  }
}

}  // namespace
}  // namespace ct4d::restore::test

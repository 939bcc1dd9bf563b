// The B-spline control grid: partition of unity, the transpose, exact refinement; the
// bending penalty's and TV's gradients against finite differences.
#include <gtest/gtest.h>

#include <random>

#include "bspline.hpp"
#include "bending.hpp"
#include "ct4d/core/errors.hpp"
#include "engine.hpp"
#include "pointwise.hpp"

namespace ct4d::restore::test {
namespace {

using namespace ct4d::restore::detail;

ControlGrid grid_for(const Volume& v, double h_mm, Vec3 origin = {0, 0, 0}) {
  std::array<int, 3> n{};
  for (int a = 0; a < 3; ++a) n[a] = control_count(v.size[a], v.spacing_mm[a], h_mm) + (origin[a] < 0 ? 1 : 0);
  return make_control_grid(v, h_mm, origin, n);
}

std::vector<float> random_vec(std::size_t n, unsigned seed, float lo = -1.f, float hi = 1.f) {
  std::mt19937 g(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (auto& x : v) x = u(g);
  return v;
}

struct Field {
  std::vector<float> c[3];
  explicit Field(std::size_t n) {
    for (auto& x : c) x.assign(n, 0.f);
  }
  float* const* ptrs() {
    p[0] = c[0].data(), p[1] = c[1].data(), p[2] = c[2].data();
    return p;
  }
  float* p[3];
};

TEST(Bspline, PartitionOfUnity) {
  const Volume v = Volume::centred(23, 17, 13, {2, 2, 3});
  const ControlGrid g = grid_for(v, 15.0);
  std::vector<float> phi(g.coefficients());
  for (std::size_t q = 0; q < g.points(); ++q) phi[q] = 1.5f, phi[g.points() + q] = -2.f, phi[2 * g.points() + q] = 0.25f;
  Field D(g.voxels());
  bspline_eval_cpu(g, phi.data(), D.ptrs());
  for (std::size_t q = 0; q < g.voxels(); ++q) {
    ASSERT_NEAR(D.c[0][q], 1.5f, 1e-5);
    ASSERT_NEAR(D.c[1][q], -2.f, 1e-5);
    ASSERT_NEAR(D.c[2][q], 0.25f, 1e-5);
  }
}

// A linear field is reproduced exactly by linear coefficients (cubic B-splines reproduce
// polynomials up to degree 1 with control values at the control positions).
TEST(Bspline, LinearFieldIsExact) {
  const Volume v = Volume::centred(20, 12, 9, {2, 2, 2});
  const ControlGrid g = grid_for(v, 10.0);
  std::vector<float> phi(g.coefficients(), 0.f);
  for (int z = 0; z < g.n[2]; ++z)
    for (int y = 0; y < g.n[1]; ++y)
      for (int x = 0; x < g.n[0]; ++x) phi[x + g.n[0] * (y + g.n[1] * z)] = static_cast<float>((x - 1) * g.h[0]);  // D_x = i
  Field D(g.voxels());
  bspline_eval_cpu(g, phi.data(), D.ptrs());
  for (std::int64_t k = 0; k < v.size[2]; ++k)
    for (std::int64_t j = 0; j < v.size[1]; ++j)
      for (std::int64_t i = 0; i < v.size[0]; ++i) ASSERT_NEAR(D.c[0][v.index(i, j, k)], double(i), 1e-4);
}

TEST(Bspline, AdjointIsExact) {
  const Volume v = Volume::centred(21, 18, 11, {2, 1.5, 3});
  const ControlGrid g = grid_for(v, 12.0, {-0.25, -0.25, -0.25});
  const auto phi = random_vec(g.coefficients(), 1);
  Field D(g.voxels()), G(g.voxels());
  for (int c = 0; c < 3; ++c) G.c[c] = random_vec(g.voxels(), 2 + c);
  bspline_eval_cpu(g, phi.data(), D.ptrs());
  std::vector<float> bt(g.coefficients());
  const float* gp[3] = {G.c[0].data(), G.c[1].data(), G.c[2].data()};
  bspline_adjoint_cpu(g, gp, bt.data());
  double lhs = 0, rhs = 0;
  for (int c = 0; c < 3; ++c)
    for (std::size_t q = 0; q < g.voxels(); ++q) lhs += double(D.c[c][q]) * G.c[c][q];
  for (std::size_t q = 0; q < phi.size(); ++q) rhs += double(phi[q]) * bt[q];
  EXPECT_NEAR(lhs / rhs, 1.0, 1e-5);
}

// The field of the refined coefficients is the coarse field, on a grid anchored off a
// voxel centre as the downsampled levels are.
TEST(Bspline, RefinementKeepsTheField) {
  const Volume v = Volume::centred(40, 33, 26, {2, 2, 2});
  for (double origin : {0.0, -0.25}) {
    const ControlGrid coarse = grid_for(v, 24.0, {origin, origin, origin});
    const ControlGrid fine = grid_for(v, 12.0, {origin, origin, origin});
    const auto phi = random_vec(coarse.coefficients(), 7, -3.f, 3.f);
    const auto phf = refine(coarse.n, phi, fine.n);
    Field a(v.voxel_count()), b(v.voxel_count());
    bspline_eval_cpu(coarse, phi.data(), a.ptrs());
    bspline_eval_cpu(fine, phf.data(), b.ptrs());
    double worst = 0;
    for (int c = 0; c < 3; ++c)
      for (std::size_t q = 0; q < v.voxel_count(); ++q) worst = std::max(worst, double(std::abs(a.c[c][q] - b.c[c][q])));
    EXPECT_LT(worst, 1e-4) << "origin " << origin;
  }
}

TEST(Bspline, VoxelOutsideTheGridIsRefused) {
  const Volume v = Volume::centred(20, 20, 20, {2, 2, 2});
  EXPECT_THROW(make_control_grid(v, 10.0, {0, 0, 0}, {5, 5, 5}), InvalidArgument);
}

TEST(Bending, GradientMatchesFiniteDifferences) {
  BendGrid g{{6, 5, 4}, {1.f / 10, 1.f / 12, 1.f / 8}, {}};
  g.inv_hab[0] = 1.f / std::sqrt(10.f * 12.f), g.inv_hab[1] = 1.f / std::sqrt(10.f * 8.f), g.inv_hab[2] = 1.f / std::sqrt(12.f * 8.f);
  auto phi = random_vec(6 * 5 * 4, 11, -2.f, 2.f);
  auto energy = [&] {
    double e = 0;
    for (int z = 0; z < 4; ++z)
      for (int y = 0; y < 5; ++y)
        for (int x = 0; x < 6; ++x) e += bend_energy_at(g, phi.data(), x, y, z);
    return e;
  };
  ASSERT_GT(energy(), 0);
  for (int q : {0, 7, 31, 64, 119}) {
    const int x = q % 6, y = (q / 6) % 5, z = q / 30;
    const double an = bend_gradient_at(g, phi.data(), x, y, z);
    const float keep = phi[q];
    const float eps = 1e-2f;
    phi[q] = keep + eps;
    const double ep = energy();
    phi[q] = keep - eps;
    const double em = energy();
    phi[q] = keep;
    EXPECT_NEAR(an, (ep - em) / (2 * eps), 1e-3 * std::max(1.0, std::abs(an))) << "q " << q;
  }
  // The count of differences: pure (n_a - 2) and mixed (n_a - 1)(n_b - 1), three components.
  EXPECT_DOUBLE_EQ(bend_count(g), 3.0 * (4 * 5 * 4 + 6 * 3 * 4 + 6 * 5 * 2 + 5 * 4 * 4 + 5 * 5 * 3 + 6 * 4 * 3));
}

TEST(Tv, GradientMatchesFiniteDifferences) {
  const Dims d{7, 6, 5, 2.f, 1.5f, 3.f};
  auto f = random_vec(7 * 6 * 5, 21, 0.f, 0.03f);
  const float eta = 1e-8f;
  auto tv = [&] {
    double s = 0;
    for (int k = 0; k < d.nz; ++k)
      for (int j = 0; j < d.ny; ++j)
        for (int i = 0; i < d.nx; ++i) s += tv_term(f.data(), d, i, j, k, eta);
    return s;
  };
  for (int q : {0, 8, 50, 101, 209}) {
    const int i = q % 7, j = (q / 7) % 6, k = q / 42;
    const double an = tv_gradient(f.data(), d, i, j, k, eta);
    const float keep = f[q], eps = 1e-4f;
    f[q] = keep + eps;
    const double ep = tv();
    f[q] = keep - eps;
    const double em = tv();
    f[q] = keep;
    EXPECT_NEAR(an, (ep - em) / (2 * eps), 2e-3 * std::max(1.0, std::abs(an))) << "voxel " << q;
  }
}

TEST(Sampling, DerivativeMatchesFiniteDifferences) {
  const Dims d{6, 5, 4, 2.f, 1.f, 3.f};
  const auto v = random_vec(6 * 5 * 4, 5, 0.f, 1.f);
  const float x = 2.3f, y = 1.7f, z = 1.4f;
  float g[3];
  sample_derivative(v.data(), d, x, y, z, g);
  const float e = 1e-3f;
  EXPECT_NEAR(g[0], (sample(v.data(), d, x + e, y, z) - sample(v.data(), d, x - e, y, z)) / (2 * e * d.sx), 1e-2);
  EXPECT_NEAR(g[1], (sample(v.data(), d, x, y + e, z) - sample(v.data(), d, x, y - e, z)) / (2 * e * d.sy), 1e-2);
  EXPECT_NEAR(g[2], (sample(v.data(), d, x, y, z + e) - sample(v.data(), d, x, y, z - e)) / (2 * e * d.sz), 1e-2);
  // Clamped borders: the value extends, the derivative across it is 0.
  EXPECT_FLOAT_EQ(sample(v.data(), d, -3.f, 0.f, 0.f), v[0]);
  sample_derivative(v.data(), d, -0.5f, 1.f, 1.f, g);
  EXPECT_EQ(g[0], 0.f);
}

}  // namespace
}  // namespace ct4d::restore::test

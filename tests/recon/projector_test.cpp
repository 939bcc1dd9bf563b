// The projector pair: adjointness on both backends, CPU/CUDA agreement, accuracy of
// the forward projection against closed-form line integrals.
#include <gtest/gtest.h>

#include "ct4d/core/errors.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

class ProjectorBackend : public ::testing::TestWithParam<Device> {
 protected:
  void SetUp() override { CT4D_SKIP_WITHOUT(GetParam()); }
};

// <P x, y> = <x, P^T y> for random x, y; 1e-5 relative (double dot products, float
// accumulation inside the operators). Oblique views with out-of-plane tilt and a
// non-identity direction so that every index axis carries weight.
TEST_P(ProjectorBackend, AdjointIsExact) {
  ProjectionStack y = make_scan(23, 360, 48, 40, 1.3, 7.0, 11.0);
  for (std::size_t k = 0; k < y.geometry.views.size(); ++k) y.geometry.views[k].out_of_plane_angle_rad = 0.05 * std::sin(double(k));
  Volume x = Volume::centred(30, 26, 22, {1.1, 0.9, 1.3}, {1.5, -2.0, 0.5});
  const double c = std::cos(0.3), s = std::sin(0.3);
  x.direction = {c, -s, 0, s, c, 0, 0, 0, 1};
  fill_random(x.data, 1);
  ProjectionStack yr = y;
  fill_random(yr.data, 2);

  ProjectorOptions o;
  o.device = GetParam();
  o.step_fraction = 0.7;
  const auto proj = make_projector(o);
  ASSERT_EQ(proj->device(), GetParam());
  ProjectionStack px = y;
  proj->forward(x, px);
  Volume pty = x;
  proj->back(yr, pty);
  const double lhs = dot(px.data, yr.data), rhs = dot(x.data, pty.data);
  ASSERT_GT(std::abs(lhs), 1.0);
  EXPECT_NEAR(lhs / rhs, 1.0, 1e-5) << "lhs " << lhs << " rhs " << rhs;
}

// Forward projection of the voxelised phantom matches the exact line integrals: 2%
// relative L2 (discretisation of the voxelisation and the 0.5-voxel sampling).
TEST_P(ProjectorBackend, ForwardMatchesAnalyticLineIntegrals) {
  const auto ph = make_phantom();
  ProjectionStack exact = make_scan(12, 360, 96, 80, 1.0);
  phantom::project(ph, exact);
  Volume vol = truth(ph, make_grid(64, 1.0));
  ProjectorOptions o;
  o.device = GetParam();
  o.step_fraction = 0.5;
  ProjectionStack y = exact;
  make_projector(o)->forward(vol, y);
  const double e = rel_l2(y.data, exact.data);
  EXPECT_LT(e, 0.02) << "relative L2 " << e;
}

INSTANTIATE_TEST_SUITE_P(Both, ProjectorBackend, ::testing::Values(Device::Cpu, Device::Cuda), device_name);

// CPU and CUDA agree: exact interpolation within 1e-4 relative L2 (float positions on
// the GPU against double on the CPU); texture interpolation within 5e-3 (8-bit
// fractional weights of the texture unit); back projection within 1e-4.
TEST(ProjectorCpuCuda, Agree) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  ProjectionStack y = make_scan(17, 360, 64, 48, 1.2, 0.0, 3.0);
  Volume x = make_grid(40, 1.2);
  fill_random(x.data, 3);
  ProjectorOptions oc, og;
  oc.device = Device::Cpu;
  og.device = Device::Cuda;
  ProjectionStack yc = y, yg = y, yt = y;
  make_projector(oc)->forward(x, yc);
  make_projector(og)->forward(x, yg);
  og.interpolation = Interpolation::Texture;
  make_projector(og)->forward(x, yt);
  EXPECT_LT(rel_l2(yg.data, yc.data), 1e-4);
  EXPECT_LT(rel_l2(yt.data, yc.data), 5e-3);
  ProjectionStack r = y;
  fill_random(r.data, 4);
  Volume bc = x, bg = x;
  og.interpolation = Interpolation::Exact;
  make_projector(oc)->back(r, bc);
  make_projector(og)->back(r, bg);
  EXPECT_LT(rel_l2(bg.data, bc.data), 1e-4);
}

TEST(ProjectorOptions, Validates) {
  ProjectorOptions o;
  o.step_fraction = 0;
  EXPECT_THROW(o.validate(), ConfigError);
  o.step_fraction = 5;
  EXPECT_THROW(make_projector(o), ConfigError);
}

}  // namespace
}  // namespace ct4d::recon::test

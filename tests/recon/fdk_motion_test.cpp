// Motion-compensated FDK on the CPU: zero fields give fdk() itself; a phantom that jumps
// between two positions during the scan is reconstructed sharp through the fields that
// say where each view saw it, where plain FDK doubles its edges; sizes are checked.
#include <gtest/gtest.h>

#include <cstdio>

#include "ct4d/core/errors.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

phantom::AnalyticPhantom shifted(double dz) {
  phantom::AnalyticPhantom p = make_phantom();
  for (auto& s : p.shapes()) s.centre_mm[2] += dz;
  return p;
}

TEST(FdkMotionCompensated, ZeroFieldsGiveFdk) {
  ProjectionStack y = make_scan(90, 360, 96, 80, 1.0);
  phantom::project(make_phantom(), y);
  Volume a = make_grid(48, 1.5), b = a;
  FdkOptions o;
  o.device = Device::Cpu;
  fdk(y, a, o);
  const std::vector<float> zero(3 * b.voxel_count(), 0.f);
  std::vector<int> which(static_cast<std::size_t>(y.count()));
  for (std::size_t p = 0; p < which.size(); ++p) which[p] = p % 3 == 0 ? -1 : 0;  // no field, or a zero one
  const ReconSummary s = fdk_motion_compensated(y, b, o, which, {&zero});
  EXPECT_LT(rel_l2(b.data, a.data), 1e-5);
  EXPECT_NE(s.notes.find("motion compensated"), std::string::npos);
}

// Views alternate between the phantom 5 mm superior and 5 mm inferior (a breath held at
// two depths). Through fields of +5 and -5 mm along z the reconstruction in the
// reference frame (the phantom at 0) matches the static scan's FDK; plain FDK of the
// same views is far off (both compared inside the body).
TEST(FdkMotionCompensated, TwoPositionsAreReconstructedSharp) {
  const int n = 120;
  ProjectionStack up = make_scan(n, 360, 112, 96, 1.0), down = up, still = up, mixed = up;
  phantom::project(shifted(5), up);
  phantom::project(shifted(-5), down);
  phantom::project(make_phantom(), still);
  std::vector<int> which(n);
  for (int p = 0; p < n; ++p) {
    const ProjectionStack& src = p % 2 ? down : up;
    std::copy(src.view(p), src.view(p) + src.nu() * src.nv(), mixed.view(p));
    which[static_cast<std::size_t>(p)] = p % 2;
  }
  const Volume grid = make_grid(64, 1.0);
  std::vector<float> fu(3 * grid.voxel_count(), 0.f), fd = fu;
  for (std::size_t q = 0; q < grid.voxel_count(); ++q) fu[3 * q + 2] = 5.f, fd[3 * q + 2] = -5.f;
  FdkOptions o;
  o.device = Device::Cpu;
  Volume ref = grid, plain = grid, mc = grid;
  fdk(still, ref, o);
  fdk(mixed, plain, o);
  fdk_motion_compensated(mixed, mc, o, which, {&fu, &fd});
  const auto idx = roi(grid, 20, 12);
  const double e_mc = rmse(mc.data, ref.data, idx), e_plain = rmse(plain.data, ref.data, idx);
  std::printf("against the static scan's FDK: motion compensated %.5f, plain %.5f /mm RMSE; NCC %.4f, %.4f\n", e_mc, e_plain,
              ncc(mc.data, ref.data, idx), ncc(plain.data, ref.data, idx));
  EXPECT_LT(e_mc, 0.15 * e_plain);
  EXPECT_GT(ncc(mc.data, ref.data, idx), 0.999);
}

TEST(FdkMotionCompensated, SizesAreChecked) {
  ProjectionStack y = make_scan(8, 360, 32, 24, 2.0);
  y.allocate(0.f);
  Volume v = make_grid(16, 2.0);
  const std::vector<float> small(9, 0.f);
  EXPECT_THROW(fdk_motion_compensated(y, v, {}, std::vector<int>(7, -1), {}), InvalidArgument);
  EXPECT_THROW(fdk_motion_compensated(y, v, {}, std::vector<int>(8, 0), {&small}), InvalidArgument);
  EXPECT_THROW(fdk_motion_compensated(y, v, {}, std::vector<int>(8, 1), {nullptr}), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::recon::test

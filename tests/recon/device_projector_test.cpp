// The device-resident projector pair (recon_device.hpp): the same images as the host
// Projector's exact CUDA path, an exact adjoint, and two threads with handles of their
// own on one GPU give the images of one call at a time. Skips without a GPU.
#include <gtest/gtest.h>
#include <cuda_runtime.h>

#include <limits>
#include <thread>

#include "ct4d/core/errors.hpp"
#include "ct4d/recon_device.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

struct Dev {
  float* p = nullptr;
  explicit Dev(std::size_t n) { EXPECT_EQ(cudaMalloc(&p, n * 4), cudaSuccess); }
  ~Dev() { cudaFree(p); }
};

/// A phase bin's views: 17 clustered, irregular angles, a half-fan offset, a tilt.
ProjectionStack clustered_views() {
  ProjectionStack y = make_scan(17, 360, 40, 30, 1.6, 9.0);
  for (std::size_t k = 0; k < y.geometry.views.size(); ++k) {
    y.geometry.views[k].gantry_angle_rad = 0.37 * double(k / 3) * 2.1 + 0.05 * double(k % 3);
    y.geometry.views[k].out_of_plane_angle_rad = 0.02 * std::sin(double(k));
  }
  return y;
}

TEST(DeviceProjector, MatchesHostProjectorAndIsAdjoint) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device: " << cuda_info().reason;
  ProjectionStack y = clustered_views();
  Volume x = Volume::centred(28, 26, 20, {1.2, 1.2, 1.5});
  fill_random(x.data, 3);
  for (auto& v : x.data) v -= 0.5f;  // signed
  ProjectionStack yr = y;
  fill_random(yr.data, 4);
  for (auto& v : yr.data) v -= 0.5f;
  ProjectorOptions o;
  o.device = Device::Cuda;
  const double step = 0.8;
  o.step_fraction = step;
  const auto host = make_projector(o);
  ProjectionStack ph = y;
  host->forward(x, ph);
  Volume bh = x;
  host->back(yr, bh);

  DeviceProjector dp(y.geometry, x, step, 0);
  ASSERT_EQ(dp.voxels(), x.voxel_count());
  ASSERT_EQ(dp.pixels(), y.data.size());
  Dev dx(x.voxel_count()), dy(y.data.size()), dyr(y.data.size()), db(x.voxel_count());
  ASSERT_EQ(cudaMemcpy(dx.p, x.data.data(), x.voxel_count() * 4, cudaMemcpyHostToDevice), cudaSuccess);
  ASSERT_EQ(cudaMemcpy(dyr.p, yr.data.data(), y.data.size() * 4, cudaMemcpyHostToDevice), cudaSuccess);
  dp.forward(dx.p, dy.p, nullptr);
  dp.back(dyr.p, db.p, nullptr);
  ASSERT_EQ(cudaDeviceSynchronize(), cudaSuccess);
  FloatBuffer fy(y.data.size()), fb(x.voxel_count());
  ASSERT_EQ(cudaMemcpy(fy.data(), dy.p, fy.size() * 4, cudaMemcpyDeviceToHost), cudaSuccess);
  ASSERT_EQ(cudaMemcpy(fb.data(), db.p, fb.size() * 4, cudaMemcpyDeviceToHost), cudaSuccess);
  // Same kernels, same arithmetic: the forward is bit for bit the host path's, and so is
  // the back projection (both sum in 32-bit fixed point at the same scales: the
  // geometry's bound, max P^T 1, found the same way).
  EXPECT_EQ(rel_l2(fy, ph.data), 0.0);
  EXPECT_EQ(rel_l2(fb, bh.data), 0.0);
  const double lhs = dot(fy, yr.data), rhs = dot(x.data, fb);
  EXPECT_NEAR(lhs / rhs, 1.0, 1e-5) << lhs << " " << rhs;
}

// forward_residual is forward() followed by w (P x - y), bit for bit, in one pass: the
// restore's residual; a pixel of weight 0 (left out) is 0, and so even where the view
// there is not finite.
TEST(DeviceProjector, ResidualIsTheWeightedForwardMinusTheViews) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device: " << cuda_info().reason;
  ProjectionStack y = clustered_views();
  Volume x = Volume::centred(28, 26, 20, {1.2, 1.2, 1.5});
  fill_random(x.data, 5);
  ProjectionStack ym = y, wm = y;
  fill_random(ym.data, 6);
  fill_random(wm.data, 7);
  for (std::size_t q = 0; q < wm.data.size(); q += 7) wm.data[q] = 0.f;
  // (every 707th pixel: a left-out one)
  for (std::size_t q = 0; q < wm.data.size(); q += 707) ym.data[q] = std::numeric_limits<float>::quiet_NaN();
  DeviceProjector dp(y.geometry, x, 0.8, 0);
  const std::size_t np = y.data.size();
  Dev dx(x.voxel_count()), dy(np), dym(np), dwm(np), dr(np);
  ASSERT_EQ(cudaMemcpy(dx.p, x.data.data(), x.voxel_count() * 4, cudaMemcpyHostToDevice), cudaSuccess);
  ASSERT_EQ(cudaMemcpy(dym.p, ym.data.data(), np * 4, cudaMemcpyHostToDevice), cudaSuccess);
  ASSERT_EQ(cudaMemcpy(dwm.p, wm.data.data(), np * 4, cudaMemcpyHostToDevice), cudaSuccess);
  dp.forward(dx.p, dy.p, nullptr);
  dp.forward_residual(dx.p, dym.p, dwm.p, dr.p, nullptr);
  ASSERT_EQ(cudaDeviceSynchronize(), cudaSuccess);
  FloatBuffer fy(np), fr(np);
  ASSERT_EQ(cudaMemcpy(fy.data(), dy.p, np * 4, cudaMemcpyDeviceToHost), cudaSuccess);
  ASSERT_EQ(cudaMemcpy(fr.data(), dr.p, np * 4, cudaMemcpyDeviceToHost), cudaSuccess);
  std::size_t differ = 0, nonzero = 0;
  for (std::size_t q = 0; q < np; ++q) {
    const float want = wm.data[q] == 0.f ? 0.f : wm.data[q] * (fy[q] - ym.data[q]);
    if (fr[q] != want) ++differ;
    if (fr[q] != 0.f) ++nonzero;
  }
  EXPECT_EQ(differ, 0u);
  EXPECT_GT(nonzero, np / 2);
}

// No process-wide state: two threads, each with its own handle, geometry and stream,
// projecting at once give what each gives alone.
TEST(DeviceProjector, TwoThreadsOnOneGpu) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device: " << cuda_info().reason;
  ProjectionStack ya = clustered_views(), yb = make_scan(23, 200, 36, 28, 1.7, 0.0, 40.0, false);
  Volume x = Volume::centred(24, 24, 18, {1.4, 1.4, 1.4});
  fill_random(x.data, 8);
  auto run = [&](const ProjectionStack& y, FloatBuffer& out, int repeats) {
    cudaStream_t st;
    ASSERT_EQ(cudaStreamCreateWithFlags(&st, cudaStreamNonBlocking), cudaSuccess);
    DeviceProjector dp(y.geometry, x, 1.0, 0);
    Dev dx(x.voxel_count()), dy(y.data.size());
    ASSERT_EQ(cudaMemcpy(dx.p, x.data.data(), x.voxel_count() * 4, cudaMemcpyHostToDevice), cudaSuccess);
    for (int r = 0; r < repeats; ++r) dp.forward(dx.p, dy.p, st);
    ASSERT_EQ(cudaStreamSynchronize(st), cudaSuccess);
    out.resize(y.data.size());
    ASSERT_EQ(cudaMemcpy(out.data(), dy.p, out.size() * 4, cudaMemcpyDeviceToHost), cudaSuccess);
    cudaStreamDestroy(st);
  };
  FloatBuffer a1, b1, a2, b2;
  run(ya, a1, 1);
  run(yb, b1, 1);
  std::thread ta([&] { run(ya, a2, 50); });
  std::thread tb([&] { run(yb, b2, 50); });
  ta.join();
  tb.join();
  EXPECT_EQ(rel_l2(a2, a1), 0.0);
  EXPECT_EQ(rel_l2(b2, b1), 0.0);
}

// Two GPUs in one process: a thread per device, each with its own handle, buffers and
// stream on its device, projecting at once, gives what device 0 gives alone (the same
// kernels on the same model of card: the forward bit for bit, the back projection up to
// the order of its atomic adds). Skips unless two devices answer.
TEST(DeviceProjector, TwoGpusInOneProcess) {
  if (cuda_info().device_count < 2) GTEST_SKIP() << "needs two CUDA devices, " << cuda_info().device_count << " answer";
  ProjectionStack y = clustered_views();
  Volume x = Volume::centred(24, 24, 18, {1.4, 1.4, 1.4});
  fill_random(x.data, 8);
  ProjectionStack yr = y;
  fill_random(yr.data, 9);
  auto run = [&](int device, FloatBuffer& fwd, FloatBuffer& bck, int repeats) {
    ASSERT_EQ(cudaSetDevice(device), cudaSuccess);
    cudaStream_t st;
    ASSERT_EQ(cudaStreamCreateWithFlags(&st, cudaStreamNonBlocking), cudaSuccess);
    {
      DeviceProjector dp(y.geometry, x, 1.0, device);
      Dev dx(x.voxel_count()), dy(y.data.size()), dyr(y.data.size()), db(x.voxel_count());
      ASSERT_EQ(cudaMemcpy(dx.p, x.data.data(), x.voxel_count() * 4, cudaMemcpyHostToDevice), cudaSuccess);
      ASSERT_EQ(cudaMemcpy(dyr.p, yr.data.data(), yr.data.size() * 4, cudaMemcpyHostToDevice), cudaSuccess);
      for (int r = 0; r < repeats; ++r) {
        dp.forward(dx.p, dy.p, st);
        dp.back(dyr.p, db.p, st);
      }
      ASSERT_EQ(cudaStreamSynchronize(st), cudaSuccess);
      fwd.resize(y.data.size());
      bck.resize(x.voxel_count());
      ASSERT_EQ(cudaMemcpy(fwd.data(), dy.p, fwd.size() * 4, cudaMemcpyDeviceToHost), cudaSuccess);
      ASSERT_EQ(cudaMemcpy(bck.data(), db.p, bck.size() * 4, cudaMemcpyDeviceToHost), cudaSuccess);
    }
    cudaStreamDestroy(st);
  };
  FloatBuffer f0, b0, f1, b1, fa, ba;
  run(0, f0, b0, 1);
  std::thread t0([&] { run(0, fa, ba, 30); });
  std::thread t1([&] { run(1, f1, b1, 30); });
  t0.join();
  t1.join();
  EXPECT_EQ(rel_l2(fa, f0), 0.0);
  EXPECT_EQ(rel_l2(f1, f0), 0.0) << "device 1";
  EXPECT_EQ(rel_l2(ba, b0), 0.0);  // fixed-point sums: the order of the adds does not matter
  EXPECT_EQ(rel_l2(b1, b0), 0.0) << "device 1";
}

TEST(DeviceProjector, RefusesABadStep) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device: " << cuda_info().reason;
  ProjectionStack y = clustered_views();
  EXPECT_THROW(DeviceProjector(y.geometry, Volume::centred(8, 8, 8, {1, 1, 1}), 0.0, 0), InvalidArgument);
  EXPECT_THROW(DeviceProjector(y.geometry, Volume::centred(8, 8, 8, {1, 1, 1}), 4.5, 0), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::recon::test

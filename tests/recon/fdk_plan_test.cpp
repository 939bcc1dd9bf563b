// The GPU FDK's decisions, on the CPU (fdk_plan.hpp): the packed kernels take only
// exactly equally spaced full turns on grids the half (quarter) turn maps onto
// themselves; clinical angles, phase bins, odd counts and non-square grids take the
// plain kernel. The memory plan splits the volume and the views as the limit demands
// and refuses what cannot fit, naming the need.
#include <gtest/gtest.h>

#include <random>

#include "ct4d/core/errors.hpp"
#include "fdk_plan.hpp"
#include "recon_internal.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

std::vector<std::array<double, 12>> mats(const ProjectionStack& p, const Volume& v) {
  return detail::index_matrices(p.geometry, v);
}

TEST(FdkPlan, PackingOnlyForExactlyEquallySpacedFullTurns) {
  const Volume sq = Volume::centred(64, 64, 40, {1, 1, 1});
  const ProjectionStack full = make_scan(120, 360, 112, 96, 1.0);
  EXPECT_TRUE(detail::packable(mats(full, sq), sq));
  EXPECT_NE(detail::quad_direction(mats(full, sq), sq), 0);
  // Half fan (detector offset) still maps onto itself under the half turn.
  const ProjectionStack half = make_scan(120, 360, 64, 96, 1.0, 24.0);
  EXPECT_TRUE(detail::packable(mats(half, sq), sq));
  // Clinical angles: jittered by a tenth of a degree.
  ProjectionStack jit = full;
  std::mt19937 gen(3);
  std::uniform_real_distribution<double> j(-0.1, 0.1);
  for (auto& g : jit.geometry.views) g.gantry_angle_rad += j(gen) * kPi / 180.0;
  EXPECT_FALSE(detail::packable(mats(jit, sq), sq));
  EXPECT_EQ(detail::quad_direction(mats(jit, sq), sq), 0);
  // A phase bin: 4 views of every 17 (a breathing period that is no divisor of the turn, so
  // no view has a partner half a turn away). (Clusters every 30 degrees of a 240-view
  // turn, k % 20 < 4, would pair exactly and pack.)
  std::vector<std::int64_t> bin;
  for (std::int64_t k = 0; k < 240; ++k)
    if (k % 17 < 4) bin.push_back(k);
  const ProjectionStack pb = make_scan(240, 360, 112, 96, 1.0).subset(bin);
  EXPECT_FALSE(detail::packable(mats(pb, sq), sq));
  // Odd view count, short arc, non-square grid, grid off centre.
  EXPECT_FALSE(detail::packable(mats(make_scan(121, 360, 112, 96, 1.0), sq), sq));
  EXPECT_FALSE(detail::packable(mats(make_scan(120, 200, 112, 96, 1.0), sq), sq));
  const Volume rect = Volume::centred(64, 62, 40, {1, 1, 1});
  EXPECT_TRUE(detail::packable(mats(full, rect), rect));
  EXPECT_EQ(detail::quad_direction(mats(full, rect), rect), 0);
  EXPECT_EQ(detail::quad_direction(mats(make_scan(62, 360, 112, 96, 1.0), sq), sq), 0);
  Volume shifted = sq;
  shifted.origin_mm[0] += 0.37;
  EXPECT_FALSE(detail::packable(mats(full, shifted), shifted));
  // A tilted (non-axial) view.
  ProjectionStack tilt = full;
  for (auto& g : tilt.geometry.views) g.out_of_plane_angle_rad = 0.05;
  EXPECT_FALSE(detail::packable(mats(tilt, sq), sq));
}

TEST(FdkPlan, MemoryPlanSplitsAndRefuses) {
  const std::uint64_t plane = 512ull * 512 * 4, view = 512ull * 384 * 4;
  auto bytes = [&](int b) { return view * std::uint64_t(b) + (64u << 20); };
  const std::int64_t P = 680, nz = 200;
  // Plenty: packed where the geometry allows, else one slab and one batch.
  auto a = detail::plan_fdk_memory(P, nz, plane, 80ull << 30, true, 3 * view * P, bytes, 0, 16, 2048);
  EXPECT_TRUE(a.packed);
  EXPECT_EQ(a.slabs, 1);
  auto b = detail::plan_fdk_memory(P, nz, plane, 80ull << 30, false, 0, bytes, 0, 16, 2048);
  EXPECT_FALSE(b.packed);
  EXPECT_EQ(b.slabs, 1);
  EXPECT_EQ(b.batches, 1);
  EXPECT_EQ(b.batch, P);
  // views_per_batch rules out packing and caps the batch.
  auto c = detail::plan_fdk_memory(P, nz, plane, 80ull << 30, true, 3 * view * P, bytes, 100, 16, 2048);
  EXPECT_FALSE(c.packed);
  EXPECT_EQ(c.batch, 100);
  EXPECT_EQ(c.batches, 7);
  // 600 MiB: the volume (200 MiB) fits beside fewer views: the batch halves until it does.
  auto d = detail::plan_fdk_memory(P, nz, plane, 600ull << 20, false, 0, bytes, 0, 16, 2048);
  EXPECT_EQ(d.slabs, 1);
  EXPECT_LT(d.batch, P);
  EXPECT_LE(bytes(d.batch) + nz * plane, 600ull << 20);
  EXPECT_EQ(d.batches, (P + d.batch - 1) / d.batch);
  // 150 MiB: not even the volume with one view: slabs, a multiple of 16 planes each.
  auto e = detail::plan_fdk_memory(P, nz, plane, 150ull << 20, false, 0, bytes, 0, 16, 2048);
  EXPECT_GT(e.slabs, 1);
  EXPECT_EQ(e.planes % 16, 0);
  EXPECT_GE(e.planes * e.slabs, nz);
  EXPECT_LE(bytes(e.batch) + std::uint64_t(e.planes) * plane, 150ull << 20);
  // 70 MiB: 16 planes (16 MiB) and one view (64 MiB of context) do not fit.
  try {
    detail::plan_fdk_memory(P, nz, plane, 70ull << 20, false, 0, bytes, 0, 16, 2048);
    FAIL() << "expected DeviceOutOfMemory";
  } catch (const DeviceOutOfMemory& x) {
    EXPECT_EQ(x.free_bytes(), 70ull << 20);
    EXPECT_GT(x.requested_bytes(), 70ull << 20);
    EXPECT_NE(std::string(x.what()).find("16 planes"), std::string::npos) << x.what();
  }
  // The texture depth caps the batch.
  auto f = detail::plan_fdk_memory(3000, nz, plane, 80ull << 30, false, 0, bytes, 0, 16, 2048);
  EXPECT_LE(f.batch, 2048);
  EXPECT_EQ(f.batches, 2);
}

}  // namespace
}  // namespace ct4d::recon::test

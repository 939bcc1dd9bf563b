// The projector pair: adjointness on both backends, CPU/CUDA agreement, accuracy of
// the forward projection against closed-form line integrals.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "ct4d/core/errors.hpp"
#include "cuda_backend.hpp"
#include "project_split.hpp"
#include "recon_internal.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

/// The CUDA tiled back projection (mode 3, the default) against the float modes: its
/// brick sums in 32-bit fixed point, each corner share rounded to a quantum of about 3e-7
/// of its block's largest value (relative L2 about 1e-6 on these random data).
constexpr double kFixedPointBack = 5e-6;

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

// The same contract at the size the restore runs it: a 64^3 grid of 3 mm voxels, a
// step of one voxel, a phase bin's 68 views of the clinical half-fan panel (397 x 298
// mm binned to 128 x 96, 160 mm offset) at irregular angles, and signed random x and y
// (zero mean, so that the two sides carry no common positive bias that would hide an
// error): 1e-5 relative, dot products in double. A pair whose back projection dropped
// a view, or its last sample along each ray, misses by 1e-2 or more.
TEST_P(ProjectorBackend, AdjointHoldsForSignedDataAtTheRestoreGrid) {
  ProjectionStack y;
  y.geometry.detector = DetectorGrid::centred(128, 96, 397.0 / 128, 298.0 / 96);
  std::mt19937 gen(21);
  std::uniform_real_distribution<double> jitter(-0.4, 0.4);
  for (int k = 0; k < 68; ++k) {
    ViewGeometry g;
    g.projection_offset_x_mm = 160.0;
    g.gantry_angle_rad = (k * 360.0 / 68 + jitter(gen)) * kPi / 180.0;
    y.geometry.views.push_back(g);
  }
  y.allocate();
  Volume x = Volume::centred(64, 64, 64, {3, 3, 3});
  auto fill_signed = [](auto& v, std::uint32_t seed) {
    std::mt19937 g(seed);
    std::uniform_real_distribution<float> u(-1.f, 1.f);
    for (auto& e : v) e = u(g);
  };
  fill_signed(x.data, 31);
  ProjectionStack yr = y;
  fill_signed(yr.data, 32);
  ProjectorOptions o;
  o.device = GetParam();
  o.step_fraction = 1.0;
  const auto proj = make_projector(o);
  ProjectionStack px = y;
  proj->forward(x, px);
  Volume pty = x;
  proj->back(yr, pty);
  const double lhs = dot(px.data, yr.data), rhs = dot(x.data, pty.data);
  const double scale = std::sqrt(dot(px.data, px.data) * dot(yr.data, yr.data));
  std::printf("signed adjoint %s: <Px,y> %.6e, <x,P^T y> %.6e, relative %.2e (%.2e of |Px||y|)\n",
              to_string(GetParam()).c_str(), lhs, rhs, std::abs(lhs - rhs) / std::abs(lhs), std::abs(lhs - rhs) / scale);
  ASSERT_GT(std::abs(lhs), 1e-4 * scale) << "the signed data left too little to compare";
  EXPECT_NEAR(rhs / lhs, 1.0, 1e-5) << "lhs " << lhs << " rhs " << rhs;
}

// The CPU back projection with a volume per thread (the default) and with one shared
// volume and atomic adds (what a volume too large to copy per thread gets) agree, and
// the per-thread path gives the same bits twice.
TEST(ProjectorCpu, BackPathsAgree) {
  ProjectionStack y = make_scan(31, 360, 48, 40, 1.3, 5.0);
  fill_random(y.data, 4);
  Volume a = Volume::centred(30, 26, 22, {1.1, 0.9, 1.3});
  Volume b = a, c = a;
  ProjectorOptions o;
  o.device = Device::Cpu;
  const auto proj = make_projector(o);
  const int threads = cpu_threads();
  set_cpu_threads(std::max(2, threads));
  proj->back(y, a);
  proj->back(y, c);
  const std::uint64_t old = detail::set_back_copy_budget(0);
  proj->back(y, b);
  detail::set_back_copy_budget(old);
  set_cpu_threads(threads);
  EXPECT_EQ(a.data, c.data);
  EXPECT_LT(rel_l2(b.data, a.data), 1e-6);
}

// Forward projection of the voxelised phantom matches the exact line integrals: 2%
// relative L2 (the voxelisation's discretisation), whether a ray samples every half
// voxel or every voxel along the axis it crosses fastest (1.90% and 1.86% on the CPU).
TEST_P(ProjectorBackend, ForwardMatchesAnalyticLineIntegrals) {
  const auto ph = make_phantom();
  ProjectionStack exact = make_scan(12, 360, 96, 80, 1.0);
  phantom::project(ph, exact);
  Volume vol = truth(ph, make_grid(64, 1.0));
  ProjectorOptions o;
  o.device = GetParam();
  for (double f : {0.5, 1.0}) {
    o.step_fraction = f;
    ProjectionStack y = exact;
    make_projector(o)->forward(vol, y);
    const double e = rel_l2(y.data, exact.data);
    EXPECT_LT(e, 0.02) << "step fraction " << f << ": relative L2 " << e;
  }
}

// Each ray samples step_fraction of a voxel along the index axis it crosses fastest: at
// a fraction 1/n its samples land n to a voxel along that axis, so the hat functions of
// one voxel plane across it sum to n at any phase, and the forward projection of a plane
// of ones is exactly the ray's length per voxel along that axis, 1 / |d_A| mm. On a grid
// of 1.5 x 1 x 0.75 mm, a step of the smallest spacing instead (0.75 mm: about half a
// voxel along x for rays along x, not exactly) is off by up to 1% a ray.
TEST_P(ProjectorBackend, RaysSampleAFractionOfAVoxelAlongTheirFastestAxis) {
  ProjectionStack y = make_scan(4, 360, 40, 32, 1.0);
  Volume x = Volume::centred(40, 48, 64, {1.5, 1.0, 0.75});
  const std::int64_t i0 = 20;
  for (std::int64_t k = 0; k < x.size[2]; ++k)
    for (std::int64_t j = 0; j < x.size[1]; ++j) x.at(i0, j, k) = 1.f;
  const auto vv = y.geometry.vectors();
  for (double f : {1.0, 0.5}) {
    ProjectorOptions o;
    o.device = GetParam();
    o.step_fraction = f;
    ProjectionStack p = y;
    make_projector(o)->forward(x, p);
    int checked = 0;
    double worst = 0;
    for (std::size_t v = 0; v < vv.size(); ++v) {
      for (std::int64_t j = 0; j < y.nv(); ++j) {
        for (std::int64_t i = 0; i < y.nu(); ++i) {
          Vec3 u;
          double len = 0;
          for (int a = 0; a < 3; ++a) {
            u[a] = vv[v].det_origin_mm[a] + double(i) * vv[v].det_u_mm[a] + double(j) * vv[v].det_v_mm[a] - vv[v].source_mm[a];
            len += u[a] * u[a];
          }
          double d[3];
          for (int a = 0; a < 3; ++a) d[a] = u[a] / std::sqrt(len) / x.spacing_mm[a];
          // Rays that cross axis 0 fastest and meet the plane well inside it.
          if (!(std::abs(d[0]) > std::abs(d[1]) && std::abs(d[0]) > std::abs(d[2]))) continue;
          const Vec3 s0 = x.continuous_index(vv[v].source_mm);
          const double t = (double(i0) - s0[0]) / d[0];
          const double cj = s0[1] + t * d[1], ck = s0[2] + t * d[2];
          if (cj < 2 || cj > double(x.size[1]) - 3 || ck < 2 || ck > double(x.size[2]) - 3) continue;
          const double got = p.data[(v * y.nv() + j) * y.nu() + i], want = 1.0 / std::abs(d[0]);
          worst = std::max(worst, std::abs(got - want) / want);
          ++checked;
        }
      }
    }
    EXPECT_GT(checked, 1000) << "fraction " << f;
    EXPECT_LT(worst, 2e-6) << "fraction " << f << ": the plane's hat functions do not sum to one a voxel (" << checked << " rays)";
  }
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

// The same agreement on the geometry of a real phase bin: clusters of 4 views every 30
// degrees with up to 0.3 degrees of jitter, half fan, a tilted grid. Error budget of the
// 1e-4 bounds (exact interpolation both ways): the GPU computes sample positions and
// trilinear weights in float against double on the CPU, about 1e-6 relative per sample
// on this grid's 40 voxels, and sums a ray's up to 100 samples in float (a few 1e-6);
// back projection adds atomically in any order (float rounding, 1e-6). A sample lost at
// a ray's end costs about 1/100.
TEST(ProjectorCpuCuda, AgreeOnAPhaseBin) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  std::vector<std::int64_t> bin;
  for (std::int64_t k = 0; k < 240; ++k)
    if (k % 20 < 4) bin.push_back(k);
  ProjectionStack y = make_scan(240, 360, 48, 40, 1.3, 9.0).subset(bin);
  std::mt19937 gen(12);
  std::uniform_real_distribution<double> jitter(-0.3, 0.3);
  for (auto& g : y.geometry.views) g.gantry_angle_rad += jitter(gen) * kPi / 180.0;
  Volume x = Volume::centred(40, 36, 30, {1.2, 1.2, 1.5});
  const double c = std::cos(0.2), s = std::sin(0.2);
  x.direction = {c, -s, 0, s, c, 0, 0, 0, 1};
  fill_random(x.data, 13);
  ProjectorOptions oc, og;
  oc.device = Device::Cpu;
  og.device = Device::Cuda;
  ProjectionStack yc = y, yg = y;
  make_projector(oc)->forward(x, yc);
  make_projector(og)->forward(x, yg);
  ProjectionStack r = y;
  fill_random(r.data, 14);
  Volume bc = x, bg = x;
  make_projector(oc)->back(r, bc);
  make_projector(og)->back(r, bg);
  const double ef = rel_l2(yg.data, yc.data), eb = rel_l2(bg.data, bc.data);
  std::printf("phase bin: cpu/cuda forward %.2e, back %.2e\n", ef, eb);
  EXPECT_LT(ef, 1e-4);
  EXPECT_LT(eb, 1e-4);
}

// The launch variants the benchmark compares (bench_recon_gpu tune) compute the same
// samples: the interior fast path of the exact projector (no bounds tests where all
// eight corners are inside), other block shapes, four samples per loop iteration; in
// back projection one vector atomic for the two x-neighbour corners, a ray's shared
// cells merged in registers before they are written, or a tile's rays summed into a
// brick of shared memory (mode 3). The
// forward views are bit for bit those of the defaults; the back projection differs
// in the order of its atomic adds, and mode 3's brick sums in fixed point (each corner
// share rounded to about 3e-7 of the block's largest value: kFixedPointBack).
TEST(ProjectorCuda, LaunchVariantsMatchDefaults) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  ProjectionStack y = make_scan(12, 360, 48, 40, 1.3, 7.0, 11.0);
  ProjectionStack r = y;
  fill_random(r.data, 8);
  Volume x = Volume::centred(30, 26, 22, {1.1, 0.9, 1.3}, {1.5, -2.0, 0.5});
  fill_random(x.data, 9);
  ProjectorOptions o;
  o.device = Device::Cuda;
  o.step_fraction = 0.7;
  auto run = [&](bool texture, ProjectionStack& f, Volume& b) {
    o.interpolation = texture ? Interpolation::Texture : Interpolation::Exact;
    f = y;
    b = x;
    make_projector(o)->forward(x, f);
    if (!texture) make_projector(o)->back(r, b);
  };
  cuda::Tuning& tu = cuda::tuning();
  const cuda::Tuning keep = tu;
  ProjectionStack f0, t0, f1, t1;
  Volume b0, b1, unused;
  run(false, f0, b0);
  run(true, t0, unused);
  struct Variant {
    bool fast;
    int bx, by, unroll;
    int back_mode;
  };
  for (const Variant v : {Variant{true, 32, 8, 1, 0}, Variant{false, 16, 16, 1, 2}, Variant{true, 8, 32, 4, 1},
                          Variant{false, 64, 4, 4, 2}, Variant{false, 32, 8, 1, 3}, Variant{false, 16, 16, 4, 3}}) {
    tu.exact_fast = tu.back_fast = v.fast;
    tu.back_mode = v.back_mode;
    tu.forward_tiled = v.back_mode == 3;  // the others run forward_kernel against the tiled default's views
    tu.tex_block_x = tu.exact_block_x = tu.back_block_x = v.bx;
    tu.tex_block_y = tu.exact_block_y = tu.back_block_y = v.by;
    tu.tex_unroll = tu.exact_unroll = v.unroll;
    run(false, f1, b1);
    run(true, t1, unused);
    EXPECT_TRUE(f1.data == f0.data) << "exact forward, fast " << v.fast << " block " << v.bx << "x" << v.by << " unroll " << v.unroll;
    EXPECT_TRUE(t1.data == t0.data) << "texture forward, block " << v.bx << "x" << v.by << " unroll " << v.unroll;
    EXPECT_LT(rel_l2(b1.data, b0.data), kFixedPointBack) << "back, fast " << v.fast << " block " << v.bx << "x" << v.by << " mode " << v.back_mode;
  }
  tu = keep;
}

// The tiled back projection sums in 32-bit fixed point: twice the same views give the
// same volume bit for bit (float atomics would add in the order the blocks run), on the
// brick's path and on the path of boxes too large for it.
TEST(ProjectorCuda, TiledBackProjectionIsReproducible) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  cuda::Tuning& tu = cuda::tuning();
  const cuda::Tuning keep = tu;
  tu.back_mode = 3;
  for (const double pixel : {1.3, 6.0}) {
    ProjectionStack r = make_scan(23, 360, 40, 30, pixel, 9.0, 11.0);
    fill_random(r.data, 21);
    for (auto& v : r.data) v -= 0.4f;
    ProjectorOptions o;
    o.device = Device::Cuda;
    Volume a = Volume::centred(44, 40, 36, {pixel > 2 ? 0.25 : 1.1, pixel > 2 ? 0.25 : 1.1, pixel > 2 ? 0.25 : 1.1}), b = a;
    make_projector(o)->back(r, a);
    make_projector(o)->back(r, b);
    EXPECT_TRUE(a.data == b.data) << "pixel " << pixel << ": relative L2 " << rel_l2(a.data, b.data);
    double norm = 0;
    for (float v : a.data) norm += double(v) * v;
    EXPECT_GT(norm, 0.0);
  }
  tu = keep;
}

// The fixed-point brick at its limits: every ray of a tile through the same few cells
// with one value (the cell sums nearest the scale's bound), values spread over nine
// decades in one view, and a non-finite value, which must reach the volume (the float
// path takes such a block) rather than be lost or wrap around.
TEST(ProjectorCuda, TiledBackProjectionAtTheFixedPointsLimits) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  cuda::Tuning& tu = cuda::tuning();
  const cuda::Tuning keep = tu;
  ProjectorOptions o;
  o.device = Device::Cuda;
  o.interpolation = Interpolation::Exact;
  auto both = [&](const ProjectionStack& r, Volume& b2, Volume& b3) {
    tu.back_mode = 2;
    make_projector(o)->back(r, b2);
    tu.back_mode = 3;
    make_projector(o)->back(r, b3);
    tu = keep;
  };
  {  // 0.02 mm pixels under 4 mm voxels: a 32 x 8 tile's rays all cross the same cells
    ProjectionStack r = make_scan(5, 360, 64, 32, 0.02);
    for (auto& v : r.data) v = 1.0f;
    Volume b2 = Volume::centred(12, 12, 10, {4.0, 4.0, 4.0}), b3 = b2;
    both(r, b2, b3);
    float lo = 0.f;
    for (float v : b3.data) lo = std::min(lo, v);
    EXPECT_EQ(lo, 0.f) << "a cell's sum wrapped around";
    EXPECT_LT(rel_l2(b3.data, b2.data), kFixedPointBack);
  }
  {  // a phase bin's 40 views over 12 degrees, every pixel at one bright value: each
     // cell's sum is its share of max |y| max P^T 1, the bound the 32-bit sums are scaled
     // to (the peak cell within rounding of it)
    ProjectionStack r = make_scan(40, 12, 48, 40, 1.3, 9.0, 30.0, false);
    for (auto& v : r.data) v = 3.0e4f;
    Volume b2 = Volume::centred(36, 32, 28, {1.1, 1.1, 1.1}), b3 = b2;
    both(r, b2, b3);
    float lo = 0.f, hi2 = 0.f, hi3 = 0.f;
    for (std::size_t k = 0; k < b3.data.size(); ++k) lo = std::min(lo, b3.data[k]), hi2 = std::max(hi2, b2.data[k]), hi3 = std::max(hi3, b3.data[k]);
    EXPECT_EQ(lo, 0.f) << "a cell's sum wrapped around";
    EXPECT_NEAR(hi3 / hi2, 1.0, 1e-5);
    EXPECT_LT(rel_l2(b3.data, b2.data), kFixedPointBack);
  }
  {  // nine decades in one view
    ProjectionStack r = make_scan(7, 360, 40, 30, 1.3);
    fill_random(r.data, 12);
    for (std::size_t k = 0; k < r.data.size(); ++k) r.data[k] *= std::pow(10.0f, static_cast<float>(k % 10) - 3.0f);
    Volume b2 = Volume::centred(40, 36, 32, {1.1, 1.1, 1.1}), b3 = b2;
    both(r, b2, b3);
    EXPECT_LT(rel_l2(b3.data, b2.data), kFixedPointBack);
  }
  {  // a NaN pixel
    ProjectionStack r = make_scan(3, 360, 40, 30, 1.3);
    for (auto& v : r.data) v = 1.0f;
    r.data[r.data.size() / 2 + 20] = std::numeric_limits<float>::quiet_NaN();
    Volume b2 = Volume::centred(40, 36, 32, {1.1, 1.1, 1.1}), b3 = b2;
    both(r, b2, b3);
    std::size_t n2 = 0, n3 = 0;
    for (std::size_t k = 0; k < b2.data.size(); ++k) n2 += std::isnan(b2.data[k]), n3 += std::isnan(b3.data[k]);
    EXPECT_GT(n2, 0u);
    EXPECT_GT(n3, 0u) << "the NaN was lost";
  }
}

// The tiled back projection (a tile's rays summed into a brick of shared memory, chunk
// by chunk along the tile's dominant axis), and the tiled forward, on both of their paths: small voxels under
// large pixels, where a tile's box overflows the brick and its samples add straight to
// the volume, and the restore's grid, where the brick holds it. Each is an exact adjoint
// of the forward (signed data) and gives mode 2's image up to the order of the adds, on
// phase-bin geometry with irregular angles and a half-fan offset.
TEST(ProjectorCuda, TiledBackProjectionIsTheExactAdjoint) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  cuda::Tuning& tu = cuda::tuning();
  const cuda::Tuning keep = tu;
  struct Case {
    const char* what;
    double pixel_mm, voxel_mm;
    int n;
  };
  for (const Case c : {Case{"brick holds the tile", 1.3, 1.1, 40}, Case{"brick overflows", 6.0, 0.25, 48}}) {
    ProjectionStack y = make_scan(11, 360, 40, 30, c.pixel_mm, 9.0, 11.0);
    for (std::size_t k = 0; k < y.geometry.views.size(); ++k)
      y.geometry.views[k].gantry_angle_rad = 0.37 * double(k / 3) * 2.1 + 0.05 * double(k % 3);
    ProjectionStack r = y;
    fill_random(r.data, 4);
    for (auto& v : r.data) v -= 0.5f;
    Volume x = Volume::centred(c.n, c.n - 4, c.n - 8, {c.voxel_mm, c.voxel_mm, c.voxel_mm});
    fill_random(x.data, 3);
    for (auto& v : x.data) v -= 0.5f;
    ProjectorOptions o;
    o.device = Device::Cuda;
    o.interpolation = Interpolation::Exact;
    ProjectionStack f = y;
    make_projector(o)->forward(x, f);
    Volume b2 = x, b3 = x;
    tu.back_mode = 2;
    make_projector(o)->back(r, b2);
    tu.back_mode = 3;
    make_projector(o)->back(r, b3);
    tu = keep;
    EXPECT_LT(rel_l2(b3.data, b2.data), kFixedPointBack) << c.what;
    // Signed data: the dot products cancel (about 3 from terms whose magnitudes sum to
    // about 6000), so the mismatch is held against that sum, the scale at which the
    // operators round: 1e-6 of it. A corner dropped from every sample costs about 3e-3 of
    // it, one ray of the 13 200 about 1e-4.
    const double lhs = dot(f.data, r.data), rhs = dot(x.data, b3.data);
    double terms = 0;
    for (std::size_t k = 0; k < f.data.size(); ++k) terms += std::abs(double(f.data[k]) * double(r.data[k]));
    std::printf("%s: <P x, r> %.6g, <x, P^T r> %.6g, mismatch %.2e of the terms' %.4g\n", c.what, lhs, rhs,
                std::abs(lhs - rhs) / terms, terms);
    EXPECT_LT(std::abs(lhs - rhs), 1e-6 * terms) << c.what << ": " << lhs << " " << rhs << " (terms " << terms << ")";
    // The tiled forward (the volume read from a shared-memory brick) takes the same
    // samples in the same order with the same arithmetic: forward_kernel's views bit for bit.
    ProjectionStack ft = y;
    tu.forward_tiled = true;
    make_projector(o)->forward(x, ft);
    tu = keep;
    tu.forward_tiled = false;
    ProjectionStack fp = y;
    make_projector(o)->forward(x, fp);
    tu = keep;
    EXPECT_TRUE(ft.data == fp.data) << c.what << ": tiled forward against forward_kernel, relative L2 " << rel_l2(ft.data, fp.data);
  }
}

// A volume too large for the card is projected slab by slab (planes along the third
// index axis, views in batches) and gives the unsplit result: exact interpolation within
// 1e-6 relative L2 (the per-sample arithmetic is the same; only a ray's partial sums
// are added in another order where it runs towards decreasing z, and back projection's
// atomic adds come in any order anyway), texture interpolation within 1e-3 (the slab's
// texture coordinate is rounded differently). The volume is tilted about x so that
// rays cross many planes. Two limits: views in batches beside thin slabs, and all views
// resident beside thicker ones. A limit below the reserve throws.
TEST(ProjectorCuda, SplitMatchesWhole) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  ProjectionStack y = make_scan(23, 360, 48, 40, 1.3, 7.0, 11.0);
  for (std::size_t k = 0; k < y.geometry.views.size(); ++k) y.geometry.views[k].out_of_plane_angle_rad = 0.05 * std::sin(double(k));
  ProjectionStack r = y;
  fill_random(r.data, 6);
  const std::uint64_t view = static_cast<std::uint64_t>(y.pixels_per_view()) * 4;
  struct Case {
    Volume x;
    std::uint64_t limit;
    bool batched;  // views come in several batches
  };
  std::vector<Case> cases;
  {
    Volume x = Volume::centred(30, 26, 22, {1.1, 0.9, 1.3}, {1.5, -2.0, 0.5});
    const std::uint64_t plane = 30 * 26 * 4;
    cases.push_back({x, detail::kProjectorReserveBytes + 2 * view + 8 * plane, true});
  }
  {
    Volume x = Volume::centred(40, 36, 60, {0.9, 1.0, 0.6}, {-1.0, 0.5, 2.0});
    const std::uint64_t plane = 40 * 36 * 4;
    cases.push_back({x, detail::kProjectorReserveBytes + 23 * view + 20 * plane, false});
  }
  for (auto& c : cases) {
    const double cs = std::cos(0.4), sn = std::sin(0.4);
    c.x.direction = {1, 0, 0, 0, cs, -sn, 0, sn, cs};
    fill_random(c.x.data, 7);
    ProjectorOptions o;
    o.device = Device::Cuda;
    o.step_fraction = 0.7;
    ProjectionStack fw = y, fs = y, tw = y, ts = y;
    Volume bw = c.x, bs = c.x;
    const ReconSummary s_whole = make_projector(o)->forward(c.x, fw);
    make_projector(o)->back(r, bw);
    EXPECT_EQ(s_whole.slabs, 1);
    o.device_memory_limit_bytes = c.limit;
    const ReconSummary sf = make_projector(o)->forward(c.x, fs);
    const ReconSummary sb = make_projector(o)->back(r, bs);
    std::printf("split forward: %d slabs, %d batches: %s\n", sf.slabs, sf.view_batches, sf.notes.c_str());
    EXPECT_GE(sf.slabs, c.batched ? 3 : 2);
    EXPECT_EQ(sf.view_batches > 1, c.batched);
    EXPECT_EQ(sb.slabs, sf.slabs);
    EXPECT_EQ(sb.view_batches, sf.view_batches);
    EXPECT_NE(sf.notes.find("slab(s)"), std::string::npos) << sf.notes;
    const double ef = rel_l2(fs.data, fw.data), eb = rel_l2(bs.data, bw.data);
    std::printf("split against whole: forward %.3g, back %.3g\n", ef, eb);
    EXPECT_LT(ef, 1e-6);
    EXPECT_LT(eb, 1e-6);
    // Adjointness of the split pair itself.
    const double lhs = dot(fs.data, r.data), rhs = dot(c.x.data, bs.data);
    EXPECT_NEAR(lhs / rhs, 1.0, 1e-5) << "lhs " << lhs << " rhs " << rhs;
    o.interpolation = Interpolation::Texture;
    o.device_memory_limit_bytes = 0;
    make_projector(o)->forward(c.x, tw);
    o.device_memory_limit_bytes = c.limit;
    const ReconSummary st = make_projector(o)->forward(c.x, ts);
    EXPECT_EQ(st.slabs, sf.slabs);
    const double et = rel_l2(ts.data, tw.data);
    std::printf("split texture against whole texture: %.3g\n", et);
    EXPECT_LT(et, 1e-3);
    o.interpolation = Interpolation::Exact;
    o.device_memory_limit_bytes = 1024;
    EXPECT_THROW(make_projector(o)->forward(c.x, fs), DeviceOutOfMemory);
    EXPECT_THROW(make_projector(o)->back(r, bs), DeviceOutOfMemory);
  }
}

// The CUDA projector's memory plan, on the CPU: within the limit, the slabs cover the
// volume, the volume stays whole when it fits beside a view, and only a limit below two
// planes and one view (past the reserve) throws.
TEST(ProjectorSplit, PlanFitsLimitAndCoversVolume) {
  using detail::kProjectorReserveBytes;
  int split = 0, resident = 0;
  for (std::int64_t nz : {1, 2, 5, 22, 300})
    for (std::int64_t views : {1, 23, 700}) {
      const std::int64_t nx = 30, ny = 26, ppv = 48 * 40;
      const std::uint64_t plane = nx * ny * 4, view = ppv * 4;
      for (std::uint64_t k : {0, 1, 2, 3, 17, 40, 299, 300, 301})
        for (std::uint64_t b : {1, 2, 23, 700})
          for (std::uint64_t extra : {0, 1, 4095}) {
            const std::uint64_t limit = kProjectorReserveBytes + k * plane + b * view + extra;
            const std::uint64_t least = kProjectorReserveBytes + std::min<std::uint64_t>(2, nz) * plane + view;
            if (limit < kProjectorReserveBytes + 2 * plane + view &&
                limit < kProjectorReserveBytes + nz * plane + view) {
              EXPECT_THROW(detail::plan_projector(limit, nx, ny, nz, ppv, views, "test"), DeviceOutOfMemory)
                  << nz << " " << views << " " << limit;
              continue;
            }
            ASSERT_GE(limit, least);
            const detail::ProjectorPlan p = detail::plan_projector(limit, nx, ny, nz, ppv, views, "test");
            const std::string at = std::to_string(nz) + " planes, " + std::to_string(views) + " views, limit " + std::to_string(limit);
            ASSERT_GE(p.planes, 1) << at;
            ASSERT_GE(p.batch, 1) << at;
            EXPECT_LE(kProjectorReserveBytes + p.buffer_planes() * plane + p.batch * view, limit) << at;
            EXPECT_EQ(p.slabs, (nz + p.planes - 1) / p.planes) << at;
            EXPECT_EQ(p.batches, (views + p.batch - 1) / p.batch) << at;
            EXPECT_LE(p.batch, views) << at;
            EXPECT_EQ(p.limit, limit);
            if (kProjectorReserveBytes + nz * plane + view <= limit) {
              EXPECT_EQ(p.slabs, 1) << at;
              EXPECT_EQ(p.planes, nz) << at;
              EXPECT_LE(p.batch, detail::kProjectorViewsPerLaunch) << at;
            } else {
              EXPECT_GE(p.slabs, 2) << at;
              EXPECT_LT(p.planes, nz) << at;
              ++split;
              if (p.batches == 1) ++resident;
              // No more views than fit, and no fewer than leave a useful slab.
              if (p.batch < views && p.batch > 1) EXPECT_GE(p.planes, detail::kProjectorSlabPlanes) << at;
            }
            EXPECT_EQ(detail::describe(p).empty(), p.slabs == 1 && p.batches == 1) << at;
          }
    }
  EXPECT_GT(split, 20);
  EXPECT_GT(resident, 0);
  // The boundary: two planes and one view past the reserve is the least that runs.
  const std::uint64_t least = kProjectorReserveBytes + 2 * 3120 + 7680;
  const detail::ProjectorPlan p = detail::plan_projector(least, 30, 26, 22, 48 * 40, 23, "test");
  EXPECT_EQ(p.planes, 1);
  EXPECT_EQ(p.slabs, 22);
  EXPECT_EQ(p.batch, 1);
  EXPECT_THROW(detail::plan_projector(least - 1, 30, 26, 22, 48 * 40, 23, "test"), DeviceOutOfMemory);
  EXPECT_THROW(detail::plan_projector(1024, 30, 26, 22, 48 * 40, 23, "test"), DeviceOutOfMemory);
  const std::string d = detail::describe(p);
  EXPECT_NE(d.find("22 slab(s) of up to 1 planes, views in 23 batch(es)"), std::string::npos) << d;
}

// first_sample_where (a bisection started from the real crossing, both ends of its
// bracket confirmed by the predicate) is the first sample a linear scan finds, for rays
// up, down, nearly flat and long, and for bounds on and off the samples.
TEST(ProjectorSplit, FirstSampleWhereIsTheLinearScans) {
  std::mt19937 gen(5);
  std::uniform_real_distribution<float> ub(-40.f, 600.f), ud(-1.2f, 1.2f), uv(-50.f, 650.f);
  std::uniform_int_distribution<int> un(0, 900), ukind(0, 4);
  std::int64_t bad = 0, cases = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    float bz = ub(gen), dz = ud(gen), v = uv(gen);
    const int ns = un(gen), kind = ukind(gen);
    if (kind == 0) dz = (gen() % 2 ? 1.f : -1.f) * 3e-7f;
    if (kind == 1) v = fmaf(static_cast<float>(gen() % (ns + 1)), dz, bz);  // v on a sample
    if (kind == 2) dz = 0.f;
    for (bool at_least : {true, false}) {
      if ((dz >= 0.f) != at_least) continue;  // the predicate's monotone sense, as owned_samples uses it
      int scan = ns;
      for (int m = 0; m < ns; ++m) {
        const float z = fmaf(static_cast<float>(m), dz, bz);
        if (at_least ? z >= v : z < v) {
          scan = m;
          break;
        }
      }
      ++cases;
      if (detail::first_sample_where(bz, dz, ns, v, at_least) != scan) ++bad;
    }
  }
  EXPECT_GT(cases, 15000);
  EXPECT_EQ(bad, 0);
}

// Every ray sample, at the float position the kernels compute, is owned by exactly one
// slab: the one holding floor(z) (the first below the volume, the last above it), and
// that slab holds every plane the sample's trilinear read touches. Rays run up, down and
// flat, with samples on plane boundaries and outside the volume.
TEST(ProjectorSplit, EverySampleHasOneSlab) {
  std::mt19937 gen(11);
  std::uniform_real_distribution<float> ub(-3.f, 25.f), ud(-0.9f, 0.9f);
  std::uniform_int_distribution<int> un(0, 160), ukind(0, 5);
  const std::int64_t nz = 22;
  std::int64_t samples = 0, bad_owner = 0, bad_read = 0;
  for (std::int64_t planes : {1, 2, 3, 7, 21}) {
    detail::ProjectorPlan p;
    p.planes = planes;
    p.slabs = static_cast<int>((nz + planes - 1) / planes);
    p.batch = 1;
    for (int trial = 0; trial < 3000; ++trial) {
      float bz = ub(gen), dz = ud(gen);
      const int kind = ukind(gen), ns = un(gen);
      if (kind == 0) dz = 0.f;
      if (kind == 1) dz = (gen() % 2 ? 1.f : -1.f) * 1e-7f;
      if (kind == 2) bz = std::floor(bz), dz = (gen() % 2 ? 0.25f : -0.5f);  // samples exactly on planes
      if (kind == 3) dz = gen() % 2 ? -0.f : 0.f, bz = std::floor(bz);
      std::vector<int> owner(static_cast<std::size_t>(ns), -1);
      for (int s = 0; s < p.slabs; ++s) {
        const detail::SlabBounds b = detail::slab_bounds(p, s, nz);
        int ma = 0, mb = 0;
        detail::owned_samples(bz, dz, ns, b.lo, b.hi, &ma, &mb);
        ASSERT_LE(0, ma);
        ASSERT_LE(ma, mb);
        ASSERT_LE(mb, ns);
        for (int m = ma; m < mb; ++m) {
          if (owner[m] >= 0) ++bad_owner;
          owner[m] = s;
          const float z = fmaf(static_cast<float>(m), dz, bz);
          const std::int64_t k = static_cast<std::int64_t>(std::floor(z));
          for (std::int64_t kk : {k, k + 1})
            if (kk >= 0 && kk < nz && (kk < b.k0 || kk >= b.k0 + b.planes_held)) ++bad_read;
        }
      }
      for (int m = 0; m < ns; ++m) {
        ++samples;
        const float z = fmaf(static_cast<float>(m), dz, bz);
        const std::int64_t k = std::min<std::int64_t>(std::max<std::int64_t>(static_cast<std::int64_t>(std::floor(z)), 0), nz - 1);
        if (owner[m] != static_cast<int>(k / planes)) ++bad_owner;
      }
    }
  }
  EXPECT_GT(samples, 100000);
  EXPECT_EQ(bad_owner, 0);
  EXPECT_EQ(bad_read, 0);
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

// FDK against the analytic phantom: full fan, half fan, short scan; CPU/CUDA agreement;
// splitting on the GPU; options and bad input.
#include <gtest/gtest.h>

#include <cstdio>
#include <thread>

#include "ct4d/core/errors.hpp"
#include "recon_internal.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

constexpr double kMuWater = 0.0195;

struct Scores {
  double rmse_rel;  // RMSE / mu_water in the ROI
  double ncc;
};

Scores score(const Volume& rec, const Volume& ref) {
  const auto idx = roi(ref, 26.0, 16.0);
  return {rmse(rec.data, ref.data, idx) / kMuWater, ncc(rec.data, ref.data, idx)};
}

class FdkBackend : public ::testing::TestWithParam<Device> {
 protected:
  void SetUp() override { CT4D_SKIP_WITHOUT(GetParam()); }
  static const phantom::AnalyticPhantom& ph() {
    static const auto p = make_phantom();
    return p;
  }
  static const Volume& ref() {
    static const Volume t = truth(ph(), make_grid());
    return t;
  }
  Volume recon(ProjectionStack p, FdkOptions o, ReconSummary* s = nullptr) {
    phantom::project(ph(), p);
    o.device = GetParam();
    Volume v = make_grid();
    const ReconSummary r = fdk(p, v, o);
    if (s) *s = r;
    return v;
  }
  static const Volume& full_fan_cpu() {
    static const Volume v = [] {
      ProjectionStack p = make_scan(120, 360, 112, 96, 1.0);
      phantom::project(ph(), p);
      Volume out = make_grid();
      FdkOptions o;
      o.device = Device::Cpu;
      fdk(p, out, o);
      return out;
    }();
    return v;
  }
};

// Full fan, 120 views, Ram-Lak: RMSE below 4% of water and NCC above 0.995 inside the
// central cylinder (edges of the sharp ellipsoids dominate the residual; measured 2.3%
// and 0.9987 on the CPU).
TEST_P(FdkBackend, FullFanMatchesTruth) {
  ReconSummary s;
  const Volume v = recon(make_scan(120, 360, 112, 96, 1.0), {}, &s);
  const Scores sc = score(v, ref());
  std::printf("full fan %s: rmse %.4f of water, ncc %.5f\n", to_string(GetParam()).c_str(), sc.rmse_rel, sc.ncc);
  EXPECT_FALSE(s.short_scan);
  EXPECT_FALSE(s.displaced_detector);
  // An equally spaced full turn of 120 views on a square grid: the GPU takes its quad kernel.
  EXPECT_EQ(s.kernel, GetParam() == Device::Cpu ? BackprojectKernel::Cpu : BackprojectKernel::Quads) << s.notes;
  EXPECT_LT(sc.rmse_rel, 0.04);
  EXPECT_GT(sc.ncc, 0.995);
  // Quantitative: the mean inside the body's water region matches within 1%.
  double m = 0, t = 0;
  for (auto i : roi(ref(), 5.0, 5.0)) m += v.data[i], t += ref().data[i];
  EXPECT_NEAR(m / t, 1.0, 0.01);
}

// Half fan: detector shifted 24 mm along u (overlap 15 mm), full turn. Same bounds
// against the truth; the seam (overlap weights) leaves at most 2% of water RMSE against
// the full-fan image (measured 0.9%).
TEST_P(FdkBackend, HalfFanMatchesTruthWithoutSeam) {
  ReconSummary s;
  const Volume v = recon(make_scan(120, 360, 64, 96, 1.0, 24.0), {}, &s);
  const Scores sc = score(v, ref());
  const Scores seam = score(v, full_fan_cpu());
  std::printf("half fan %s: rmse %.4f, ncc %.5f; against full fan %.4f (%s)\n", to_string(GetParam()).c_str(), sc.rmse_rel,
              sc.ncc, seam.rmse_rel, s.notes.c_str());
  EXPECT_TRUE(s.displaced_detector);
  EXPECT_NEAR(s.overlap_half_width_mm, 7.5, 1e-6);
  EXPECT_LT(sc.rmse_rel, 0.04);
  EXPECT_GT(sc.ncc, 0.995);
  EXPECT_LT(seam.rmse_rel, 0.02);
}

// Short scan of 200 degrees (180 + 2 x 2.1 fan + overscan), Parker weights: within 4%
// RMSE of the truth and 3% of the full-scan image (measured 2.3% and 1.4%), starting
// anywhere on the circle.
TEST_P(FdkBackend, ShortScanParker) {
  for (double start : {0.0, 250.0}) {
    ReconSummary s;
    const Volume v = recon(make_scan(81, 200, 112, 96, 1.0, 0.0, start, false), {}, &s);
    const Scores sc = score(v, ref());
    const Scores art = score(v, full_fan_cpu());
    std::printf("short scan from %g %s: rmse %.4f, ncc %.5f; against full %.4f (%s)\n", start, to_string(GetParam()).c_str(),
                sc.rmse_rel, sc.ncc, art.rmse_rel, s.notes.c_str());
    EXPECT_TRUE(s.short_scan);
    EXPECT_NEAR(s.arc_rad * 180 / kPi, 200.0, 1e-6);
    EXPECT_LT(sc.rmse_rel, 0.04);
    EXPECT_GT(sc.ncc, 0.995);
    EXPECT_LT(art.rmse_rel, 0.03);
  }
}

// A grid whose first index axis is the rotation axis (no axial fast path) gives the
// same values at the same points as the usual grid: 1e-5 relative on the CPU, 3e-4 on
// CUDA. There the usual grid runs the quad-view kernel (half-precision texels) and the
// turned one the plain kernel; the texture unit's bilinear weights have 8 fractional
// bits, so two float expressions of one detector coordinate can round to different
// weights (measured 2.1e-5 on an H100 with pairs against plain; quads against plain
// 7.8e-5 at 60 views, see FdkCuda.QuadViewsMatchPlain; CPU and CUDA differ by 3.8e-4). A
// grid read with its axes mixed up would differ by order 1.
TEST_P(FdkBackend, AnyGridOrientationGivesTheSameImage) {
  ProjectionStack p = make_scan(60, 360, 112, 96, 1.0);
  phantom::project(ph(), p);
  FdkOptions o;
  o.device = GetParam();
  Volume a = make_grid(32, 2.0);
  Volume b = a;
  b.direction = {0, 0, 1, 0, 1, 0, 1, 0, 0};  // i along z, j along y, k along x
  fdk(p, a, o);
  fdk(p, b, o);
  std::vector<float> bt(a.data.size());
  for (std::int64_t k = 0; k < 32; ++k)
    for (std::int64_t j = 0; j < 32; ++j)
      for (std::int64_t i = 0; i < 32; ++i) bt[a.index(i, j, k)] = b.at(k, j, i);
  EXPECT_LT(rel_l2(bt, a.data), GetParam() == Device::Cuda ? 3e-4 : 1e-5);
}

// The views of one breathing-phase bin of a full scan: clusters of 4 views (1.5 degrees
// apart) every 30 degrees, so 25.5-degree gaps all round. That is a sparse full scan:
// auto must weight it as one (no Parker weights), and doing so is closer to the truth
// than forcing Parker weights over the 334.5 degrees the views span.
TEST_P(FdkBackend, PhaseBinOfAFullScanIsNotAShortScan) {
  ProjectionStack all = make_scan(240, 360, 112, 96, 1.0);
  std::vector<std::int64_t> bin;
  for (std::int64_t k = 0; k < 240; ++k)
    if (k % 20 < 4) bin.push_back(k);
  ProjectionStack p = all.subset(bin);
  ReconSummary s_auto, s_on;
  const Volume v_auto = recon(p, {}, &s_auto);
  FdkOptions on;
  on.short_scan = Toggle::On;
  const Volume v_on = recon(p, on, &s_on);
  const Scores a = score(v_auto, ref()), b = score(v_on, ref());
  std::printf("phase bin %s: auto rmse %.4f ncc %.4f; Parker forced rmse %.4f ncc %.4f\n", to_string(GetParam()).c_str(),
              a.rmse_rel, a.ncc, b.rmse_rel, b.ncc);
  EXPECT_FALSE(s_auto.short_scan) << s_auto.notes;
  EXPECT_TRUE(s_on.short_scan);
  EXPECT_LT(a.rmse_rel, b.rmse_rel);
}

INSTANTIATE_TEST_SUITE_P(Both, FdkBackend, ::testing::Values(Device::Cpu, Device::Cuda), device_name);

// Limited arc (60 degrees, tomosynthesis): weighted, finite, and said so.
TEST(Fdk, LimitedArcIsFlagged) {
  ProjectionStack p = make_scan(31, 60, 112, 96, 1.0, 0.0, 0.0, false);
  phantom::project(make_phantom(), p);
  Volume v = make_grid(32, 2.0);
  FdkOptions o;
  o.device = Device::Cpu;
  const ReconSummary s = fdk(p, v, o);
  EXPECT_TRUE(s.short_scan);
  EXPECT_NE(s.notes.find("limited arc"), std::string::npos) << s.notes;
  for (float x : v.data) ASSERT_TRUE(std::isfinite(x));
}

// CPU and CUDA agree within 2e-3 relative L2 (texture bilinear weights have 8 bits).
TEST(FdkCpuCuda, Agree) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  ProjectionStack p = make_scan(60, 360, 112, 96, 1.0);
  phantom::project(make_phantom(), p);
  FdkOptions o;
  o.window = RampWindow::SheppLogan;
  Volume a = make_grid(), b = make_grid();
  o.device = Device::Cpu;
  fdk(p, a, o);
  o.device = Device::Cuda;
  fdk(p, b, o);
  const double e = rel_l2(b.data, a.data);
  std::printf("fdk cpu/cuda relative L2 %.2e\n", e);
  EXPECT_LT(e, 2e-3);
}

// CPU and CUDA on the geometry real scans have, which the packed kernels never take
// (they need views exactly equally spaced, in pairs half a turn apart): angles jittered
// by up to 0.3 degrees, and the views of one breathing-phase bin (4 views of every 17,
// a period that does not divide the turn), each full fan and half fan. Both run the plain kernel there.
// Error budget of the 2e-3 relative L2 bound, the same terms as FdkCpuCuda.Agree:
// - the texture unit's bilinear weights have 8 fractional bits: each detector read
//   is off by up to 2^-9 of the difference between neighbouring pixels, about 1e-3 of
//   the signal at the phantom's sharp edges and far less elsewhere; the errors of
//   different views are independent and average down over the views;
// - cuFFT against the CPU FFT in float: about 1e-6 relative per row;
// - float accumulation over at most 240 views in both: about 1e-6.
// A lost or doubled view costs about 1/P (at least 4e-3 here), a wrong weight more.
TEST(FdkCpuCuda, AgreeOnGeometryThatCannotBePacked) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  std::mt19937 gen(5);
  std::uniform_real_distribution<double> jitter(-0.3, 0.3);
  for (double offset : {0.0, 24.0}) {
    const int nu = offset > 0 ? 64 : 112;
    ProjectionStack irregular = make_scan(120, 360, nu, 96, 1.0, offset);
    for (auto& g : irregular.geometry.views) g.gantry_angle_rad += jitter(gen) * kPi / 180.0;
    std::vector<std::int64_t> bin;
    for (std::int64_t k = 0; k < 240; ++k)
      if (k % 17 < 4) bin.push_back(k);
    ProjectionStack phase_bin = make_scan(240, 360, nu, 96, 1.0, offset).subset(bin);
    for (ProjectionStack* p : {&irregular, &phase_bin}) {
      const char* what = p == &irregular ? "irregular angles" : "phase bin";
      phantom::project(make_phantom(), *p);
      FdkOptions o;
      Volume c = make_grid(), g = make_grid();
      o.device = Device::Cpu;
      fdk(*p, c, o);
      o.device = Device::Cuda;
      const ReconSummary s = fdk(*p, g, o);
      const double e = rel_l2(g.data, c.data);
      std::printf("%s, offset %g: cpu/cuda relative L2 %.2e (%s)\n", what, offset, e, s.notes.c_str());
      EXPECT_EQ(s.kernel, BackprojectKernel::Plain) << what << ", offset " << offset;
      EXPECT_LT(e, 2e-3) << what << ", offset " << offset;
    }
  }
}

// No process-wide state on the FDK path: two threads reconstructing different scans
// (one a phase bin on the plain kernel, one an equally spaced full turn on the packed
// kernels) at once on one GPU give, bit for bit, what each gives alone. Each launch
// carries its own views' matrices; a shared matrix table would mix the two scans.
TEST(FdkCuda, TwoThreadsOnOneGpu) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  std::vector<std::int64_t> bin;
  for (std::int64_t k = 0; k < 240; ++k)
    if (k % 17 < 4) bin.push_back(k);
  ProjectionStack pa = make_scan(240, 360, 112, 96, 1.0).subset(bin), pb = make_scan(120, 360, 112, 96, 1.0);
  phantom::project(make_phantom(), pa);
  phantom::project(make_phantom(), pb);
  FdkOptions o;
  o.device = Device::Cuda;
  auto run = [&](const ProjectionStack& p, Volume& v) { return fdk(p, v, o); };
  Volume alone_a = make_grid(), alone_b = make_grid();
  EXPECT_EQ(run(pa, alone_a).kernel, BackprojectKernel::Plain);
  EXPECT_NE(run(pb, alone_b).kernel, BackprojectKernel::Plain);
  for (int round = 0; round < 3; ++round) {
    Volume a = make_grid(), b = make_grid();
    std::thread ta([&] { for (int r = 0; r < 4; ++r) run(pa, a); });
    std::thread tb([&] { for (int r = 0; r < 4; ++r) run(pb, b); });
    ta.join();
    tb.join();
    EXPECT_EQ(rel_l2(a.data, alone_a.data), 0.0) << "phase bin, round " << round;
    EXPECT_EQ(rel_l2(b.data, alone_b.data), 0.0) << "full turn, round " << round;
  }
}

// Two GPUs in one process (one worker per GPU): a thread per device, each
// reconstructing at once with its own device_index, gives bit for bit what device 0
// gives alone (the same kernels on the same model of card). Skips unless two devices
// answer.
TEST(FdkCuda, TwoGpusInOneProcess) {
  if (cuda_info().device_count < 2) GTEST_SKIP() << "needs two CUDA devices, " << cuda_info().device_count << " answer";
  std::vector<std::int64_t> bin;
  for (std::int64_t k = 0; k < 240; ++k)
    if (k % 17 < 4) bin.push_back(k);
  ProjectionStack p = make_scan(240, 360, 112, 96, 1.0).subset(bin);
  phantom::project(make_phantom(), p);
  auto run = [&](int device, Volume& v) {
    FdkOptions o;
    o.device = Device::Cuda;
    o.device_index = device;
    return fdk(p, v, o);
  };
  Volume alone = make_grid();
  run(0, alone);
  for (int round = 0; round < 2; ++round) {
    Volume a = make_grid(), b = make_grid();
    std::thread ta([&] { for (int r = 0; r < 3; ++r) run(0, a); });
    std::thread tb([&] { for (int r = 0; r < 3; ++r) run(1, b); });
    ta.join();
    tb.join();
    EXPECT_EQ(rel_l2(a.data, alone.data), 0.0) << "device 0, round " << round;
    EXPECT_EQ(rel_l2(b.data, alone.data), 0.0) << "device 1, round " << round;
  }
}

// Splitting on the GPU (slabs along z, view batches) gives the unsplit result. Both
// run the plain kernel (the split path never packs views; packed against plain is
// FdkCuda.PackedViewsMatchPlain).
TEST(FdkCuda, SplitMatchesWhole) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  ProjectionStack p = make_scan(60, 360, 112, 96, 1.0);
  phantom::project(make_phantom(), p);
  FdkOptions o;
  o.device = Device::Cuda;
  o.pack_views = false;
  Volume a = make_grid(), b = make_grid();
  const ReconSummary sa = fdk(p, a, o);
  EXPECT_EQ(sa.slabs, 1);
  o.views_per_batch = 1;
  o.device_memory_limit_bytes = (64u << 20) + 1024u * 1024;  // 1 MiB past the reserve: the 1 MiB volume cannot fit whole
  const ReconSummary sb = fdk(p, b, o);
  std::printf("split: %d slabs, %d batches: %s\n", sb.slabs, sb.view_batches, sb.notes.c_str());
  EXPECT_GT(sb.slabs, 1);
  EXPECT_GT(sb.view_batches, 1);
  EXPECT_LT(rel_l2(b.data, a.data), 1e-5);
  o.device_memory_limit_bytes = 1024;
  EXPECT_THROW(fdk(p, b, o), DeviceOutOfMemory);
}

// A packed kernel's image, full and half fan, against the plain kernel's and the CPU's:
// within `to_plain` relative L2 of the plain image, and no farther from the CPU image
// than the plain one is, give or take `to_cpu`. `label` must appear in the notes.
void expect_packed_matches_plain(bool quads, const char* label, double to_plain, double to_cpu) {
  for (double offset : {0.0, 24.0}) {
    ProjectionStack p = make_scan(60, 360, offset > 0 ? 64 : 112, 96, 1.0, offset);
    phantom::project(make_phantom(), p);
    FdkOptions o;
    o.device = Device::Cpu;
    Volume c = make_grid(), a = make_grid(), b = make_grid();
    fdk(p, c, o);
    o.device = Device::Cuda;
    o.pack_views = false;
    const ReconSummary sa = fdk(p, a, o);
    o.pack_views = true;
    o.pack_quads = quads;
    const ReconSummary sb = fdk(p, b, o);
    EXPECT_EQ(sa.kernel, BackprojectKernel::Plain) << sa.notes;
    EXPECT_EQ(sb.kernel, quads ? BackprojectKernel::Quads : BackprojectKernel::Pairs) << sb.notes;
    const double pp = rel_l2(b.data, a.data), pc = rel_l2(b.data, c.data), ac = rel_l2(a.data, c.data);
    std::printf("offset %g: %s against plain %.2e, against cpu %.2e (plain against cpu %.2e)\n", offset, label, pp, pc, ac);
    EXPECT_LT(pp, to_plain) << "offset " << offset;
    EXPECT_LT(pc, ac + to_cpu) << "offset " << offset;
  }
}

// The packed-view kernel (views k and k + P/2 in one float2 texel) gives the plain
// kernel's image, full and half fan: within 1e-4 relative L2 of it (the texture unit's
// 8-bit bilinear weights round the two kernels' coordinates differently; measured
// 2.5e-5 and 4.1e-5 on an H100), and no farther from the CPU image than the plain
// kernel is, give or take 1e-5. A lost view would cost about 1/P (1.7e-2).
TEST(FdkCuda, PackedViewsMatchPlain) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  expect_packed_matches_plain(false, "packed views", 1e-4, 1e-5);
}

// Quad views (views k + cP/4 in one half4 texel, four updates per fetch) give the plain
// kernel's image, full and half fan: within 3e-4 relative L2 of it (8-bit texture
// weights as above, plus half precision, whose rounding averages down as 1/sqrt(P):
// measured on an H100 7.8e-5 full fan and 1.5e-4 half fan at these 60 views, 3.5e-5 at
// 680), and no farther from the CPU image than the plain kernel is, give or take 3e-5
// (measured 0.6e-5 and 1.6e-5: the half-precision error is independent of the plain
// kernel's and adds in quadrature). Where the quarter turn does not map the grid or the
// views onto themselves (a grid that is not square, a view count that is not a multiple
// of 4), pairs are used instead.
TEST(FdkCuda, QuadViewsMatchPlain) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  expect_packed_matches_plain(true, "quad views", 3e-4, 3e-5);
  FdkOptions o;
  o.device = Device::Cuda;
  o.pack_quads = true;
  {
    ProjectionStack p = make_scan(60, 360, 112, 96, 1.0);
    phantom::project(make_phantom(), p);
    Volume r = Volume::centred(64, 62, 64, {1, 1, 1});
    const ReconSummary s = fdk(p, r, o);
    EXPECT_EQ(s.kernel, BackprojectKernel::Pairs) << "64 x 62 grid: " << s.notes;
  }
  {
    ProjectionStack p = make_scan(62, 360, 112, 96, 1.0);
    phantom::project(make_phantom(), p);
    Volume r = make_grid();
    const ReconSummary s = fdk(p, r, o);
    EXPECT_EQ(s.kernel, BackprojectKernel::Pairs) << "62 views: " << s.notes;
  }
}

// The host-to-host path: the first views backprojected into the whole volume as they
// arrive, the rest slab by slab with the download overlapped (200 views: 64 + 136; 64
// planes: two slabs), against the CPU; a second call (reusing the cached device memory
// and FFT plan) gives the same bits, and so does one after the cache is emptied. An odd
// view count and a grid of 40 planes (a partial slab) take the same path.
TEST(FdkCuda, HostToHostPathMatchesCpuAndRepeats) {
  if (!cuda_info().available) GTEST_SKIP() << "no CUDA device";
  for (int views : {200, 131}) {
    ProjectionStack p = make_scan(views, 360, 112, 96, 1.0);
    phantom::project(make_phantom(), p);
    FdkOptions o;
    Volume cpu = views == 200 ? make_grid() : Volume::centred(64, 64, 40, {1, 1, 1});
    Volume a = cpu, b = cpu, c = cpu;
    o.device = Device::Cpu;
    fdk(p, cpu, o);
    o.device = Device::Cuda;
    const ReconSummary sa = fdk(p, a, o);
    fdk(p, b, o);
    release_gpu_cache();
    fdk(p, c, o);
    std::printf("%d views: %s\n", views, sa.notes.c_str());
    EXPECT_NE(sa.notes.find("views resident"), std::string::npos) << sa.notes;
    EXPECT_LT(rel_l2(a.data, cpu.data), 2e-3) << views << " views";
    EXPECT_EQ(a.data, b.data) << views << " views";
    EXPECT_EQ(a.data, c.data) << views << " views";
  }
}

// The CPU backprojection's scalar columns give the AVX2 columns' image: 1e-6 relative
// L2 (the AVX2 path blends along u first and fuses multiply-adds; float rounding only).
// Skipped where the CPU has no AVX2 (only the scalar path runs there).
TEST(FdkCpu, ScalarMatchesAvx2) {
  if (!detail::cpu_has_avx2()) GTEST_SKIP() << "this CPU has no AVX2: only the scalar path runs";
  ProjectionStack p = make_scan(40, 360, 64, 48, 1.0, 0.0, 5.0);
  phantom::project(make_phantom(), p);
  FdkOptions o;
  o.device = Device::Cpu;
  Volume simd = make_grid(40, 1.5), scalar = make_grid(40, 1.5);
  fdk(p, simd, o);
  struct Restore {
    bool was;
    ~Restore() { detail::force_scalar_backprojection(was); }
  } restore{detail::force_scalar_backprojection(true)};
  fdk(p, scalar, o);
  double n = 0;
  for (float v : simd.data) n += double(v) * v;
  ASSERT_GT(n, 0.0);
  const double e = rel_l2(scalar.data, simd.data);
  std::printf("scalar against AVX2: %.3g\n", e);
  EXPECT_LT(e, 1e-6);
  EXPECT_GT(e, 0.0) << "both runs took the same path";
}

// Windows trade resolution for noise: FDK of pure noise has a lower standard
// deviation with Hann than with Ram-Lak (by more than 1.5x).
TEST(Fdk, WindowsReduceNoise) {
  ProjectionStack p = make_scan(40, 360, 64, 48, 1.0);
  fill_random(p.data, 9);
  auto sd = [&](RampWindow w) {
    FdkOptions o;
    o.device = Device::Cpu;
    o.window = w;
    Volume v = make_grid(32, 1.0);
    fdk(p, v, o);
    double m = 0, s = 0;
    for (float x : v.data) m += x;
    m /= double(v.data.size());
    for (float x : v.data) s += (x - m) * (x - m);
    return std::sqrt(s / double(v.data.size()));
  };
  const double rl = sd(RampWindow::RamLak), hn = sd(RampWindow::Hann), sl = sd(RampWindow::SheppLogan);
  EXPECT_GT(rl / hn, 1.5);
  EXPECT_GT(rl, sl);
  EXPECT_GT(sl, hn);
}

TEST(Fdk, RejectsBadOptionsAndGeometry) {
  ProjectionStack p = make_scan(40, 200, 64, 48, 1.0, 20.0, 0.0, false);
  Volume v = make_grid(16, 2.0);
  FdkOptions o;
  o.device = Device::Cpu;
  EXPECT_THROW(fdk(p, v, o), InvalidArgument);  // short scan with a displaced detector
  o.cutoff = 0;
  EXPECT_THROW(fdk(p, v, o), ConfigError);
  o.cutoff = 1;
  o.pad_factor = 9;
  EXPECT_THROW(fdk(p, v, o), ConfigError);
  ProjectionStack bad = make_scan(40, 360, 64, 48, 1.0);
  bad.data.resize(10);
  EXPECT_THROW(fdk(bad, v, FdkOptions{}), InvalidArgument);
}

// Non-finite pixels are counted and replaced, never propagated.
TEST(Fdk, NonFinitePixelsAreCounted) {
  ProjectionStack p = make_scan(40, 360, 64, 48, 1.0);
  phantom::project(make_phantom(), p);
  p.data[100] = std::nanf("");
  p.data[5000] = INFINITY;
  Volume v = make_grid(32, 2.0);
  FdkOptions o;
  o.device = Device::Cpu;
  const ReconSummary s = fdk(p, v, o);
  EXPECT_NE(s.notes.find("2 non-finite"), std::string::npos) << s.notes;
  for (float x : v.data) ASSERT_TRUE(std::isfinite(x));
}

}  // namespace
}  // namespace ct4d::recon::test

// GPU benchmark of recon: FDK (weights + cuFFT filter + backprojection) at 512^3 x 680
// views of 512 x 384, one phase (68 views), forward projection of 68 views through
// 256^3. Prints time, giga voxel-updates per second (GUPS) and the fraction of the
// texel-rate limit (texture units x clock, one bilinear fetch per update) beside each.
#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>
#include <cstring>
#include <random>

#include "bench_common.hpp"
#include "cuda_backend.hpp"
#include "fdk_bench_cuda.hpp"

using namespace ct4d;
using namespace ct4d::recon;

using bench::body;
using bench::scan;

int main(int argc, char** argv) {
  int reps = argc > 1 ? std::atoi(argv[1]) : 5;
  const bool tune = argc > 2 && std::strcmp(argv[2], "tune") == 0;  // also compare launch shapes
  cudaDeviceProp prop{};
  if (cudaGetDeviceProperties(&prop, 0) != cudaSuccess) {
    std::printf("no CUDA device\n");
    return 1;
  }
  int clock_khz = 0;
  cudaDeviceGetAttribute(&clock_khz, cudaDevAttrClockRate, 0);
  const double texel_rate = prop.multiProcessorCount * 4.0 * clock_khz * 1e3;  // 4 texture units per SM (Hopper)
  std::printf("device: %s, %d SMs, %.2f GHz, texel-rate limit %.0f G/s (SMs x 4 x clock)\n", prop.name,
              prop.multiProcessorCount, clock_khz * 1e-6, texel_rate * 1e-9);

  const auto ph = body();
  // Full scan: 680 views of 512 x 384 (0.776 mm, Varian binned 2x2), SID 1000, SDD 1500.
  ProjectionStack full = scan(680, 512, 384, 0.776);
  phantom::project(ph, full);
  Volume vol = Volume::centred(512, 512, 512, {0.5, 0.5, 0.5});
  vol.data.assign(vol.voxel_count(), 0.f);
  FdkOptions o;
  o.device = Device::Cuda;
  const auto prep = detail::prepare_fdk(full, o);
  const double updates = 512.0 * 512 * 512 * 680;
  // Device-resident figures of one case: plain kernel, then packed views where they apply.
  auto print_resident = [&](const char* what, const cuda::DeviceTimings& t, double updates) {
    const auto gups = [&](double ms) { return updates / (ms * 1e-3) * 1e-9; };
    std::printf("%s (device resident): weight+filter %.2f ms, backprojection %.2f ms = %.0f GUPS (%.0f%% of texel rate), total %.2f ms\n",
                what, t.weight_filter_ms, t.backproject_ms, gups(t.backproject_ms), 100.0 * gups(t.backproject_ms) * 1e9 / texel_rate,
                t.fdk_ms);
    auto packed_line = [&](const char* kind, double filter_ms, double back_ms, double diff) {
      std::printf("  %s: weight+filter+packing %.2f ms, backprojection %.2f ms = %.0f GUPS (%.0f%% of the one-value-per-fetch "
                  "texel rate), total %.2f ms; difference to the plain kernel %.2e relative L2\n",
                  kind, filter_ms, back_ms, gups(back_ms), 100.0 * gups(back_ms) * 1e9 / texel_rate, filter_ms + back_ms, diff);
    };
    if (t.packed)
      packed_line("packed views (float2 texels, views k and k+P/2)", t.packed_filter_ms, t.packed_backproject_ms, t.packed_rel_diff);
    if (t.quad)
      packed_line("quad views (half4 texels, views k + cP/4)", t.quad_filter_ms, t.quad_backproject_ms, t.quad_rel_diff);
  };
  // First the path clinical data takes: one sorted phase bin of the 680-view turn (the
  // views in the first tenth of each 4 s breath over 60 s: clusters of irregular angles,
  // each jittered by up to 0.1 degree as a gantry's encoder reads them). No packing
  // applies: the plain kernel runs, device resident and host to host through fdk().
  {
    std::mt19937 gen(7);
    std::uniform_real_distribution<double> jitter(-0.1, 0.1);
    std::vector<std::int64_t> idx;
    for (int k = 0; k < 680; ++k)
      if (std::fmod(60.0 * k / 680 / 4.0, 1.0) < 0.1) idx.push_back(k);
    ProjectionStack bin = full.subset(idx);
    for (auto& g : bin.geometry.views) g.gantry_angle_rad += jitter(gen) * ct4d::kPi / 180.0;
    phantom::project(ph, bin);
    const auto pb = detail::prepare_fdk(bin, o);
    Volume vb = vol;
    const auto tb = bench::fdk_bench(bin, pb, vb, reps);
    const double ub = 512.0 * 512 * 512 * double(bin.count());
    char what[128];
    std::snprintf(what, sizeof what, "CLINICAL PATH: FDK of a sorted phase bin, 512^3 x %lld views (irregular)",
                  static_cast<long long>(bin.count()));
    print_resident(what, tb, ub);
    std::vector<double> tt;
    ReconSummary s;
    fdk(bin, vb, o);  // warm
    for (int r = 0; r < reps; ++r) {
      s = fdk(bin, vb, o);
      tt.push_back(s.seconds_total * 1e3);
    }
    std::sort(tt.begin(), tt.end());
    std::printf("  host to host through fdk(): %.1f ms median of %d, kernel %s; %s\n", tt[tt.size() / 2], reps,
                to_string(s.kernel).c_str(), s.notes.c_str());
  }
  const auto t = bench::fdk_bench(full, prep, vol, reps);
  print_resident("FDK 512^3 x 680 views 512x384", t, updates);
  std::printf("  full FDK including weights and filter: %.0f GUPS (%.0f%% of texel rate)\n", updates / (t.fdk_ms * 1e-3) * 1e-9,
              100.0 * updates / (t.fdk_ms * 1e-3) / texel_rate);
  // Accuracy of that reconstruction against the phantom at a few central voxels.
  {
    double se = 0, n = 0;
    for (int k = 200; k < 312; k += 8)
      for (int j = 100; j < 412; j += 8)
        for (int i = 100; i < 412; i += 8) {
          const Vec3 p = vol.world(i, j, k);
          const double d = vol.at(i, j, k) - ph.mu_at(p);
          se += d * d;
          n += 1;
        }
    std::printf("  RMSE against the phantom (central samples, sharp edges included): %.4f of water\n", std::sqrt(se / n) / 0.0195);
  }
  // End to end through the public API (host data in, host volume out): the caller's
  // volume is allocated once; "cold" empties the backend's cache first (allocations and
  // FFT plans included), "warm" is the median of `reps` calls after it.
  auto host_to_host = [&](const ProjectionStack& views, const char* what) {
    Volume v2 = Volume::centred(512, 512, 512, {0.5, 0.5, 0.5});
    v2.data.assign(v2.voxel_count(), 0.f);
    Volume ref = v2;
    for (int packed = 0; packed < 3; ++packed) {  // plain, pairs, quads
      FdkOptions oo = o;
      oo.pack_views = packed != 0;
      oo.pack_quads = packed == 2;
      release_gpu_cache();
      const ReconSummary cold = fdk(views, packed ? v2 : ref, oo);
      std::vector<double> tt, tu;
      ReconSummary s;
      for (int r = 0; r < reps; ++r) {
        s = fdk(views, packed ? v2 : ref, oo);
        tt.push_back(s.seconds_total * 1e3);
        tu.push_back(s.seconds_weight_filter * 1e3);
      }
      std::sort(tt.begin(), tt.end());
      std::sort(tu.begin(), tu.end());
      std::printf("%s host to host through fdk(), %s: %.1f ms median of %d (min %.1f; host upload loop %.1f ms), cold %.1f ms; %s\n",
                  what, packed == 2 ? "quad views requested" : packed ? "packed views requested" : "plain kernel", tt[tt.size() / 2],
                  reps, tt.front(), tu[tu.size() / 2], cold.seconds_total * 1e3, s.notes.c_str());
      if (packed)
        std::printf("  %s: %s against plain through fdk(): %.2e relative L2\n", what, packed == 2 ? "quads" : "pairs",
                    bench::rel_l2(v2.data, ref.data));
    }
  };
  host_to_host(full, "FDK 512^3 x 680");
  {
    const auto r = bench::transfer_bench(std::size_t(512) << 20);
    std::printf("copies of 512 MiB (best of 4): host to device %.1f GB/s pageable, %.1f page-locked; device to host %.1f pageable, "
                "%.1f page-locked; host memcpy on %d threads %.1f GB/s\n",
                r.h2d_pageable, r.h2d_pinned, r.d2h_pageable, r.d2h_pinned, cpu_threads(), r.host_memcpy);
  }
  // One phase: 68 views.
  {
    std::vector<std::int64_t> idx;
    for (int k = 0; k < 680; k += 10) idx.push_back(k);
    ProjectionStack phase = full.subset(idx);
    const auto pp = detail::prepare_fdk(phase, o);
    Volume vph = vol;  // `vol` keeps the full-scan image (reference of the tuning runs)
    const auto tp = bench::fdk_bench(phase, pp, vph, reps);
    print_resident("FDK one phase 512^3 x 68 views", tp, 512.0 * 512 * 512 * 68);
    host_to_host(phase, "FDK one phase 512^3 x 68");
  }
  // Forward projection: 68 views of 512 x 384 through 256^3 (1 mm), step 1 voxel.
  {
    Volume x = Volume::centred(256, 256, 256, {1, 1, 1});
    phantom::voxelise(ph, x, 1);
    ProjectionStack y = scan(68, 512, 384, 0.776);
    y.allocate();
    // Samples taken: the exact projection of ones is (samples inside) x step.
    Volume ones = x;
    std::fill(ones.data.begin(), ones.data.end(), 1.f);
    cuda::forward_bench(ones, y, 1.0, false, 1);
    double samples = 0;
    for (float v : y.data) samples += v;
    for (int texture = 1; texture >= 0; --texture) {
      const auto tf = cuda::forward_bench(x, y, 1.0, texture != 0, reps);
      std::printf("forward 68 views 512x384 through 256^3 (%s): %.2f ms, %.1f G samples, %.0f G samples/s (%.0f%% of one fetch "
                  "per texture unit and clock)\n",
                  texture ? "texture trilinear" : "exact trilinear", tf.forward_ms, samples * 1e-9,
                  samples / (tf.forward_ms * 1e-3) * 1e-9, 100.0 * samples / (tf.forward_ms * 1e-3) / texel_rate);
    }
    Volume xb = x;
    const double tb = cuda::back_bench(y, xb, 1.0, reps);
    std::printf("back projection (exact adjoint of the exact forward, atomic adds), same case: %.2f ms, %.0f G samples/s\n", tb,
                samples / (tb * 1e-3) * 1e-9);
    if (tune) {
      // Launch shapes and variants, all in this run (ratios are what counts).
      cuda::Tuning& tu = cuda::tuning();
      const cuda::Tuning keep = tu;
      const int shapes[][2] = {{32, 8}, {16, 16}, {8, 32}, {64, 4}, {32, 4}, {16, 8}};
      // Each variant's views and volume against the defaults' (the same arithmetic per ray).
      cuda::forward_bench(x, y, 1.0, true, 1);
      const FloatBuffer ref_tex = y.data;
      cuda::forward_bench(x, y, 1.0, false, 1);
      const FloatBuffer ref_exact = y.data;
      const FloatBuffer ref_back = xb.data;
      double worst = 0;
      auto diff = [&](const FloatBuffer& a, const FloatBuffer& b) { worst = std::max(worst, bench::rel_l2(a, b)); };
      for (const auto& sh : shapes) {
        tu.tex_block_x = tu.exact_block_x = tu.back_block_x = sh[0];
        tu.tex_block_y = tu.exact_block_y = tu.back_block_y = sh[1];
        for (int fast = 1; fast >= 0; --fast)
          for (int unroll : {1, 4}) {
            tu.exact_fast = fast != 0;
            tu.tex_unroll = tu.exact_unroll = unroll;
            const double ft = cuda::forward_bench(x, y, 1.0, true, reps).forward_ms;
            diff(y.data, ref_tex);
            const double fe = cuda::forward_bench(x, y, 1.0, false, reps).forward_ms;
            diff(y.data, ref_exact);
            std::printf("  tune projector block %dx%d, interior fast path %s, unroll %d: forward texture %.2f ms, exact %.2f ms\n",
                        sh[0], sh[1], fast ? "on " : "off", unroll, ft, fe);
          }
        // Back projection: corner atomics with and without the fast path, float4 pairs, merged cells, the tiled brick.
        double bk[5];
        for (int mode = 0; mode < 5; ++mode) {
          tu.back_fast = mode == 3;
          tu.back_mode = mode == 3 ? 0 : mode == 4 ? 3 : mode;
          bk[mode] = cuda::back_bench(y, xb, 1.0, reps);
          diff(xb.data, ref_back);
        }
        tu.back_fast = keep.back_fast;
        tu.back_mode = keep.back_mode;
        std::printf("  tune back projection block %dx%d: corner atomics %.2f ms (fast path %.2f), float4 pairs %.2f ms, merged "
                    "cells %.2f ms, tiled brick %.2f ms\n",
                    sh[0], sh[1], bk[0], bk[3], bk[1], bk[2], bk[4]);
      }
      std::printf("  tune: largest difference of a variant to the defaults %.2e relative L2 (back: atomic order)\n", worst);
      tu = keep;
    }
  }
  if (tune) {
    // Packed FDK kernels (pairs, then quads): planes per thread and block shape, 512^3 x
    // 680 (the plain image of the first run is the reference).
    cuda::Tuning& tu = cuda::tuning();
    const cuda::Tuning keep = tu;
    const int shapes[][2] = {{32, 8}, {16, 16}, {64, 4}, {32, 4}};
    for (int quad = 0; quad < 2; ++quad)
      for (int kz : quad ? std::vector<int>{4, 8, 16} : std::vector<int>{8, 16, 32})
        for (const auto& sh : shapes) {
          tu = keep;
          (quad ? tu.quad_planes : tu.pair_planes) = kz;
          (quad ? tu.quad_block_x : tu.pair_block_x) = sh[0];
          (quad ? tu.quad_block_y : tu.pair_block_y) = sh[1];
          const auto tp = bench::fdk_bench(full, prep, vol, reps, false);
          const double ms = quad ? tp.quad_backproject_ms : tp.packed_backproject_ms;
          std::printf("  tune %s kernel %d planes, block %dx%d: backprojection %.2f ms = %.0f GUPS (%.0f%% of texel rate), "
                      "difference to plain %.2e\n",
                      quad ? "quad" : "packed", kz, sh[0], sh[1], ms, updates / (ms * 1e-3) * 1e-9,
                      100.0 * updates / (ms * 1e-3) / texel_rate, quad ? tp.quad_rel_diff : tp.packed_rel_diff);
        }
    tu = keep;
  }
  return 0;
}

// Device-side timings of the CUDA FDK (bench_recon_gpu): each step of recon's FdkGpu
// (fdk_gpu_cuda.cuh) timed by CUDA events with the raw views already on the GPU, and
// the host<->device copy rates that bound the host-to-host figures.
#include "fdk_bench_cuda.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "cuda_common.cuh"
#include "fdk_gpu_cuda.cuh"
#include "fdk_plan.hpp"

namespace ct4d::bench {

using namespace recon;
using namespace recon::cuda;

DeviceTimings fdk_bench(const ProjectionStack& p, const detail::FdkPrep& prep, Volume& vol, int repeats, bool plain) {
  check(cudaSetDevice(0), "set device");
  const std::int64_t P = p.count(), nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  Stream st;
  DeviceBuffer<float> raw(p.data.size(), "bench views");
  check(cudaMemcpy(raw.get(), p.data.data(), p.data.size() * 4, cudaMemcpyHostToDevice), "upload");
  Event e0, e1, e2;
  DeviceTimings t;
  t.views_per_batch = static_cast<int>(P);
  if (plain) {
    FdkGpu gpu(p, &prep, static_cast<int>(P), st.get());
    DeviceBuffer<float> dvol(static_cast<size_t>(nx) * ny * nz, "bench volume");
    std::vector<double> tf, tb, tt;
    for (int r = 0; r < repeats + 1; ++r) {
      e0.record(st.get());
      gpu.load(0, static_cast<int>(P), raw.get());
      e1.record(st.get());
      gpu.backproject_into(dvol.get(), vol, 0, static_cast<int>(P), false);
      e2.record(st.get());
      const double a = Event::ms(e0, e1), b = Event::ms(e1, e2);
      if (r == 0) continue;  // warm-up
      tf.push_back(a);
      tb.push_back(b);
      tt.push_back(a + b);
    }
    check(cudaMemcpy(vol.data.data(), dvol.get(), vol.data.size() * 4, cudaMemcpyDeviceToHost), "download");
    t.weight_filter_ms = median_ms(tf);
    t.backproject_ms = median_ms(tb);
    t.fdk_ms = median_ms(tt);
  }
  // Packed views, when the geometry allows: same data, two (pairs) or four (quads) views
  // per fetch, each against the plain image in `vol`.
  ScanGeometry geo = p.geometry;
  geo.detector = prep.out_grid;
  const auto mats = detail::index_matrices(geo, vol);
  t.packed = detail::packable(mats, vol);
  if (!t.packed) return t;
  DeviceBuffer<float> dv2(static_cast<size_t>(nx) * ny * nz, "bench packed volume");
  std::vector<float> h(vol.data.size());
  auto time_packed = [&](int quad_dir, double& filter_ms, double& back_ms, double& rel_diff) {
    FdkGpu g2(p, &prep, 0, st.get());
    if (quad_dir) g2.use_quads(quad_dir);
    std::vector<double> pf, pb;
    for (int r = 0; r < repeats + 1; ++r) {
      e0.record(st.get());
      g2.prepare_packed(raw.get());
      e1.record(st.get());
      g2.backproject_packed(dv2.get(), vol);
      e2.record(st.get());
      const double a = Event::ms(e0, e1), b = Event::ms(e1, e2);
      if (r == 0) continue;
      pf.push_back(a);
      pb.push_back(b);
    }
    filter_ms = median_ms(pf);
    back_ms = median_ms(pb);
    check(cudaMemcpy(h.data(), dv2.get(), h.size() * 4, cudaMemcpyDeviceToHost), "download");
    double d = 0, n = 0;
    for (size_t q = 0; q < h.size(); ++q) {
      d += (double(h[q]) - vol.data[q]) * (double(h[q]) - vol.data[q]);
      n += double(vol.data[q]) * vol.data[q];
    }
    rel_diff = std::sqrt(d / n);
  };
  time_packed(0, t.packed_filter_ms, t.packed_backproject_ms, t.packed_rel_diff);
  const int dir = detail::quad_direction(mats, vol);
  t.quad = dir != 0;
  if (t.quad) time_packed(dir, t.quad_filter_ms, t.quad_backproject_ms, t.quad_rel_diff);
  return t;
}

TransferRates transfer_bench(std::size_t bytes) {
  check(cudaSetDevice(0), "set device");
  const std::size_t n = bytes / 4;
  std::vector<float> host(n, 1.f), host2(n, 0.f);
  PinnedBuffer<float> pin(n, "transfer bench");
  DeviceBuffer<float> dev(n, "transfer bench");
  auto best = [&](auto&& f) {
    double t = 1e30;
    for (int r = 0; r < 4; ++r) {
      const double a = detail::now_s();
      f();
      check(cudaDeviceSynchronize(), "sync");
      t = std::min(t, detail::now_s() - a);
    }
    return static_cast<double>(n) * 4 / t * 1e-9;
  };
  TransferRates r;
  r.h2d_pageable = best([&] { check(cudaMemcpy(dev.get(), host.data(), n * 4, cudaMemcpyHostToDevice), "h2d"); });
  r.d2h_pageable = best([&] { check(cudaMemcpy(host2.data(), dev.get(), n * 4, cudaMemcpyDeviceToHost), "d2h"); });
  r.h2d_pinned = best([&] { check(cudaMemcpy(dev.get(), pin.get(), n * 4, cudaMemcpyHostToDevice), "h2d"); });
  r.d2h_pinned = best([&] { check(cudaMemcpy(pin.get(), dev.get(), n * 4, cudaMemcpyDeviceToHost), "d2h"); });
  r.host_memcpy = best([&] { host_copy(host2.data(), host.data(), n); });
  return r;
}

}  // namespace ct4d::bench

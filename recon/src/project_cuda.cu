// Ray-driven trilinear forward projector and its exact adjoint on the GPU.
#include <algorithm>
#include <cmath>
#include <vector>

#include "cuda_backend.hpp"
#include "cuda_common.cuh"

namespace ct4d::recon::cuda {

namespace {

constexpr int kMaxViews = 512;  // views per launch (constant memory)
__constant__ float c_ray[kMaxViews * 12];

struct Grid {
  int nx, ny, nz;
  float sx, sy, sz;
};

/// Sets up the ray of pixel (i, j) of view p: base position of its first sample, the
/// step between samples (voxel index units) and the sample count. Same arithmetic in
/// forward and back, so the pair is an exact adjoint.
__device__ inline int setup_ray(int p, int i, int j, const Grid& g, float step, float b[3], float ds[3]) {
  const float* r = c_ray + 12 * p;
  float v[3], o[3], d[3];
  float len2 = 0.f;
  const float sp[3] = {g.sx, g.sy, g.sz};
  const float n[3] = {static_cast<float>(g.nx), static_cast<float>(g.ny), static_cast<float>(g.nz)};
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    o[a] = r[a];
    v[a] = fmaf(static_cast<float>(i), r[6 + a], fmaf(static_cast<float>(j), r[9 + a], r[3 + a])) - o[a];
    len2 += sp[a] * sp[a] * v[a] * v[a];
  }
  const float len = sqrtf(len2);
  float t0 = 0.f, t1 = len;
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    d[a] = v[a] / len;
    if (fabsf(d[a]) < 1e-12f) {
      if (o[a] <= -1.f || o[a] >= n[a]) return 0;
      continue;
    }
    float ta = (-1.f - o[a]) / d[a], tb = (n[a] - o[a]) / d[a];
    t0 = fmaxf(t0, fminf(ta, tb));
    t1 = fminf(t1, fmaxf(ta, tb));
  }
  if (t1 <= t0) return 0;
  const int m0 = static_cast<int>(ceilf(t0 / step - 0.5f));
  const int m1 = static_cast<int>(floorf(t1 / step - 0.5f));
  const float tb = (static_cast<float>(m0) + 0.5f) * step;
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    b[a] = fmaf(tb, d[a], o[a]);
    ds[a] = step * d[a];
  }
  return m1 >= m0 ? m1 - m0 + 1 : 0;
}

template <typename F>
__device__ inline void corners(float x, float y, float z, const Grid& g, F&& f) {
  const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
  const int i = static_cast<int>(fx), j = static_cast<int>(fy), k = static_cast<int>(fz);
  const float a = x - fx, b = y - fy, c = z - fz;
#pragma unroll
  for (int dk = 0; dk < 2; ++dk) {
    const int kk = k + dk;
    if (kk < 0 || kk >= g.nz) continue;
    const float wk = dk ? c : 1.f - c;
#pragma unroll
    for (int dj = 0; dj < 2; ++dj) {
      const int jj = j + dj;
      if (jj < 0 || jj >= g.ny) continue;
      const float wj = wk * (dj ? b : 1.f - b);
#pragma unroll
      for (int di = 0; di < 2; ++di) {
        const int ii = i + di;
        if (ii < 0 || ii >= g.nx) continue;
        f(static_cast<size_t>(ii) + static_cast<size_t>(g.nx) * (static_cast<size_t>(jj) + static_cast<size_t>(g.ny) * kk),
          wj * (di ? a : 1.f - a));
      }
    }
  }
}

template <bool Tex>
__global__ void forward_kernel(cudaTextureObject_t tex, const float* __restrict__ vol, float* __restrict__ out, Grid g,
                               int nu, int nv, float step) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  if (i >= nu || j >= nv) return;
  float b[3], ds[3];
  const int ns = setup_ray(p, i, j, g, step, b, ds);
  float sum = 0.f;
  for (int m = 0; m < ns; ++m) {
    const float fm = static_cast<float>(m);
    const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
    if (Tex) {
      sum += tex3D<float>(tex, x + 0.5f, y + 0.5f, z + 0.5f);
    } else {
      float s = 0.f;
      corners(x, y, z, g, [&](size_t idx, float w) { s = fmaf(w, __ldg(vol + idx), s); });
      sum += s;
    }
  }
  out[(static_cast<size_t>(p) * nv + j) * nu + i] = sum * step;
}

__global__ void back_kernel(const float* __restrict__ proj, float* __restrict__ vol, Grid g, int nu, int nv, float step) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  if (i >= nu || j >= nv) return;
  const float val = proj[(static_cast<size_t>(p) * nv + j) * nu + i] * step;
  if (val == 0.f) return;
  float b[3], ds[3];
  const int ns = setup_ray(p, i, j, g, step, b, ds);
  for (int m = 0; m < ns; ++m) {
    const float fm = static_cast<float>(m);
    const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
    corners(x, y, z, g, [&](size_t idx, float w) { atomicAdd(vol + idx, w * val); });
  }
}

void upload_rays(const std::vector<detail::RayView>& rv, std::int64_t first, int count, cudaStream_t st) {
  std::vector<float> h(static_cast<size_t>(count) * 12);
  for (int q = 0; q < count; ++q) {
    const auto& r = rv[first + q];
    for (int a = 0; a < 3; ++a) {
      h[q * 12 + a] = static_cast<float>(r.src[a]);
      h[q * 12 + 3 + a] = static_cast<float>(r.det0[a]);
      h[q * 12 + 6 + a] = static_cast<float>(r.du[a]);
      h[q * 12 + 9 + a] = static_cast<float>(r.dv[a]);
    }
  }
  check(cudaMemcpyToSymbolAsync(c_ray, h.data(), h.size() * sizeof(float), 0, cudaMemcpyHostToDevice, st), "ray geometry");
}

Grid grid_of(const Volume& x) {
  return {static_cast<int>(x.size[0]), static_cast<int>(x.size[1]), static_cast<int>(x.size[2]),
          static_cast<float>(x.spacing_mm[0]), static_cast<float>(x.spacing_mm[1]), static_cast<float>(x.spacing_mm[2])};
}

/// Views per batch so that volume + batch fit `limit`; throws DeviceOutOfMemory.
int plan_batch(const Volume& x, const ProjectionStack& y, std::uint64_t mem_limit, const char* what) {
  std::uint64_t limit = static_cast<std::uint64_t>(0.9 * static_cast<double>(free_device_bytes()));
  if (mem_limit) limit = std::min(limit, mem_limit);
  const std::uint64_t vol = x.voxel_count() * 4 + (64u << 20), view = y.pixels_per_view() * 4;
  if (vol + view > limit) throw DeviceOutOfMemory(what, vol + view, limit);
  const std::uint64_t b = (limit - vol) / view;
  return static_cast<int>(std::min<std::uint64_t>({b, static_cast<std::uint64_t>(kMaxViews), static_cast<std::uint64_t>(y.count())}));
}

void run_forward(const Volume& x, ProjectionStack& y, double step, bool texture, int batch, ReconSummary& s,
                 double* kernel_ms, int repeats) {
  const auto rv = detail::ray_views(y.geometry, x);
  const Grid g = grid_of(x);
  const int nu = static_cast<int>(y.nu()), nv = static_cast<int>(y.nv());
  const std::int64_t P = y.count();
  y.data.assign(static_cast<size_t>(nu) * nv * P, 0.f);
  Stream st;
  DeviceBuffer<float> dvol;
  std::unique_ptr<TextureArray> tvol;
  if (texture) {
    tvol = std::make_unique<TextureArray>(g.nx, g.ny, g.nz, false, "projector volume texture");
    tvol->copy_in(x.data.data(), 0, g.nz, cudaMemcpyHostToDevice, st.get());
  } else {
    dvol = DeviceBuffer<float>(x.voxel_count(), "projector volume");
    check(cudaMemcpyAsync(dvol.get(), x.data.data(), x.voxel_count() * 4, cudaMemcpyHostToDevice, st.get()), "upload volume");
  }
  DeviceBuffer<float> dproj(static_cast<size_t>(batch) * nu * nv, "projector views");
  s.view_batches = static_cast<int>((P + batch - 1) / batch);
  Event e0, e1;
  std::vector<double> times;
  for (std::int64_t first = 0; first < P; first += batch) {
    const int nb = static_cast<int>(std::min<std::int64_t>(batch, P - first));
    upload_rays(rv, first, nb, st.get());
    dim3 blk(32, 8), grd((nu + 31) / 32, (nv + 7) / 8, nb);
    for (int r = 0; r < std::max(1, repeats + (repeats > 0 ? 1 : 0)); ++r) {
      e0.record(st.get());
      if (texture) forward_kernel<true><<<grd, blk, 0, st.get()>>>(tvol->tex(), nullptr, dproj.get(), g, nu, nv, static_cast<float>(step));
      else forward_kernel<false><<<grd, blk, 0, st.get()>>>(0, dvol.get(), dproj.get(), g, nu, nv, static_cast<float>(step));
      check_launch("forward projection");
      e1.record(st.get());
      if (repeats > 0 && r > 0) times.push_back(Event::ms(e0, e1));
    }
    check(cudaMemcpyAsync(y.data.data() + static_cast<size_t>(first) * nu * nv, dproj.get(), static_cast<size_t>(nb) * nu * nv * 4,
                          cudaMemcpyDeviceToHost, st.get()), "download views");
  }
  st.sync("forward projection");
  if (kernel_ms && !times.empty()) {
    std::sort(times.begin(), times.end());
    *kernel_ms = times[times.size() / 2];
  }
}

}  // namespace

void forward(const Volume& x, ProjectionStack& y, double step, bool texture, std::uint64_t mem_limit, ReconSummary& s) {
  check(cudaSetDevice(0), "set device");
  const int batch = plan_batch(x, y, mem_limit, "forward projection: volume plus one view");
  run_forward(x, y, step, texture, batch, s, nullptr, 0);
}

void back(const ProjectionStack& y, Volume& x, double step, std::uint64_t mem_limit, ReconSummary& s) {
  check(cudaSetDevice(0), "set device");
  const int batch = plan_batch(x, y, mem_limit, "back projection: volume plus one view");
  const auto rv = detail::ray_views(y.geometry, x);
  const Grid g = grid_of(x);
  const int nu = static_cast<int>(y.nu()), nv = static_cast<int>(y.nv());
  const std::int64_t P = y.count();
  Stream st;
  DeviceBuffer<float> dvol(x.voxel_count(), "back projection volume");
  check(cudaMemsetAsync(dvol.get(), 0, x.voxel_count() * 4, st.get()), "memset");
  DeviceBuffer<float> dproj(static_cast<size_t>(batch) * nu * nv, "back projection views");
  s.view_batches = static_cast<int>((P + batch - 1) / batch);
  for (std::int64_t first = 0; first < P; first += batch) {
    const int nb = static_cast<int>(std::min<std::int64_t>(batch, P - first));
    upload_rays(rv, first, nb, st.get());
    check(cudaMemcpyAsync(dproj.get(), y.view(first), static_cast<size_t>(nb) * nu * nv * 4, cudaMemcpyHostToDevice, st.get()),
          "upload views");
    dim3 blk(32, 8), grd((nu + 31) / 32, (nv + 7) / 8, nb);
    back_kernel<<<grd, blk, 0, st.get()>>>(dproj.get(), dvol.get(), g, nu, nv, static_cast<float>(step));
    check_launch("back projection");
  }
  check(cudaMemcpyAsync(x.data.data(), dvol.get(), x.voxel_count() * 4, cudaMemcpyDeviceToHost, st.get()), "download volume");
  st.sync("back projection");
}

DeviceTimings forward_bench(const Volume& x, ProjectionStack& y, double step, bool texture, int repeats) {
  check(cudaSetDevice(0), "set device");
  ReconSummary s;
  DeviceTimings t;
  const int batch = plan_batch(x, y, 0, "forward bench");
  run_forward(x, y, step, texture, batch, s, &t.forward_ms, std::max(1, repeats));
  t.views_per_batch = batch;
  return t;
}

}  // namespace ct4d::recon::cuda

// FDK on the GPU: weights, cuFFT ramp filter, voxel-driven texture backprojection.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <sstream>
#include <vector>

#include <cuda_fp16.h>

#include "cuda_backend.hpp"
#include "cuda_common.cuh"
#include "fdk_plan.hpp"

namespace ct4d::recon::cuda {

namespace {

constexpr int kZ = 16;       // voxels per thread along the third index axis
constexpr int kChunk = 64;   // views per backprojection launch (their matrices are one kernel parameter)
constexpr int kFilterBatch = 64;  // views per filtering pass
constexpr int kSlabPlanes = 32;   // planes per slab of the overlapped download
/// The index-to-detector matrices of one launch's views, passed by value: kernel
/// parameters live in the constant bank (the same broadcast reads as __constant__
/// memory) but belong to the launch, so concurrent FDKs on other streams or threads
/// cannot overwrite each other's views. __grid_constant__ lets the kernels index the
/// array without a per-thread copy. 3 KiB, within the 4 KiB parameter limit.
struct ViewMats {
  float m[kChunk * 12];
};
static_assert(sizeof(ViewMats) <= 4000, "kernel parameters are limited to 4 KiB");

__global__ void weight_pack(const float* __restrict__ raw, float2* __restrict__ z, int nu, int nv, int n, int pairs, int pad_lo,
                            const float* __restrict__ colw, const float* __restrict__ u0, const float* __restrict__ v0,
                            const float* __restrict__ sdd, float su, float sv, unsigned long long* bad) {
  const int io = blockIdx.x * blockDim.x + threadIdx.x;
  const int pr = blockIdx.y, b = blockIdx.z;
  if (io >= n) return;
  const int i = io - pad_lo;  // measured pixel
  float2 out = make_float2(0.f, 0.f);
  if (i >= 0 && i < nu) {
    const int j0 = 2 * pr;
    const float s = sdd[b], u = u0[b] + i * su, cw = colw[static_cast<size_t>(b) * nu + i];
    const float uu = s * s + u * u;
    float v = v0[b] + j0 * sv;
    float a = raw[(static_cast<size_t>(b) * nv + j0) * nu + i];
    if (!isfinite(a)) {
      a = 0.f;
      atomicAdd(bad, 1ull);
    }
    out.x = a * cw * (s / sqrtf(uu + v * v));
    if (j0 + 1 < nv) {
      v += sv;
      float c = raw[(static_cast<size_t>(b) * nv + j0 + 1) * nu + i];
      if (!isfinite(c)) {
        c = 0.f;
        atomicAdd(bad, 1ull);
      }
      out.y = c * cw * (s / sqrtf(uu + v * v));
    }
  }
  z[(static_cast<size_t>(b) * pairs + pr) * n + io] = out;
}

__global__ void mul_ramp(float2* __restrict__ z, const float* __restrict__ ramp, int n, size_t total) {
  const size_t idx = static_cast<size_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (idx >= total) return;
  const float h = ramp[idx & static_cast<size_t>(n - 1)];
  float2 v = z[idx];
  v.x *= h;
  v.y *= h;
  z[idx] = v;
}

__global__ void unpack(const float2* __restrict__ z, float* __restrict__ lin, int nu, int nv, int n, int pairs) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y, b = blockIdx.z;
  if (i >= nu) return;
  const float2 v = z[(static_cast<size_t>(b) * pairs + j / 2) * n + i];
  lin[(static_cast<size_t>(b) * nv + j) * nu + i] = (j & 1) ? v.y : v.x;
}

/// Axial: the third index axis is the rotation axis, so along it only v changes (u and
/// the depth w are constant): one reciprocal per view and thread, one fetch per update.
template <bool Axial>
__global__ void __launch_bounds__(256) backproject(cudaTextureObject_t tex, float* __restrict__ vol, int nx, int ny,
                                                   int nz, int layer0, int nviews, int accumulate,
                                                   const __grid_constant__ ViewMats mats) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int k0 = blockIdx.z * kZ;
  if (i >= nx || j >= ny) return;
  float acc[kZ];
#pragma unroll
  for (int z = 0; z < kZ; ++z) acc[z] = 0.f;
  const float fi = static_cast<float>(i), fj = static_cast<float>(j), fk = static_cast<float>(k0);
  for (int p = 0; p < nviews; ++p) {
    const float* m = mats.m + 12 * p;
    const float x = fmaf(m[0], fi, fmaf(m[1], fj, fmaf(m[2], fk, m[3])));
    const float y = fmaf(m[4], fi, fmaf(m[5], fj, fmaf(m[6], fk, m[7])));
    const float w = fmaf(m[8], fi, fmaf(m[9], fj, fmaf(m[10], fk, m[11])));
    if (Axial) {
      if (w <= 0.f) continue;
      const float iw = 1.0f / w;
      const float u = fmaf(x, iw, 0.5f), v = fmaf(y, iw, 0.5f), dv = m[6] * iw, wt = iw * iw;
#pragma unroll
      for (int z = 0; z < kZ; ++z) acc[z] = fmaf(wt, tex2DLayered<float>(tex, u, fmaf(dv, static_cast<float>(z), v), layer0 + p), acc[z]);
    } else {
#pragma unroll
      for (int z = 0; z < kZ; ++z) {
        const float fz = static_cast<float>(z);
        const float ww = fmaf(m[10], fz, w);
        const float iw = ww > 0.f ? 1.0f / ww : 0.f;
        const float u = fmaf(fmaf(m[2], fz, x), iw, 0.5f), v = fmaf(fmaf(m[6], fz, y), iw, 0.5f);
        acc[z] = fmaf(iw * iw, tex2DLayered<float>(tex, u, v, layer0 + p), acc[z]);
      }
    }
  }
#pragma unroll
  for (int z = 0; z < kZ; ++z) {
    const int k = k0 + z;
    if (k < nz) {
      const size_t idx = static_cast<size_t>(i) + static_cast<size_t>(nx) * (static_cast<size_t>(j) + static_cast<size_t>(ny) * k);
      vol[idx] = accumulate ? vol[idx] + acc[z] : acc[z];
    }
  }
}

/// One fetch of texel type T per plane along the axis at the detector point of (x, y, w)
/// (homogeneous, depth w): add(z, 1 / w^2, texel of plane z) for each of the KZ planes.
template <typename T, int KZ, typename F>
__device__ __forceinline__ void fetch_planes(cudaTextureObject_t tex, float x, float y, float w, float dvdk, int layer, F&& add) {
  if (w <= 0.f) return;
  const float iw = 1.0f / w;
  const float u = fmaf(x, iw, 0.5f), v = fmaf(y, iw, 0.5f), dv = dvdk * iw, wt = iw * iw;
#pragma unroll
  for (int z = 0; z < KZ; ++z) add(z, wt, tex2DLayered<T>(tex, u, fmaf(dv, static_cast<float>(z), v), layer));
}

/// float2 texels: .x is added to `first`, .y to `second`, both weighted by 1 / w^2.
template <int KZ>
__device__ __forceinline__ void fetch_pair(cudaTextureObject_t tex, float x, float y, float w, float dvdk, int layer,
                                           float (&first)[KZ], float (&second)[KZ]) {
  fetch_planes<float2, KZ>(tex, x, y, w, dvdk, layer, [&](int z, float wt, float2 t) {
    first[z] = fmaf(wt, t.x, first[z]);
    second[z] = fmaf(wt, t.y, second[z]);
  });
}

/// Packed views: view p and view p + P/2 are a half turn apart and the grid maps onto
/// itself under the half turn about the axis, so voxel b = (nx-1-i, ny-1-j, k) seen from
/// view p + P/2 lands where voxel a = (i, j, k) lands in view p, at the same depth. One
/// float2 texel holds both views: the fetch at a's point in view p gives a's value of
/// view p and b's value of view p + P/2; the fetch at b's point gives b's value of view p
/// and a's of view p + P/2. Two fetches, four updates: each thread owns the pair (a, b),
/// and threads cover j < ny/2. KZ planes per thread.
template <int KZ>
__global__ void __launch_bounds__(256) backproject_pair(cudaTextureObject_t tex, float* __restrict__ vol, int nx, int ny,
                                                        int nz, int layer0, int npairs, int accumulate,
                                                        const __grid_constant__ ViewMats mats) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int k0 = blockIdx.z * KZ;
  if (i >= nx || 2 * j >= ny) return;
  float acc_a[KZ], acc_b[KZ];
#pragma unroll
  for (int z = 0; z < KZ; ++z) acc_a[z] = acc_b[z] = 0.f;
  const float fi = static_cast<float>(i), fj = static_cast<float>(j), fk = static_cast<float>(k0);
  const float gi = static_cast<float>(nx - 1 - i), gj = static_cast<float>(ny - 1 - j);
  for (int p = 0; p < npairs; ++p) {
    const float* m = mats.m + 12 * p;
    const float xk = fmaf(m[2], fk, m[3]), yk = fmaf(m[6], fk, m[7]), wk = fmaf(m[10], fk, m[11]);
    const float xa = fmaf(m[0], fi, fmaf(m[1], fj, xk)), ya = fmaf(m[4], fi, fmaf(m[5], fj, yk));
    const float wa = fmaf(m[8], fi, fmaf(m[9], fj, wk));
    const float xb = fmaf(m[0], gi, fmaf(m[1], gj, xk)), yb = fmaf(m[4], gi, fmaf(m[5], gj, yk));
    const float wb = fmaf(m[8], gi, fmaf(m[9], gj, wk));
    fetch_pair<KZ>(tex, xa, ya, wa, m[6], layer0 + p, acc_a, acc_b);  // view p at a, view p + P/2 at b
    fetch_pair<KZ>(tex, xb, yb, wb, m[6], layer0 + p, acc_b, acc_a);  // view p at b, view p + P/2 at a
  }
  const size_t plane = static_cast<size_t>(nx) * ny;
  const size_t a = static_cast<size_t>(i) + static_cast<size_t>(nx) * j;
  const size_t b = static_cast<size_t>(nx - 1 - i) + static_cast<size_t>(nx) * (ny - 1 - j);
#pragma unroll
  for (int z = 0; z < KZ; ++z) {
    const int k = k0 + z;
    if (k < nz) {
      const size_t o = plane * k;
      vol[o + a] = accumulate ? vol[o + a] + acc_a[z] : acc_a[z];
      vol[o + b] = accumulate ? vol[o + b] + acc_b[z] : acc_b[z];
    }
  }
}

__global__ void interleave(const float* __restrict__ lin, float2* __restrict__ out, size_t half_count) {
  const size_t idx = static_cast<size_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (idx >= half_count) return;
  out[idx] = make_float2(lin[idx], lin[idx + half_count]);
}

/// half4 texels (views p, p + P/4, p + P/2, p + 3P/4), read as float4: component c goes
/// to acc[(Q + c) & 3], weighted by 1 / w^2.
template <int KZ, int Q>
__device__ __forceinline__ void fetch_quad(cudaTextureObject_t tex, float x, float y, float w, float dvdk, int layer,
                                           float (&acc)[4][KZ]) {
  fetch_planes<float4, KZ>(tex, x, y, w, dvdk, layer, [&](int z, float wt, float4 t) {
    acc[Q][z] = fmaf(wt, t.x, acc[Q][z]);
    acc[(Q + 1) & 3][z] = fmaf(wt, t.y, acc[(Q + 1) & 3][z]);
    acc[(Q + 2) & 3][z] = fmaf(wt, t.z, acc[(Q + 2) & 3][z]);
    acc[(Q + 3) & 3][z] = fmaf(wt, t.w, acc[(Q + 3) & 3][z]);
  });
}

/// Quad views: views p + cP/4 (c = 0..3) are quarter turns apart and the square grid
/// maps onto itself under the quarter turn R about the axis (quad_direction), so view
/// p + cP/4 sees voxel R^c(x) where view p sees x, at the same depth. One half4 texel
/// holds the four views: the fetch at x's point in view p gives view p + cP/4's value of
/// R^c(x). Each thread owns the orbit (x, Rx, R^2x, R^3x) of a voxel of the quadrant
/// i, j < n/2: four fetches, sixteen updates per quarter-turn view and plane. The texels
/// hold the filtered values times a power of two (`inv_scale` undoes it), so that half
/// precision keeps its 11 significant bits down to the smallest values.
template <int KZ>
__global__ void __launch_bounds__(256) backproject_quad(cudaTextureObject_t tex, float* __restrict__ vol, int n, int nz, int layer0,
                                                        int nquads, int accumulate, int dir, const float* __restrict__ inv_scale,
                                                        const __grid_constant__ ViewMats mats) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int k0 = blockIdx.z * KZ;
  if (2 * i >= n || 2 * j >= n) return;
  const int n1 = n - 1;
  int vi[4], vj[4];
  vi[0] = i, vj[0] = j;
  vi[2] = n1 - i, vj[2] = n1 - j;
  if (dir > 0) vi[1] = n1 - j, vj[1] = i, vi[3] = j, vj[3] = n1 - i;
  else vi[1] = j, vj[1] = n1 - i, vi[3] = n1 - j, vj[3] = i;
  float fi[4], fj[4];
#pragma unroll
  for (int q = 0; q < 4; ++q) fi[q] = static_cast<float>(vi[q]), fj[q] = static_cast<float>(vj[q]);
  float acc[4][KZ];
#pragma unroll
  for (int q = 0; q < 4; ++q)
#pragma unroll
    for (int z = 0; z < KZ; ++z) acc[q][z] = 0.f;
  const float fk = static_cast<float>(k0);
  for (int p = 0; p < nquads; ++p) {
    const float* m = mats.m + 12 * p;
    const float xk = fmaf(m[2], fk, m[3]), yk = fmaf(m[6], fk, m[7]), wk = fmaf(m[10], fk, m[11]);
    auto at = [&](int q, float& x, float& y, float& w) {
      x = fmaf(m[0], fi[q], fmaf(m[1], fj[q], xk));
      y = fmaf(m[4], fi[q], fmaf(m[5], fj[q], yk));
      w = fmaf(m[8], fi[q], fmaf(m[9], fj[q], wk));
    };
    float x, y, w;
    at(0, x, y, w);
    fetch_quad<KZ, 0>(tex, x, y, w, m[6], layer0 + p, acc);
    at(1, x, y, w);
    fetch_quad<KZ, 1>(tex, x, y, w, m[6], layer0 + p, acc);
    at(2, x, y, w);
    fetch_quad<KZ, 2>(tex, x, y, w, m[6], layer0 + p, acc);
    at(3, x, y, w);
    fetch_quad<KZ, 3>(tex, x, y, w, m[6], layer0 + p, acc);
  }
  const float sc = *inv_scale;
  const size_t plane = static_cast<size_t>(n) * n;
#pragma unroll
  for (int z = 0; z < KZ; ++z) {
    const int k = k0 + z;
    if (k >= nz) continue;
#pragma unroll
    for (int q = 0; q < 4; ++q) {
      const size_t o = plane * k + static_cast<size_t>(vi[q]) + static_cast<size_t>(n) * vj[q];
      vol[o] = accumulate ? fmaf(acc[q][z], sc, vol[o]) : acc[q][z] * sc;
    }
  }
}

/// Largest |value| of n floats into *mx (float bits; non-negative floats order as
/// unsigned integers). *mx starts at 0.
__global__ void abs_max(const float* __restrict__ lin, size_t n, unsigned int* mx) {
  float m = 0.f;
  for (size_t idx = static_cast<size_t>(blockIdx.x) * blockDim.x + threadIdx.x; idx < n; idx += static_cast<size_t>(gridDim.x) * blockDim.x)
    m = fmaxf(m, fabsf(lin[idx]));
#pragma unroll
  for (int off = 16; off > 0; off >>= 1) m = fmaxf(m, __shfl_xor_sync(0xffffffffu, m, off));
  if ((threadIdx.x & 31) == 0) atomicMax(mx, __float_as_uint(m));
}

/// Views p, p + Q, p + 2Q, p + 3Q (Q = P/4) of the linear filtered stack into one half4
/// texel each, times the power of two that puts the largest |value| just under 2^14
/// (half's largest finite value is 65504); *inv_scale gets its inverse.
__global__ void interleave_quad(const float* __restrict__ lin, ushort4* __restrict__ out, size_t quarter, const unsigned int* mx,
                                float* inv_scale) {
  const size_t idx = static_cast<size_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  const float big = __uint_as_float(*mx);
  int e = 0;
  frexpf(big, &e);  // big = f 2^e, f in [0.5, 1)
  const float sc = big > 0.f ? ldexpf(1.f, 14 - e) : 1.f;
  if (idx == 0) *inv_scale = 1.f / sc;
  if (idx >= quarter) return;
  auto h = [&](float v) { return __half_as_ushort(__float2half_rn(v * sc)); };
  out[idx] = make_ushort4(h(lin[idx]), h(lin[idx + quarter]), h(lin[idx + 2 * quarter]), h(lin[idx + 3 * quarter]));
}

/// The slab [k0, k0 + nk) of `vol` as its own grid.
Volume slab_grid(const Volume& vol, std::int64_t k0, std::int64_t nk) {
  Volume s;
  s.size = {vol.size[0], vol.size[1], nk};
  s.spacing_mm = vol.spacing_mm;
  s.direction = vol.direction;
  s.origin_mm = vol.world(0, 0, static_cast<double>(k0));
  return s;
}

/// memcpy on several host threads: one thread does not keep up with the copy engine.
void host_copy(float* dst, const float* src, size_t n) {
  parallel_for(static_cast<std::int64_t>(n), [&](std::int64_t a, std::int64_t b) {
    std::memcpy(dst + a, src + a, static_cast<size_t>(b - a) * sizeof(float));
  }, std::int64_t{1} << 20);
}

/// Holds the filtered views of a scan on the GPU (all, or a batch) and backprojects them.
class FdkGpu {
 public:
  FdkGpu(const ProjectionStack& p, const detail::FdkPrep* prep, int batch_views, cudaStream_t st)
      : p_(p), prep_(prep), st_(st), nu_(p.nu()), nuo_(prep ? prep->nu_out : p.nu()), nv_(p.nv()), batch_(batch_views),
        arr_(batch_views > 0 ? std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_),
                                                             static_cast<size_t>(batch_views), true, "fdk filtered views")
                             : nullptr) {
    geo_ = p.geometry;
    if (prep_) geo_.detector = prep_->out_grid;
    if (prep_) {
      const int fb = std::min<int>(batch_ > 0 ? batch_ : static_cast<int>(p.count()), kFilterBatch);
      n_ = static_cast<int>(prep_->n_fft);
      pairs_ = static_cast<int>((nv_ + 1) / 2);
      raw_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nuo_ * nv_, "fdk raw views");
      raw2_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nu_ * nv_, "fdk raw views (second buffer)");
      lin_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nuo_ * nv_, "fdk filtered chunk");
      z_ = DeviceBuffer<float2>(static_cast<size_t>(fb) * pairs_ * n_, "fdk fft buffer");
      ramp_ = upload(prep_->ramp, "fdk ramp");
      colw_ = upload(prep_->col_weight, "fdk weights");
      u0_ = upload(prep_->cos_u0, "fdk u0");
      v0_ = upload(prep_->cos_v0, "fdk v0");
      sdd_ = upload(prep_->cos_sdd, "fdk sdd");
      bad_ = DeviceBuffer<unsigned long long>(1, "fdk counter");
      check(cudaMemsetAsync(bad_.get(), 0, sizeof(unsigned long long), st_), "memset");
      plan_ = std::make_unique<FftPlan>(n_, fb * pairs_, st_);
      fb_ = fb;
    }
  }

  /// Bytes the GPU needs for a batch of `b` views (filtering buffers included).
  static std::uint64_t batch_bytes(const ProjectionStack& p, const detail::FdkPrep* prep, int b) {
    const std::uint64_t view = static_cast<std::uint64_t>(prep ? prep->nu_out : p.nu()) * p.nv() * 4;
    std::uint64_t bytes = view * b;
    if (prep) {
      const int fb = std::min(b, kFilterBatch);
      const std::uint64_t pairs = (p.nv() + 1) / 2;
      bytes += 3 * view * fb + pairs * prep->n_fft * 8 * fb + FftPlan::estimate_bytes(static_cast<int>(prep->n_fft), static_cast<int>(fb * pairs));
      bytes += static_cast<std::uint64_t>(p.count()) * (p.nu() + 3) * 4 + prep->n_fft * 4;
    }
    return bytes + (64u << 20);  // context, constant banks, allocation rounding
  }

  /// Loads views [first, first + count) into the array's layers [0, count): filtered
  /// from the raw data with prep, or uploaded as they are. dev_raw: the raw views are
  /// already on the GPU (benchmarks).
  void load(std::int64_t first, int count, const float* dev_raw = nullptr) {
    const size_t view = static_cast<size_t>(nu_) * nv_;
    if (!prep_) {
      arr_->copy_in(p_.view(first), 0, count, cudaMemcpyHostToDevice, st_);
      return;
    }
    for (int b0 = 0; b0 < count; b0 += fb_) {
      const int nb = std::min(fb_, count - b0);
      const std::int64_t v0 = first + b0;
      const float* src = raw2_.get();
      if (dev_raw) src = dev_raw + v0 * view;
      else check(cudaMemcpyAsync(raw2_.get(), p_.view(v0), nb * view * 4, cudaMemcpyHostToDevice, st_), "upload views");
      filter_chunk(src, v0, nb, b0);
    }
  }

  /// Uploads, filters and backprojects views [first, first + count) chunk by chunk:
  /// the upload of a chunk (copy stream, two buffers) overlaps the filtering and
  /// backprojection of the previous one.
  void stream_views(std::int64_t first, int count, float* dvol, const Volume& slab, bool accumulate) {
    const size_t view = static_cast<size_t>(nu_) * nv_;
    float* bufs[2] = {raw2_.get(), raw_.get()};
    for (int b0 = 0, c = 0; b0 < count; b0 += fb_, ++c) {
      const int nb = std::min(fb_, count - b0);
      const std::int64_t v0 = first + b0;
      float* buf = bufs[c & 1];
      check(cudaStreamWaitEvent(copy_.get(), done_[c & 1].get(), 0), "wait");
      check(cudaMemcpyAsync(buf, p_.view(v0), nb * view * 4, cudaMemcpyHostToDevice, copy_.get()), "upload views");
      up_[c & 1].record(copy_.get());
      check(cudaStreamWaitEvent(st_, up_[c & 1].get(), 0), "wait");
      filter_chunk(buf, v0, nb, b0, /*lin=*/lin_.get());
      done_[c & 1].record(st_);
      backproject_into(dvol, slab, v0, nb, accumulate || b0 > 0, b0);
    }
  }

  /// Weights and filters nb raw views (first scan view v0) into array layers [layer, layer + nb).
  /// fst: the stream to filter on (default: the backprojection stream); the FFT plan is
  /// bound to it here, as every use of the plan goes through this function.
  void filter_chunk(const float* src, std::int64_t v0, int nb, int layer, float* lin = nullptr, cudaStream_t fst = nullptr) {
    const cudaStream_t fs = fst ? fst : st_;
    check_fft(cufftSetStream(plan_->get(), fs), "set stream");
    dim3 g((n_ + 255) / 256, pairs_, nb);
    weight_pack<<<g, 256, 0, fs>>>(src, z_.get(), static_cast<int>(nu_), static_cast<int>(nv_), n_, pairs_,
                                    static_cast<int>(prep_->pad_lo), colw_.get() + v0 * nu_, u0_.get() + v0, v0_.get() + v0,
                                    sdd_.get() + v0, prep_->su, prep_->sv, bad_.get());
    check_launch("weight_pack");
    if (nb < fb_)  // the plan transforms a full batch: clear the unused tail
      check(cudaMemsetAsync(z_.get() + static_cast<size_t>(nb) * pairs_ * n_, 0,
                            static_cast<size_t>(fb_ - nb) * pairs_ * n_ * sizeof(float2), fs), "memset");
    check_fft(cufftExecC2C(plan_->get(), reinterpret_cast<cufftComplex*>(z_.get()), reinterpret_cast<cufftComplex*>(z_.get()), CUFFT_FORWARD), "forward");
    const size_t total = static_cast<size_t>(fb_) * pairs_ * n_;
    mul_ramp<<<static_cast<unsigned>((total + 255) / 256), 256, 0, fs>>>(z_.get(), ramp_.get(), n_, total);
    check_launch("mul_ramp");
    check_fft(cufftExecC2C(plan_->get(), reinterpret_cast<cufftComplex*>(z_.get()), reinterpret_cast<cufftComplex*>(z_.get()), CUFFT_INVERSE), "inverse");
    dim3 gu((static_cast<unsigned>(nuo_) + 255) / 256, static_cast<unsigned>(nv_), nb);
    if (!lin) lin = raw_.get();
    unpack<<<gu, 256, 0, fs>>>(z_.get(), lin, static_cast<int>(nuo_), static_cast<int>(nv_), n_, pairs_);
    check_launch("unpack");
    if (arr_) arr_->copy_in(lin, layer, nb, cudaMemcpyDeviceToDevice, fs);
  }

  /// Backprojects the `count` loaded views (first scan view `first`) into the slab.
  void backproject_into(float* dvol, const Volume& slab, std::int64_t first, int count, bool accumulate, int layer_base = 0) {
    const auto mats = detail::index_matrices(geo_, slab);
    const int nx = static_cast<int>(slab.size[0]), ny = static_cast<int>(slab.size[1]), nz = static_cast<int>(slab.size[2]);
    for (int c0 = 0; c0 < count; c0 += kChunk) {
      const int nc = std::min(kChunk, count - c0);
      ViewMats m{};
      bool axial = true;
      for (int q = 0; q < nc; ++q) {
        const auto& d = mats[first + c0 + q];
        const double wc = d[8] * 0.5 * nx + d[9] * 0.5 * ny + d[10] * 0.5 * nz + d[11];
        if (std::abs(d[2]) * nz > 1e-4 * std::abs(wc) || std::abs(d[10]) * nz > 1e-7 * std::abs(wc)) axial = false;
        for (int e = 0; e < 12; ++e) m.m[q * 12 + e] = static_cast<float>(d[e]);
      }
      dim3 blk(32, 8);
      dim3 g((nx + 31) / 32, (ny + 7) / 8, (nz + kZ - 1) / kZ);
      const int acc = (accumulate || c0 > 0) ? 1 : 0;
      if (axial) backproject<true><<<g, blk, 0, st_>>>(arr_->tex(), dvol, nx, ny, nz, layer_base + c0, nc, acc, m);
      else backproject<false><<<g, blk, 0, st_>>>(arr_->tex(), dvol, nx, ny, nz, layer_base + c0, nc, acc, m);
      check_launch("backproject");
    }
  }

  /// Packed path, step 1: filters every view into linear memory and pairs views p and
  /// p + P/2 into a float2 layered texture. dev_raw: raw views already on the GPU.
  void prepare_packed(const float* dev_raw = nullptr) {
    const std::int64_t P = p_.count();
    const size_t view = static_cast<size_t>(nu_) * nv_, vo = static_cast<size_t>(nuo_) * nv_;
    ensure_packed();
    for (std::int64_t b0 = 0; b0 < P; b0 += fb_) {
      const int nb = static_cast<int>(std::min<std::int64_t>(fb_, P - b0));
      const float* src = raw2_.get();
      if (dev_raw) src = dev_raw + b0 * view;
      else check(cudaMemcpyAsync(raw2_.get(), p_.view(b0), nb * view * 4, cudaMemcpyHostToDevice, st_), "upload views");
      filter_chunk(src, b0, nb, 0, all_.get() + b0 * vo);
    }
    pair_views();
  }

  /// The packed path takes four views per half4 texel (views k + cP/4) instead of two;
  /// `dir` is quad_direction's quarter turn (+1 or -1). Before the first packed call.
  void use_quads(int dir) { quad_dir_ = dir; }
  bool quads() const { return quad_dir_ != 0; }

  /// Allocates what the packed path needs (once).
  void ensure_packed() {
    const std::int64_t P = p_.count(), P2 = P / 2, P4 = P / 4;
    const size_t vo = static_cast<size_t>(nuo_) * nv_;
    if (!all_.get()) all_ = DeviceBuffer<float>(static_cast<size_t>(P) * vo, "fdk filtered views (linear)");
    if (quads()) {
      if (!quads4_.get()) quads4_ = DeviceBuffer<ushort4>(static_cast<size_t>(P4) * vo, "fdk quad views");
      if (!qmax_.get()) qmax_ = DeviceBuffer<unsigned int>(1, "fdk quad scale");
      if (!qscale_.get()) qscale_ = DeviceBuffer<float>(1, "fdk quad scale");
      if (!arr2_) arr2_ = std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_), static_cast<size_t>(P4),
                                                         true, "fdk quad views texture", 4);
      return;
    }
    if (!pairs2_.get()) pairs2_ = DeviceBuffer<float2>(static_cast<size_t>(P2) * vo, "fdk paired views");
    if (!arr2_) arr2_ = std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_), static_cast<size_t>(P2), true,
                                                       "fdk paired views texture", 2);
  }

  /// Pairs the filtered views p and p + P/2 (linear buffer) into the float2 texture, or
  /// (quads) views p + cP/4 into the half4 texture.
  void pair_views() {
    if (quads()) {
      const size_t quarter = static_cast<size_t>(p_.count() / 4) * nuo_ * nv_;
      check(cudaMemsetAsync(qmax_.get(), 0, sizeof(unsigned int), st_), "memset");
      abs_max<<<1024, 256, 0, st_>>>(all_.get(), 4 * quarter, qmax_.get());
      check_launch("abs_max");
      interleave_quad<<<static_cast<unsigned>((quarter + 255) / 256), 256, 0, st_>>>(all_.get(), quads4_.get(), quarter, qmax_.get(),
                                                                                       qscale_.get());
      check_launch("interleave_quad");
      arr2_->copy_in(quads4_.get(), 0, static_cast<size_t>(p_.count() / 4), cudaMemcpyDeviceToDevice, st_);
      return;
    }
    const std::int64_t P2 = p_.count() / 2;
    const size_t half = static_cast<size_t>(P2) * nuo_ * nv_;
    interleave<<<static_cast<unsigned>((half + 255) / 256), 256, 0, st_>>>(all_.get(), pairs2_.get(), half);
    check_launch("interleave");
    arr2_->copy_in(pairs2_.get(), 0, static_cast<size_t>(P2), cudaMemcpyDeviceToDevice, st_);
  }

  /// Host to host with every filtered view resident and the volume in one piece.
  /// Uploads go through two page-locked buffers: host threads fill one while the copy
  /// engine drains the other. Plain kernel: the first `split` views (about half) are
  /// backprojected into the whole volume as they arrive, which hides the upload; the
  /// rest go slab by slab, and each slab's download (through the same page-locked
  /// buffers, emptied by host threads) overlaps the next slabs' backprojection. Packed:
  /// every view is filtered and paired first, then the pairs go slab by slab.
  void run_host_to_host(Volume& vol, float* dvol, bool packed, ReconSummary& s) {
    const double t0 = detail::now_s();
    const std::int64_t P = p_.count(), nz = vol.size[2];
    const size_t view = static_cast<size_t>(nu_) * nv_, vo = static_cast<size_t>(nuo_) * nv_;
    const size_t plane = static_cast<size_t>(vol.size[0]) * vol.size[1];
    const std::int64_t nk = std::min<std::int64_t>(nz, kSlabPlanes);
    const size_t stage = std::max(static_cast<size_t>(fb_) * view, static_cast<size_t>(nk) * plane);
    PinnedBuffer<float> pin0(stage, "fdk staging"), pin1(stage, "fdk staging");
    float* pins[2] = {pin0.get(), pin1.get()};
    float* bufs[2] = {raw2_.get(), raw_.get()};
    Event dma[2], filtered, ready;
    if (packed) ensure_packed();
    // Filtering runs on its own stream so that it keeps pace with the uploads instead of
    // queueing behind the backprojections; it starts after what the constructor queued.
    Stream fs;
    ready.record(st_);
    check(cudaStreamWaitEvent(fs.get(), ready.get(), 0), "wait");
    const std::int64_t split = packed ? 0 : (P / 2) / fb_ * fb_;
    int c = 0;
    for (std::int64_t v0 = 0; v0 < P; v0 += fb_, ++c) {
      const int nb = static_cast<int>(std::min<std::int64_t>(fb_, P - v0));
      const int b = c & 1;
      if (c >= 2) dma[b].sync("fdk upload");  // pins[b] is free again
      host_copy(pins[b], p_.view(v0), nb * view);
      check(cudaStreamWaitEvent(copy_.get(), done_[b].get(), 0), "wait");  // bufs[b] no longer read
      check(cudaMemcpyAsync(bufs[b], pins[b], nb * view * 4, cudaMemcpyHostToDevice, copy_.get()), "upload views");
      dma[b].record(copy_.get());
      check(cudaStreamWaitEvent(fs.get(), dma[b].get(), 0), "wait");
      filter_chunk(bufs[b], v0, nb, static_cast<int>(v0), packed ? all_.get() + v0 * vo : lin_.get(), fs.get());
      done_[b].record(fs.get());
      filtered.record(fs.get());
      if (!packed && v0 + nb <= split) {
        check(cudaStreamWaitEvent(st_, filtered.get(), 0), "wait");
        backproject_into(dvol, vol, v0, nb, v0 > 0, static_cast<int>(v0));
      }
    }
    check(cudaStreamWaitEvent(st_, filtered.get(), 0), "wait");  // every view filtered
    if (packed) pair_views();
    s.seconds_weight_filter = detail::now_s() - t0;  // host time to upload (the GPU filters meanwhile)
    const int S = static_cast<int>((nz + nk - 1) / nk);
    auto planes_of = [&](int q) { return std::min<std::int64_t>(nk, nz - q * nk); };  // slab q starts at plane q * nk
    std::vector<Event> slab_done(static_cast<size_t>(S));
    for (int q = 0; q < S; ++q) {
      const std::int64_t k0 = q * nk;
      const Volume sg = slab_grid(vol, k0, planes_of(q));
      if (packed) backproject_packed(dvol + k0 * plane, sg);
      else backproject_into(dvol + k0 * plane, sg, split, static_cast<int>(P - split), split > 0, static_cast<int>(split));
      slab_done[q].record(st_);
    }
    Event out[2];
    auto issue = [&](int q) {
      check(cudaStreamWaitEvent(copy_.get(), slab_done[q].get(), 0), "wait");
      check(cudaMemcpyAsync(pins[q & 1], dvol + q * nk * plane, static_cast<size_t>(planes_of(q)) * plane * 4, cudaMemcpyDeviceToHost,
                            copy_.get()),
            "download volume");
      out[q & 1].record(copy_.get());
    };
    issue(0);
    for (int q = 0; q < S; ++q) {
      if (q + 1 < S) issue(q + 1);  // its buffer was emptied by the host in step q - 1
      out[q & 1].sync("fdk download");
      host_copy(vol.data.data() + q * nk * plane, pins[q & 1], static_cast<size_t>(planes_of(q)) * plane);
    }
    const char* label = !packed ? ""
                        : quads() ? "quad views (views k, k + P/4, k + P/2, k + 3P/4 in one half4 texel); "
                                  : "packed views (view k and k + P/2 in one float2 texel); ";
    s.notes += std::string(label) + "views resident, volume downloaded in " +
               std::to_string(S) + " slab(s) overlapping the backprojection; ";
  }

  /// Packed path, step 2: two (or four) views per fetch into the whole volume (overwrites).
  void backproject_packed(float* dvol, const Volume& vol) {
    const auto mats = detail::index_matrices(geo_, vol);
    const int P2 = static_cast<int>(p_.count() / (quads() ? 4 : 2));
    const int nx = static_cast<int>(vol.size[0]), ny = static_cast<int>(vol.size[1]), nz = static_cast<int>(vol.size[2]);
    for (int c0 = 0; c0 < P2; c0 += kChunk) {
      const int nc = std::min(kChunk, P2 - c0);
      ViewMats m{};
      for (int q = 0; q < nc; ++q)
        for (int e = 0; e < 12; ++e) m.m[q * 12 + e] = static_cast<float>(mats[c0 + q][e]);
      const Tuning& tu = tuning();
      if (quads()) {
        const int kz = tu.quad_planes == 16 || tu.quad_planes == 4 ? tu.quad_planes : 8;
        const dim3 blk(tu.quad_block_x, tu.quad_block_y);
        const dim3 g((nx / 2 + blk.x - 1) / blk.x, (nx / 2 + blk.y - 1) / blk.y, (nz + kz - 1) / kz);
        const int acc = c0 > 0 ? 1 : 0;
        if (kz == 16) backproject_quad<16><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, nz, c0, nc, acc, quad_dir_, qscale_.get(), m);
        else if (kz == 4) backproject_quad<4><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, nz, c0, nc, acc, quad_dir_, qscale_.get(), m);
        else backproject_quad<8><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, nz, c0, nc, acc, quad_dir_, qscale_.get(), m);
        check_launch("backproject_quad");
        continue;
      }
      const int kz = tu.pair_planes == 8 || tu.pair_planes == 32 ? tu.pair_planes : 16;
      const dim3 blk(tu.pair_block_x, tu.pair_block_y);
      const dim3 g((nx + blk.x - 1) / blk.x, (ny / 2 + blk.y - 1) / blk.y, (nz + kz - 1) / kz);
      const int acc = c0 > 0 ? 1 : 0;
      if (kz == 8) backproject_pair<8><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, ny, nz, c0, nc, acc, m);
      else if (kz == 32) backproject_pair<32><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, ny, nz, c0, nc, acc, m);
      else backproject_pair<16><<<g, blk, 0, st_>>>(arr2_->tex(), dvol, nx, ny, nz, c0, nc, acc, m);
      check_launch("backproject_pair");
    }
  }

  /// Bytes the packed path needs beyond the volume.
  static std::uint64_t packed_bytes(const ProjectionStack& p, const detail::FdkPrep& prep) {
    const std::uint64_t vo = static_cast<std::uint64_t>(prep.nu_out) * p.nv() * 4;
    return 3 * vo * static_cast<std::uint64_t>(p.count()) + batch_bytes(p, &prep, std::min<int>(kFilterBatch, static_cast<int>(p.count())));
  }

  std::int64_t views() const { return p_.count(); }
  bool filters() const { return prep_ != nullptr; }  ///< false: the views came filtered (fdk_backproject)

  std::uint64_t bad_pixels() {
    if (!prep_) return 0;
    unsigned long long h = 0;
    check(cudaMemcpyAsync(&h, bad_.get(), sizeof h, cudaMemcpyDeviceToHost, st_), "counter");
    check(cudaStreamSynchronize(st_), "sync");
    return h;
  }

 private:
  template <typename T>
  DeviceBuffer<T> upload(const std::vector<T>& v, const char* what) {
    DeviceBuffer<T> b(v.size(), what);
    check(cudaMemcpyAsync(b.get(), v.data(), v.size() * sizeof(T), cudaMemcpyHostToDevice, st_), what);
    return b;
  }

  const ProjectionStack& p_;
  const detail::FdkPrep* prep_;
  cudaStream_t st_;
  std::int64_t nu_, nuo_, nv_;
  int batch_;
  ScanGeometry geo_;
  std::unique_ptr<TextureArray> arr_;
  int n_ = 0, pairs_ = 0, fb_ = 0;
  DeviceBuffer<float> raw_, raw2_, lin_, ramp_, colw_, u0_, v0_, sdd_;
  Stream copy_;
  Event up_[2], done_[2];
  DeviceBuffer<float2> z_, pairs2_;
  DeviceBuffer<float> all_;
  int quad_dir_ = 0;  // quads: the quarter turn of quad_direction
  DeviceBuffer<ushort4> quads4_;
  DeviceBuffer<unsigned int> qmax_;
  DeviceBuffer<float> qscale_;
  std::unique_ptr<TextureArray> arr2_;
  DeviceBuffer<unsigned long long> bad_;
  std::unique_ptr<FftPlan> plan_;
};

/// Slabs and view batches streamed through the GPU (what does not fit at once).
void split_run(FdkGpu& gpu, const Stream& st, float* dvol, Volume& vol, std::int64_t planes, int batch, int nslabs, int nbatches,
               const FdkOptions& opt, ReconSummary& s) {
  const std::int64_t P = gpu.views(), nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  double tf = 0;
  for (int sl = 0; sl < nslabs; ++sl) {
    const std::int64_t k0 = sl * planes, nk = std::min<std::int64_t>(planes, nz - k0);
    const Volume slab = slab_grid(vol, k0, nk);
    for (int b = 0; b < nbatches; ++b) {
      const std::int64_t first = static_cast<std::int64_t>(b) * batch;
      const int count = static_cast<int>(std::min<std::int64_t>(batch, P - first));
      if (gpu.filters() && nslabs == 1) {
        gpu.stream_views(first, count, dvol, slab, b > 0);  // upload, filter, backproject, overlapped
      } else {
        if (nbatches > 1 || sl == 0) {
          const double a = detail::now_s();
          gpu.load(first, count);
          tf += detail::now_s() - a;
        }
        gpu.backproject_into(dvol, slab, first, count, b > 0);
      }
      if (opt.progress) opt.progress(0.05 + 0.95 * (sl * nbatches + b + 1) / double(nslabs * nbatches), "fdk: backprojection");
    }
    check(cudaMemcpyAsync(vol.data.data() + static_cast<size_t>(k0) * nx * ny, dvol, static_cast<size_t>(nk) * nx * ny * 4,
                          cudaMemcpyDeviceToHost, st.get()), "download volume");
  }
  st.sync("fdk");
  s.seconds_weight_filter = tf;
}

}  // namespace

void release_cache() { DeviceCache::get().release(); }

void fdk(const ProjectionStack& p, const detail::FdkPrep* prep, Volume& vol, const FdkOptions& opt, ReconSummary& s) {
  const double t0 = detail::now_s();
  check(cudaSetDevice(opt.device_index), "set device");
  const std::int64_t P = p.count(), nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  std::uint64_t limit = static_cast<std::uint64_t>(0.9 * static_cast<double>(free_device_bytes()));
  if (opt.device_memory_limit_bytes) limit = std::min(limit, opt.device_memory_limit_bytes);
  const std::uint64_t plane = static_cast<std::uint64_t>(nx) * ny * 4;

  // Packed views when the geometry and the memory allow: one slab, two views per fetch,
  // or four where the quarter turn maps the grid and the views onto themselves. Else one
  // slab if any batch size allows it; else all views resident and slabs; else the
  // largest batch leaving room for 16 planes (fdk_plan.cpp).
  bool packable_geometry = false;
  int quad_dir = 0;
  if (prep && opt.pack_views && opt.views_per_batch == 0) {
    ScanGeometry geo = p.geometry;
    geo.detector = prep->out_grid;
    const auto mats = detail::index_matrices(geo, vol);
    packable_geometry = detail::packable(mats, vol);
    if (packable_geometry && opt.pack_quads) quad_dir = detail::quad_direction(mats, vol);
  }
  const detail::FdkMemoryPlan mp = detail::plan_fdk_memory(
      P, nz, plane, limit, packable_geometry, packable_geometry ? FdkGpu::packed_bytes(p, *prep) : 0,
      [&](int b) { return FdkGpu::batch_bytes(p, prep, b); }, opt.views_per_batch, kZ, 2048 /* layered texture depth */);
  const bool packed = mp.packed;
  if (!packed) quad_dir = 0;
  const int batch = mp.batch;
  const std::int64_t planes = mp.planes;
  const int nslabs = mp.slabs, nbatches = mp.batches;
  s.slabs = nslabs;
  s.view_batches = nbatches;
  s.device = Device::Cuda;
  s.kernel = quad_dir ? BackprojectKernel::Quads : packed ? BackprojectKernel::Pairs : BackprojectKernel::Plain;
  if (nslabs > 1 || nbatches > 1) {
    std::ostringstream os;
    os << "GPU memory (" << (limit >> 20) << " MiB usable): volume in " << nslabs << " slab(s) of up to " << planes
       << " planes, views in " << nbatches << " batch(es) of up to " << batch << "; ";
    s.notes += os.str();
  }

  Stream st;
  FdkGpu gpu(p, prep, batch, st.get());
  if (quad_dir) gpu.use_quads(quad_dir);
  DeviceBuffer<float> dvol(static_cast<size_t>(planes) * nx * ny, "fdk volume slab");
  if (packed || (prep && nslabs == 1 && nbatches == 1)) {  // everything fits: the overlapped host-to-host path
    gpu.run_host_to_host(vol, dvol.get(), packed, s);
    if (opt.progress) opt.progress(1.0, "fdk: backprojection");
  } else {
    split_run(gpu, st, dvol.get(), vol, planes, batch, nslabs, nbatches, opt, s);
  }
  const std::uint64_t bad = gpu.bad_pixels();
  if (bad) s.notes += std::to_string(bad) + " non-finite pixels set to 0; ";
  s.seconds_backproject = detail::now_s() - t0 - s.seconds_weight_filter;
}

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

}  // namespace ct4d::recon::cuda

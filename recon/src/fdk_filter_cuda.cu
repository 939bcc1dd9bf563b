// FDK on the GPU, filter side: cosine and column weights, the cuFFT ramp filter's
// packing (two detector rows per complex FFT row) and unpacking, and the packing of
// filtered views into float2 (pairs) or half4 (quads) texels. Launch wrappers declared
// in fdk_kernels_cuda.cuh; the FFTs themselves run in fdk_cuda.cu.
#include <cuda_fp16.h>

#include "cuda_common.cuh"
#include "fdk_kernels_cuda.cuh"

namespace ct4d::recon::cuda {

namespace {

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

__global__ void interleave(const float* __restrict__ lin, float2* __restrict__ out, size_t half_count) {
  const size_t idx = static_cast<size_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (idx >= half_count) return;
  out[idx] = make_float2(lin[idx], lin[idx + half_count]);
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

}  // namespace

void launch_weight_pack(const float* raw, float2* z, int nu, int nv, int n, int pairs, int pad_lo, const float* colw,
                        const float* u0, const float* v0, const float* sdd, float su, float sv, unsigned long long* bad,
                        int views, cudaStream_t st) {
  const dim3 g((n + 255) / 256, pairs, views);
  weight_pack<<<g, 256, 0, st>>>(raw, z, nu, nv, n, pairs, pad_lo, colw, u0, v0, sdd, su, sv, bad);
  check_launch("weight_pack");
}

void launch_mul_ramp(float2* z, const float* ramp, int n, std::size_t total, cudaStream_t st) {
  mul_ramp<<<static_cast<unsigned>((total + 255) / 256), 256, 0, st>>>(z, ramp, n, total);
  check_launch("mul_ramp");
}

void launch_unpack(const float2* z, float* lin, int nu, int nv, int n, int pairs, int views, cudaStream_t st) {
  const dim3 g((static_cast<unsigned>(nu) + 255) / 256, static_cast<unsigned>(nv), views);
  unpack<<<g, 256, 0, st>>>(z, lin, nu, nv, n, pairs);
  check_launch("unpack");
}

void launch_interleave(const float* lin, float2* out, std::size_t half_count, cudaStream_t st) {
  interleave<<<static_cast<unsigned>((half_count + 255) / 256), 256, 0, st>>>(lin, out, half_count);
  check_launch("interleave");
}

void launch_abs_max(const float* lin, std::size_t n, unsigned int* mx, cudaStream_t st) {
  abs_max<<<1024, 256, 0, st>>>(lin, n, mx);  // grid-stride: a fixed grid fills the card
  check_launch("abs_max");
}

void launch_interleave_quad(const float* lin, ushort4* out, std::size_t quarter, const unsigned int* mx, float* inv_scale,
                            cudaStream_t st) {
  interleave_quad<<<static_cast<unsigned>((quarter + 255) / 256), 256, 0, st>>>(lin, out, quarter, mx, inv_scale);
  check_launch("interleave_quad");
}

}  // namespace ct4d::recon::cuda

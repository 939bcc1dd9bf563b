// FDK on the GPU, backprojection side: voxel-driven kernels reading the filtered views
// through hardware bilinear texture fetches, one view per fetch (plain), two (pairs,
// float2 texels) or four (quads, half4 texels). Launch wrappers declared in
// fdk_kernels_cuda.cuh; they choose the launch shapes (tuning() for pairs and quads).
#include "cuda_backend.hpp"
#include "cuda_common.cuh"
#include "fdk_kernels_cuda.cuh"

namespace ct4d::recon::cuda {

namespace {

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

}  // namespace

void launch_backproject(cudaTextureObject_t tex, float* vol, int nx, int ny, int nz, int layer0, int nviews, int accumulate,
                        bool axial, const ViewMats& mats, cudaStream_t st) {
  const dim3 blk(32, 8);
  const dim3 g((nx + 31) / 32, (ny + 7) / 8, (nz + kZ - 1) / kZ);
  if (axial) backproject<true><<<g, blk, 0, st>>>(tex, vol, nx, ny, nz, layer0, nviews, accumulate, mats);
  else backproject<false><<<g, blk, 0, st>>>(tex, vol, nx, ny, nz, layer0, nviews, accumulate, mats);
  check_launch("backproject");
}

void launch_backproject_pair(cudaTextureObject_t tex, float* vol, int nx, int ny, int nz, int layer0, int npairs,
                             int accumulate, const ViewMats& mats, cudaStream_t st) {
  const Tuning& tu = tuning();
  const int kz = tu.pair_planes == 8 || tu.pair_planes == 32 ? tu.pair_planes : 16;
  const dim3 blk(tu.pair_block_x, tu.pair_block_y);
  const dim3 g((nx + blk.x - 1) / blk.x, (ny / 2 + blk.y - 1) / blk.y, (nz + kz - 1) / kz);
  if (kz == 8) backproject_pair<8><<<g, blk, 0, st>>>(tex, vol, nx, ny, nz, layer0, npairs, accumulate, mats);
  else if (kz == 32) backproject_pair<32><<<g, blk, 0, st>>>(tex, vol, nx, ny, nz, layer0, npairs, accumulate, mats);
  else backproject_pair<16><<<g, blk, 0, st>>>(tex, vol, nx, ny, nz, layer0, npairs, accumulate, mats);
  check_launch("backproject_pair");
}

void launch_backproject_quad(cudaTextureObject_t tex, float* vol, int n, int nz, int layer0, int nquads, int accumulate,
                             int dir, const float* inv_scale, const ViewMats& mats, cudaStream_t st) {
  const Tuning& tu = tuning();
  const int kz = tu.quad_planes == 16 || tu.quad_planes == 4 ? tu.quad_planes : 8;
  const dim3 blk(tu.quad_block_x, tu.quad_block_y);
  const dim3 g((n / 2 + blk.x - 1) / blk.x, (n / 2 + blk.y - 1) / blk.y, (nz + kz - 1) / kz);
  if (kz == 16) backproject_quad<16><<<g, blk, 0, st>>>(tex, vol, n, nz, layer0, nquads, accumulate, dir, inv_scale, mats);
  else if (kz == 4) backproject_quad<4><<<g, blk, 0, st>>>(tex, vol, n, nz, layer0, nquads, accumulate, dir, inv_scale, mats);
  else backproject_quad<8><<<g, blk, 0, st>>>(tex, vol, n, nz, layer0, nquads, accumulate, dir, inv_scale, mats);
  check_launch("backproject_quad");
}

}  // namespace ct4d::recon::cuda

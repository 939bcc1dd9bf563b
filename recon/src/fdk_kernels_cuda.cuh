#pragma once
/// @file fdk_kernels_cuda.cuh
/// Host-callable launches of the CUDA FDK's kernels (private to recon): weighting, ramp
/// filter and view packing (fdk_filter_cuda.cu), voxel-driven texture backprojection
/// (fdk_backproject_cuda.cu). Each wrapper picks its grid and block, launches on the
/// stream it is given and checks the launch (DeviceError); fdk_cuda.cu orchestrates them.

#include <cuda_runtime.h>

#include <cstddef>

namespace ct4d::recon::cuda {

constexpr int kZ = 16;      ///< plain backprojection: voxels per thread along the third index axis
constexpr int kChunk = 64;  ///< views per backprojection launch (their matrices are one kernel parameter)

/// The index-to-detector matrices of one launch's views, passed by value: kernel
/// parameters live in the constant bank (the same broadcast reads as __constant__
/// memory) but belong to the launch, so concurrent FDKs on other streams or threads
/// cannot overwrite each other's views. __grid_constant__ lets the kernels index the
/// array without a per-thread copy. 3 KiB, within the 4 KiB parameter limit.
struct ViewMats {
  float m[kChunk * 12];
};
static_assert(sizeof(ViewMats) <= 4000, "kernel parameters are limited to 4 KiB");

// --- Filter side (fdk_filter_cuda.cu) ---

/// Weights `views` raw views of nu x nv (cosine and column weights; non-finite pixels
/// become 0 and are counted in *bad) and packs rows 2r and 2r + 1 of each view as the
/// real and imaginary parts of FFT row r, zero-padded to n with pad_lo columns before.
/// colw, u0, v0, sdd start at the first view of the batch.
void launch_weight_pack(const float* raw, float2* z, int nu, int nv, int n, int pairs, int pad_lo, const float* colw,
                        const float* u0, const float* v0, const float* sdd, float su, float sv, unsigned long long* bad,
                        int views, cudaStream_t st);
/// Multiplies `total` complex samples (rows of n, n a power of two) by the ramp.
void launch_mul_ramp(float2* z, const float* ramp, int n, std::size_t total, cudaStream_t st);
/// Unpacks the filtered FFT rows into `views` linear views of nu x nv.
void launch_unpack(const float2* z, float* lin, int nu, int nv, int n, int pairs, int views, cudaStream_t st);
/// Pairs: out[i] = (lin[i], lin[i + half_count]), views p and p + P/2 in one float2.
void launch_interleave(const float* lin, float2* out, std::size_t half_count, cudaStream_t st);
/// Largest |value| of n floats into *mx (float bits); *mx must start at 0.
void launch_abs_max(const float* lin, std::size_t n, unsigned int* mx, cudaStream_t st);
/// Quads: views p + cQ (Q = P/4, `quarter` values apart) into one half4 texel each,
/// scaled by the power of two that *mx (launch_abs_max) calls for; *inv_scale gets its
/// inverse.
void launch_interleave_quad(const float* lin, ushort4* out, std::size_t quarter, const unsigned int* mx, float* inv_scale,
                            cudaStream_t st);

// --- Backprojection side (fdk_backproject_cuda.cu) ---

/// Plain kernel: `nviews` views (layers layer0 + p of `tex`, matrices `mats`) into the
/// nx x ny x nz volume, kZ planes per thread. `axial`: every view's depth is constant
/// along the third index axis (the rotation axis). accumulate 0: overwrites.
void launch_backproject(cudaTextureObject_t tex, float* vol, int nx, int ny, int nz, int layer0, int nviews, int accumulate,
                        bool axial, const ViewMats& mats, cudaStream_t st);
/// Packed views (float2 texels: views p and p + P/2), `npairs` of them; planes per thread
/// and block shape from tuning().
void launch_backproject_pair(cudaTextureObject_t tex, float* vol, int nx, int ny, int nz, int layer0, int npairs,
                             int accumulate, const ViewMats& mats, cudaStream_t st);
/// Quad views (half4 texels: views p + cP/4) into the n x n x nz volume, `nquads` of
/// them; `dir` is quad_direction's quarter turn, *inv_scale launch_interleave_quad's.
/// Planes per thread and block shape from tuning().
void launch_backproject_quad(cudaTextureObject_t tex, float* vol, int n, int nz, int layer0, int nquads, int accumulate,
                             int dir, const float* inv_scale, const ViewMats& mats, cudaStream_t st);

}  // namespace ct4d::recon::cuda

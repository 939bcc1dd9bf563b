#pragma once
/// @file cuda_backend.hpp
/// Launch functions of the CUDA backend, declared free of CUDA types. Without CUDA in
/// the build they throw DeviceError. Device memory lives in RAII buffers inside; every
/// CUDA error becomes DeviceError, every failed allocation DeviceOutOfMemory.

#include "recon_internal.hpp"

namespace ct4d::recon::cuda {

/// Full FDK (weights, ramp filter, backprojection) into vol (data sized by the caller).
/// `prep` null: `p` is already weighted and filtered (fdk_backproject).
void fdk(const ProjectionStack& p, const detail::FdkPrep* prep, Volume& vol, const FdkOptions& opt, ReconSummary& s);

/// Frees what the backend caches between calls (see release_gpu_cache).
void release_cache();

/// Ray-driven projector pair (see Projector). `texture`: hardware trilinear fetches.
/// `frac`: ProjectorOptions::step_fraction (each ray's samples that fraction of a voxel
/// apart along the axis it crosses fastest).
void forward(int device, const Volume& x, ProjectionStack& y, double frac, bool texture, std::uint64_t mem_limit,
             ReconSummary& s);
void back(int device, const ProjectionStack& y, Volume& x, double frac, std::uint64_t mem_limit, ReconSummary& s);

/// Timings of the device-resident parts of FDK and the projector for the benchmarks (no
/// host transfers): projections and volume stay on the GPU. Milliseconds per stage,
/// medians over `repeats` runs, measured with CUDA events. The FDK's are filled in by
/// bench/fdk_bench_cuda.cu (bench_recon_gpu), the projector's by forward_bench.
struct DeviceTimings {
  double weight_filter_ms = 0;   ///< weights + cuFFT ramp filter + copy into the texture array, all views
  double backproject_ms = 0;     ///< backprojection kernel, all views
  double fdk_ms = 0;             ///< the two together as one run
  double forward_ms = 0;         ///< forward projection of all views (forward_bench only)
  bool packed = false;           ///< the packed-view path applies (views k, k + P/2; symmetric grid)
  double packed_filter_ms = 0;   ///< weights + filter + pairing into the float2 texture
  double packed_backproject_ms = 0;
  double packed_rel_diff = 0;    ///< ||packed - plain|| / ||plain|| over the volume
  bool quad = false;             ///< quad views apply (views k + cP/4 in half4 texels; square grid)
  double quad_filter_ms = 0;     ///< weights + filter + scaling into the half4 texture
  double quad_backproject_ms = 0;
  double quad_rel_diff = 0;      ///< ||quad - plain|| / ||plain||
  int views_per_batch = 0;
};
DeviceTimings forward_bench(const Volume& x, ProjectionStack& y, double frac, bool texture, int repeats);
/// Median milliseconds of the back projection kernels of all views (volume resident).
double back_bench(const ProjectionStack& y, Volume& x, double frac, int repeats);

/// Launch shapes and kernel variants that the benchmark compares within one run
/// (`bench_recon_gpu 5 tune`; test ProjectorCuda.LaunchVariantsMatchDefaults checks that
/// they compute the same samples). The defaults are the fastest of the tuning runs of
/// 26b35e5 and 7667334 on an H100 (bench/RESULTS.md): each projector kernel has its own
/// shape, since the best one differs (the back projection's atomics want wide rows, the
/// texture fetches tall blocks).
struct Tuning {
  int tex_block_x = 8, tex_block_y = 32;       ///< texture forward projector: threads per block over (u, v)
  int tex_unroll = 1;                          ///< texture forward projector: samples per loop iteration (1 or 4)
  int exact_block_x = 32, exact_block_y = 8;   ///< exact forward projector (32 x 8: 8% faster than 16 x 16 at 512 x 512 x 200,
                                               ///< 1% slower at 256^3, H200)
  bool exact_fast = true;                      ///< exact forward: no bounds tests where all eight corners are inside
  int exact_unroll = 4;                        ///< exact forward: samples per loop iteration (1 or 4)
  bool forward_tiled = true;                   ///< exact forward: a tile's rays read a shared-memory brick (whole volumes;
                                               ///< forward_kernel's sums bit for bit, 1.35x it at 256^3 on an H100)
  int back_block_x = 32, back_block_y = 8;     ///< exact back projection (atomic adds)
  bool back_fast = false;                      ///< back projection, corner mode: the interior fast path (no faster there)
  int back_mode = 3;                           ///< back projection: 0 an atomic per corner, 1 float4 atomics for
                                               ///< x-neighbours, 2 a ray's shared cells merged in registers (1.7x mode 0),
                                               ///< 3 a tile's rays summed in a shared-memory brick (whole volumes, else 2;
                                               ///< 1.5-2x mode 2 on an H200)
  int back_chunk = 16;                         ///< mode 3: planes of the tile's dominant axis per brick (8, 16 or 32)
  bool back_fixed = true;                     ///< mode 3, whole volumes: 32-bit fixed-point sums over the volume (reproducible)
  int pair_planes = 16;                        ///< packed FDK kernel: planes per thread (8, 16 or 32)
  int pair_block_x = 32, pair_block_y = 8;     ///< packed FDK kernel: threads per block over (i, j)
  int quad_planes = 4;                         ///< quad FDK kernel: planes per thread (4, 8 or 16)
  int quad_block_x = 16, quad_block_y = 16;    ///< quad FDK kernel: threads per block over the quadrant (i, j)
};
Tuning& tuning();

}  // namespace ct4d::recon::cuda

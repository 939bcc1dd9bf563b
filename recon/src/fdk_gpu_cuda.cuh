#pragma once
/// @file fdk_gpu_cuda.cuh
/// The device side of one CUDA FDK (private to recon): the filtered views of a scan on
/// the GPU, all of them or a batch, and the steps that filter and backproject them
/// through the launch wrappers of fdk_kernels_cuda.cuh. Defined in fdk_cuda.cu, which
/// drives it (memory plan, slabs, streams, summary); bench/fdk_bench_cuda.cu times its
/// steps one by one.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "cuda_common.cuh"
#include "recon_internal.hpp"

namespace ct4d::recon::cuda {

/// memcpy on several host threads: one thread does not keep up with the copy engine.
void host_copy(float* dst, const float* src, std::size_t n);

/// Holds the filtered views of a scan on the GPU (all, or a batch) and backprojects them.
class FdkGpu {
 public:
  /// batch_views 0: no layered texture for plain batches (the packed path only).
  /// `prep` null: the views come filtered. Work is queued on `st`.
  FdkGpu(const ProjectionStack& p, const detail::FdkPrep* prep, int batch_views, cudaStream_t st);

  /// Bytes the GPU needs for a batch of `b` views (filtering buffers included).
  static std::uint64_t batch_bytes(const ProjectionStack& p, const detail::FdkPrep* prep, int b);

  /// Loads views [first, first + count) into the array's layers [0, count): filtered
  /// from the raw data with prep, or uploaded as they are. dev_raw: the raw views are
  /// already on the GPU (benchmarks).
  void load(std::int64_t first, int count, const float* dev_raw = nullptr);

  /// Uploads, filters and backprojects views [first, first + count) chunk by chunk:
  /// the upload of a chunk (copy stream, two buffers) overlaps the filtering and
  /// backprojection of the previous one.
  void stream_views(std::int64_t first, int count, float* dvol, const Volume& slab, bool accumulate);

  /// Weights and filters nb raw views (first scan view v0) into array layers [layer, layer + nb).
  /// fst: the stream to filter on (default: the backprojection stream); the FFT plan is
  /// bound to it here, as every use of the plan goes through this function.
  void filter_chunk(const float* src, std::int64_t v0, int nb, int layer, float* lin = nullptr, cudaStream_t fst = nullptr);

  /// Backprojects the `count` loaded views (first scan view `first`) into the slab.
  void backproject_into(float* dvol, const Volume& slab, std::int64_t first, int count, bool accumulate, int layer_base = 0);

  /// Packed path, step 1: filters every view into linear memory and pairs views p and
  /// p + P/2 into a float2 layered texture. dev_raw: raw views already on the GPU.
  void prepare_packed(const float* dev_raw = nullptr);

  /// The packed path takes four views per half4 texel (views k + cP/4) instead of two;
  /// `dir` is quad_direction's quarter turn (+1 or -1). Before the first packed call.
  void use_quads(int dir) { quad_dir_ = dir; }
  bool quads() const { return quad_dir_ != 0; }

  /// Allocates what the packed path needs (once).
  void ensure_packed();

  /// Pairs the filtered views p and p + P/2 (linear buffer) into the float2 texture, or
  /// (quads) views p + cP/4 into the half4 texture.
  void pair_views();

  /// Host to host with every filtered view resident and the volume in one piece.
  /// Uploads go through two page-locked buffers: host threads fill one while the copy
  /// engine drains the other. Plain kernel: the first `split` views (about half) are
  /// backprojected into the whole volume as they arrive, which hides the upload; the
  /// rest go slab by slab, and each slab's download (through the same page-locked
  /// buffers, emptied by host threads) overlaps the next slabs' backprojection. Packed:
  /// every view is filtered and paired first, then the pairs go slab by slab.
  void run_host_to_host(Volume& vol, float* dvol, bool packed, ReconSummary& s);

  /// Packed path, step 2: two (or four) views per fetch into the whole volume (overwrites).
  void backproject_packed(float* dvol, const Volume& vol);

  /// Bytes the packed path needs beyond the volume.
  static std::uint64_t packed_bytes(const ProjectionStack& p, const detail::FdkPrep& prep);

  std::int64_t views() const { return p_.count(); }
  bool filters() const { return prep_ != nullptr; }  ///< false: the views came filtered (fdk_backproject)

  /// Non-finite raw pixels met so far (set to 0 by the weighting); synchronises the stream.
  std::uint64_t bad_pixels();

 private:
  template <typename T>
  DeviceBuffer<T> upload(const std::vector<T>& v, const char* what);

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

}  // namespace ct4d::recon::cuda

#pragma once
/// @file cuda_common.cuh
/// RAII wrappers and error mapping for the CUDA backend (private to recon).

#include <cuda_runtime.h>
#include <cufft.h>

#include <cstdint>
#include <string>
#include <utility>

#include "ct4d/core/errors.hpp"

namespace ct4d::recon::cuda {

inline std::uint64_t free_device_bytes() {
  std::size_t f = 0, t = 0;
  if (cudaMemGetInfo(&f, &t) != cudaSuccess) {
    cudaGetLastError();
    return 0;
  }
  return f;
}

/// Maps a CUDA status to ct4d errors (never aborts).
inline void check(cudaError_t e, const char* what) {
  if (e == cudaSuccess) return;
  cudaGetLastError();
  if (e == cudaErrorMemoryAllocation) throw DeviceOutOfMemory(what, 0, free_device_bytes());
  throw DeviceError(std::string("CUDA ") + what + ": " + cudaGetErrorString(e));
}
inline void check_launch(const char* what) { check(cudaGetLastError(), what); }
inline void check_fft(cufftResult r, const char* what) {
  if (r == CUFFT_SUCCESS) return;
  if (r == CUFFT_ALLOC_FAILED) throw DeviceOutOfMemory(what, 0, free_device_bytes());
  throw DeviceError(std::string("cuFFT ") + what + ": error " + std::to_string(static_cast<int>(r)));
}

template <typename T>
class DeviceBuffer {
 public:
  DeviceBuffer() = default;
  DeviceBuffer(std::size_t n, const char* what) : n_(n) {
    if (n == 0) return;
    if (cudaMalloc(reinterpret_cast<void**>(&p_), n * sizeof(T)) != cudaSuccess) {
      cudaGetLastError();
      p_ = nullptr;
      throw DeviceOutOfMemory(what, n * sizeof(T), free_device_bytes());
    }
  }
  ~DeviceBuffer() {
    if (p_) cudaFree(p_);
  }
  DeviceBuffer(DeviceBuffer&& o) noexcept : p_(std::exchange(o.p_, nullptr)), n_(o.n_) {}
  DeviceBuffer& operator=(DeviceBuffer&& o) noexcept {
    std::swap(p_, o.p_);
    std::swap(n_, o.n_);
    return *this;
  }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
  T* get() const { return p_; }
  std::size_t size() const { return n_; }

 private:
  T* p_ = nullptr;
  std::size_t n_ = 0;
};

/// A float cudaArray (2D layered or 3D) with a linear-filtering, zero-border texture.
class TextureArray {
 public:
  /// layered: w x h x layers as a 2D layered texture; else a 3D texture w x h x d.
  /// channels: 1 (float texels) or 2 (float2 texels: two values per filtered fetch).
  TextureArray(std::size_t w, std::size_t h, std::size_t d, bool layered, const char* what, int channels = 1)
      : w_(w), h_(h), d_(d), elem_(channels == 2 ? 8 : 4) {
    cudaChannelFormatDesc ch = channels == 2 ? cudaCreateChannelDesc<float2>() : cudaCreateChannelDesc<float>();
    const cudaError_t e = cudaMalloc3DArray(&a_, &ch, make_cudaExtent(w, h, d), layered ? cudaArrayLayered : 0);
    if (e != cudaSuccess) {
      cudaGetLastError();
      a_ = nullptr;
      if (e == cudaErrorMemoryAllocation) throw DeviceOutOfMemory(what, w * h * d * elem_, free_device_bytes());
      check(e, what);
    }
    cudaResourceDesc res{};
    res.resType = cudaResourceTypeArray;
    res.res.array.array = a_;
    cudaTextureDesc td{};
    for (int i = 0; i < 3; ++i) td.addressMode[i] = cudaAddressModeBorder;
    td.filterMode = cudaFilterModeLinear;
    td.readMode = cudaReadModeElementType;
    td.normalizedCoords = 0;
    check(cudaCreateTextureObject(&tex_, &res, &td, nullptr), what);
  }
  ~TextureArray() {
    if (tex_) cudaDestroyTextureObject(tex_);
    if (a_) cudaFreeArray(a_);
  }
  TextureArray(const TextureArray&) = delete;
  TextureArray& operator=(const TextureArray&) = delete;
  cudaTextureObject_t tex() const { return tex_; }
  /// Copies `layers` planes of w x h floats from src (device or host) into planes [z0, z0+layers).
  void copy_in(const void* src, std::size_t z0, std::size_t layers, cudaMemcpyKind kind, cudaStream_t st) {
    cudaMemcpy3DParms p{};
    p.srcPtr = make_cudaPitchedPtr(const_cast<void*>(src), w_ * elem_, w_, h_);
    p.dstArray = a_;
    p.dstPos = make_cudaPos(0, 0, z0);
    p.extent = make_cudaExtent(w_, h_, layers);
    p.kind = kind;
    check(cudaMemcpy3DAsync(&p, st), "copy into texture array");
  }

 private:
  cudaArray_t a_ = nullptr;
  cudaTextureObject_t tex_ = 0;
  std::size_t w_, h_, d_, elem_;
};

class Stream {
 public:
  Stream() { check(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking), "stream"); }
  ~Stream() {
    if (s_) cudaStreamDestroy(s_);
  }
  Stream(const Stream&) = delete;
  Stream& operator=(const Stream&) = delete;
  cudaStream_t get() const { return s_; }
  void sync(const char* what) const { check(cudaStreamSynchronize(s_), what); }

 private:
  cudaStream_t s_ = nullptr;
};

class Event {
 public:
  Event() { check(cudaEventCreate(&e_), "event"); }
  ~Event() {
    if (e_) cudaEventDestroy(e_);
  }
  Event(const Event&) = delete;
  Event& operator=(const Event&) = delete;
  void record(cudaStream_t s) { check(cudaEventRecord(e_, s), "event record"); }
  cudaEvent_t get() const { return e_; }
  /// Milliseconds from a to b (b synchronised).
  static double ms(const Event& a, const Event& b) {
    check(cudaEventSynchronize(b.e_), "event sync");
    float t = 0;
    check(cudaEventElapsedTime(&t, a.e_, b.e_), "event time");
    return t;
  }

 private:
  cudaEvent_t e_ = nullptr;
};

class FftPlan {
 public:
  FftPlan(int n, int batch, cudaStream_t s) {
    check_fft(cufftPlan1d(&h_, n, CUFFT_C2C, batch), "plan");
    ok_ = true;
    check_fft(cufftSetStream(h_, s), "set stream");
  }
  ~FftPlan() {
    if (ok_) cufftDestroy(h_);
  }
  FftPlan(const FftPlan&) = delete;
  FftPlan& operator=(const FftPlan&) = delete;
  cufftHandle get() const { return h_; }
  static std::size_t estimate_bytes(int n, int batch) {
    std::size_t b = 0;
    if (cufftEstimate1d(n, CUFFT_C2C, batch, &b) != CUFFT_SUCCESS) return std::size_t(n) * batch * 8;
    return b;
  }

 private:
  cufftHandle h_ = 0;
  bool ok_ = false;
};

}  // namespace ct4d::recon::cuda
